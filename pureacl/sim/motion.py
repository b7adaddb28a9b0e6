"""Drives: a lane-following trajectory through the road network and the sensors that see it.

The route is a random walk over roads (no U-turns), offset into the right-hand lane (with lane
changes on main roads), around roundabouts counter-clockwise, and smoothed. Speed follows a
random target in [speed_min, speed_max], limited by lateral acceleration in curves.
GPS: white noise + Gauss-Markov bias + multipath jumps. Odometry: forward speed and yaw rate
with a per-drive scale error and yaw-rate bias plus white noise.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.ndimage import gaussian_filter1d

from .roads import RoadNetwork, arclength, polyline_normals, resample


@dataclass
class Trajectory:
    """Densely sampled motion: ``t [K]`` s, ``x, y, yaw [K]`` (T_body2map), ``v, yaw_rate, a [K]``."""

    t: np.ndarray
    x: np.ndarray
    y: np.ndarray
    yaw: np.ndarray
    v: np.ndarray
    yaw_rate: np.ndarray
    a: np.ndarray

    def at(self, t: np.ndarray) -> dict:
        """Linear interpolation of every field at times ``t`` (yaw unwrapped first)."""
        yaw_u = np.unwrap(self.yaw)
        out = {k: np.interp(t, self.t, getattr(self, k)) for k in ("x", "y", "v", "yaw_rate", "a")}
        out["yaw"] = (np.interp(t, self.t, yaw_u) + np.pi) % (2 * np.pi) - np.pi
        return out


def route_polyline(rng: np.random.Generator, net: RoadNetwork, length_m: float, lane_change_prob: float,
                   start: tuple[int, int] | None = None) -> np.ndarray:
    """[K, 2] smoothed lane-centre path of at least ``length_m`` metres (0.5 m spacing)."""
    k, node = start if start is not None else (int(rng.integers(len(net.roads))), None)
    road = net.roads[k]
    node = road.a if node is None else node
    pts, total, prev = [], 0.0, None
    while total < length_m + 60:
        road = net.roads[k]
        seg = road.oriented(node)
        s = arclength(seg)
        nxt = road.b if node == road.a else road.a
        keep = (s > net.trim(node) - 2) & (s < s[-1] - net.trim(nxt) + 2)
        seg, s = seg[keep], s[keep]
        if len(seg) < 2:
            seg, s = road.oriented(node)[[0, -1]], np.array([0.0, 1.0])
        lane = _lane_offsets(rng, s - s[0], road.lanes, road.lane_w, lane_change_prob)
        seg = seg + polyline_normals(seg) * lane[:, None]
        if prev is not None and net.roundabout[node]:
            pts.append(_ring_arc(net, node, pts[-1][-1], seg[0]))
        pts.append(seg)
        total += s[-1] - s[0]
        options = [r for r in net.adjacency[nxt] if r != k] or [k]
        prev, k, node = k, int(rng.choice(options)), nxt
    path = resample(np.concatenate(pts), 0.5)
    path = np.stack([gaussian_filter1d(path[:, 0], 8, mode="nearest"),
                     gaussian_filter1d(path[:, 1], 8, mode="nearest")], 1)
    return resample(path, 0.5)


def _lane_offsets(rng, s: np.ndarray, lanes: int, lane_w: float, p_change: float) -> np.ndarray:
    """Right-hand offset of the lane centre along a road, with at most one lane change."""
    lane0 = int(rng.integers(lanes))
    off = np.full(len(s), (lane0 + 0.5) * lane_w)
    if lanes > 1 and s[-1] > 60 and rng.random() < p_change:
        s0 = rng.uniform(15, s[-1] - 40)
        w = np.clip((s - s0) / 25.0, 0, 1)
        w = w * w * (3 - 2 * w)
        other = (1 - lane0 + 0.5) * lane_w
        off = off * (1 - w) + other * w
    return off


def _ring_arc(net: RoadNetwork, node: int, p_in: np.ndarray, p_out: np.ndarray) -> np.ndarray:
    """Counter-clockwise arc around a roundabout from the entry to the exit direction."""
    c = net.nodes[node]
    r = (net.ring_radius + net.island_radius) / 2 + 1.0
    a0 = np.arctan2(*(p_in - c)[::-1])
    a1 = np.arctan2(*(p_out - c)[::-1])
    if a1 <= a0 + 0.3:
        a1 += 2 * np.pi
    a = np.linspace(a0, a1, max(4, int((a1 - a0) * r / 1.0)))
    return c + r * np.stack([np.cos(a), np.sin(a)], 1)


def speed_profile(rng: np.random.Generator, path: np.ndarray, conf: dict, rate_hz: float,
                  duration_s: float) -> Trajectory:
    """Drive ``path`` for ``duration_s`` at ``rate_hz`` with a curvature-limited random speed."""
    s = arclength(path)
    hd = np.unwrap(np.arctan2(*np.gradient(path, axis=0).T[::-1]))
    kappa = np.abs(np.gradient(hd) / np.maximum(np.gradient(s), 1e-6))
    kappa = gaussian_filter1d(kappa, 4)
    n_seg = max(2, int(s[-1] / 80))
    targets = np.interp(s, np.linspace(0, s[-1], n_seg), rng.uniform(conf["speed_min"], conf["speed_max"], n_seg))
    vmax = np.minimum(targets, np.sqrt(conf["a_lat_max"] / np.maximum(kappa, 1e-6)))
    vmax = np.maximum(vmax, conf["speed_min"] * 0.6)
    a_max = conf["a_lon_max"]
    v = vmax.copy()
    ds = np.diff(s)
    for i in range(1, len(v)):  # acceleration limit
        v[i] = min(v[i], np.sqrt(v[i - 1] ** 2 + 2 * a_max * ds[i - 1]))
    for i in range(len(v) - 2, -1, -1):  # braking limit
        v[i] = min(v[i], np.sqrt(v[i + 1] ** 2 + 2 * a_max * ds[i]))
    v[0] = vmax[0]
    dt = 1.0 / rate_hz
    t = np.arange(0, duration_s + 1e-9, dt)
    pos = np.zeros(len(t))
    vel = np.zeros(len(t))
    for i in range(len(t)):
        vel[i] = np.interp(pos[i], s, v)
        if i + 1 < len(t):
            pos[i + 1] = min(pos[i] + vel[i] * dt, s[-1])
    x, y = np.interp(pos, s, path[:, 0]), np.interp(pos, s, path[:, 1])
    yaw_u = np.interp(pos, s, hd)
    yaw_rate = np.gradient(yaw_u, dt)
    acc = np.gradient(vel, dt)
    yaw = (yaw_u + np.pi) % (2 * np.pi) - np.pi
    return Trajectory(t, x, y, yaw, vel, yaw_rate, acc)


def gauss_markov(rng: np.random.Generator, n: int, dt: float, sigma: float, tau: float, dims: int = 2) -> np.ndarray:
    """[n, dims] stationary first-order Gauss-Markov process with std ``sigma`` and time constant ``tau``."""
    phi = np.exp(-dt / tau)
    out = np.empty((n, dims))
    out[0] = rng.normal(0, sigma, dims)
    w = rng.normal(0, sigma * np.sqrt(1 - phi**2), (n, dims))
    for i in range(1, n):
        out[i] = phi * out[i - 1] + w[i]
    return out


def multipath_jumps(rng: np.random.Generator, t: np.ndarray, rate_hz: float, sigma: float,
                    duration: tuple[float, float]) -> np.ndarray:
    """[n, 2] piecewise-constant offsets: Poisson events of random duration and size."""
    out = np.zeros((len(t), 2))
    span = t[-1] - t[0] if len(t) > 1 else 0.0
    for _ in range(rng.poisson(rate_hz * span)):
        t0 = rng.uniform(t[0], t[-1])
        d = rng.uniform(*duration)
        out[(t >= t0) & (t < t0 + d)] += rng.normal(0, sigma, 2)
    return out


def gps_errors(rng: np.random.Generator, t: np.ndarray, conf: dict) -> dict:
    """ENU error components of GPS fixes at times ``t``: white, bias, jump, total [n, 2], alt [n]."""
    dt = float(np.median(np.diff(t))) if len(t) > 1 else 1.0
    white = rng.normal(0, conf["white_sigma_m"], (len(t), 2))
    bias = gauss_markov(rng, len(t), dt, conf["bias_sigma_m"], conf["bias_tau_s"])
    jump = multipath_jumps(rng, t, conf["jump_rate_hz"], conf["jump_sigma_m"], tuple(conf["jump_duration_s"]))
    alt = rng.normal(0, conf["alt_sigma_m"], len(t))
    return {"white": white, "bias": bias, "jump": jump, "total": white + bias + jump, "alt": alt}


def odometry(rng: np.random.Generator, traj: Trajectory, conf: dict) -> dict:
    """Wheel odometry at the trajectory's rate: measured ``v``, ``yaw_rate`` and the drive's errors."""
    scale = rng.normal(0, conf["scale_sigma"])
    bias = rng.normal(0, conf["yaw_rate_bias_sigma"])
    n = len(traj.t)
    v = traj.v * (1 + scale) + rng.normal(0, conf["v_sigma"], n)
    w = traj.yaw_rate + bias + rng.normal(0, conf["yaw_rate_sigma"], n)
    return {"t": traj.t, "v": v, "yaw_rate": w, "scale": scale, "bias": bias}
