"""Moving cars and pedestrians of one drive: seen by the ground cameras, never by the satellite."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from . import primitives as P
from .motion import Trajectory, route_polyline, speed_profile
from .roads import arclength
from .town import CAR_COLOURS, Town


@dataclass
class Traffic:
    cars: list  # (Trajectory, colour index, shape seed)
    walkers: list  # (path [K, 2], arclength [K], s0, speed, direction, seed)
    seed: int

    def at(self, t: float) -> P.Primitives:
        """Primitives of every moving object at drive time ``t`` (flagged ``moving``)."""
        b = P.PrimitiveBuilder()
        for traj, colour, seed in self.cars:
            s = traj.at(np.array([t]))
            P.car(b, float(s["x"][0]), float(s["y"][0]), float(s["yaw"][0]), CAR_COLOURS[colour], True,
                  np.random.default_rng(seed))
        for path, s, s0, v, direction, seed in self.walkers:
            d = (s0 + direction * v * t) % (2 * s[-1])
            d = d if d <= s[-1] else 2 * s[-1] - d  # walk back and forth
            x, y = np.interp(d, s, path[:, 0]), np.interp(d, s, path[:, 1])
            P.pedestrian(b, x, y, np.random.default_rng(seed))
        return b.build()


def make_traffic(town: Town, ego: Trajectory, seed: int, n_cars: int, n_walkers: int, conf: dict) -> Traffic:
    """Random traffic that keeps at least 6 m from the ego vehicle at every instant."""
    rng = np.random.default_rng([town.seed, 61, seed])
    duration = float(ego.t[-1])
    cars = []
    for _ in range(n_cars * 2):
        if len(cars) >= n_cars:
            break
        path = route_polyline(rng, town.roads, conf["speed_max"] * duration + 20, conf["lane_change_prob"])
        traj = speed_profile(rng, path, conf, 10.0, duration)
        t = ego.t[:: max(1, len(ego.t) // 200)]
        mine, theirs = ego.at(t), traj.at(t)
        if np.min(np.hypot(mine["x"] - theirs["x"], mine["y"] - theirs["y"])) < 6.0:
            continue
        cars.append((traj, int(rng.integers(len(CAR_COLOURS))), int(rng.integers(1 << 30))))
    walkers = []
    for _ in range(n_walkers if town.sidewalks else 0):
        path = town.sidewalks[int(rng.integers(len(town.sidewalks)))]
        path = path + rng.normal(0, 0.4, 2)
        s = arclength(path)
        walkers.append((path, s, rng.uniform(0, s[-1]), rng.uniform(0.9, 1.7), rng.choice([-1.0, 1.0]),
                        int(rng.integers(1 << 30))))
    return Traffic(cars, walkers, seed)
