"""The per-frame variables besides the pose: the odometry's error state C(k), a Gauss-Markov bias B_r(k) per GPS
receiver (with its multipath part P_r(k) where configured) and the map offset M(k), with the map area of each
frame (docs/CONTRACTS.md "Sensor errors as states").

:class:`ErrorStates` says which of them a frame has, their start-of-segment priors, their steps from frame k-1
to k (random walks, Gauss-Markov steps, a fresh prior on entering a map area) and their initial values. It
holds no estimates: those stay in the solver.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import gtsam
import numpy as np

from . import factors as F
from .areas import MapAreas

__all__ = ["ErrorStates"]

Factors = tuple[gtsam.NonlinearFactorGraph, list[str]]


class ErrorStates:
    """Which error states each frame has, and their factors and initial values.

    Args:
        conf: the engine's config (its ``states`` and ``map_offset`` sections).
    """

    def __init__(self, conf: Mapping[str, Any]):
        st = conf["states"]
        self.conf = st
        self.odometry = bool(st["odometry"])
        self.receivers: list[str] = list(st["gps_receivers"]) if st["gps_bias"] else []
        if st["gps_bias_step"] not in F.GM_STEPS:
            raise ValueError(f"states.gps_bias_step {st['gps_bias_step']!r}: choose from {F.GM_STEPS}")
        self.multipath = bool(self.receivers) and float(st["gps_multipath_sigma"]) > 0
        if self.multipath and st["gps_bias_step"] != "exact":
            raise ValueError("states.gps_multipath_sigma > 0 needs states.gps_bias_step: exact")
        if self.multipath and not float(st["gps_multipath_tau_s"]) > 0:
            raise ValueError(f"states.gps_multipath_tau_s must be > 0, got {st['gps_multipath_tau_s']}")
        if len(self.receivers) > len(F.STATE_CHARS["gps"]):
            raise ValueError(f"at most {len(F.STATE_CHARS['gps'])} GPS receivers")
        self.areas = MapAreas(conf["map_offset"])
        self.offset_rw = float(conf["map_offset"]["rw_sigma"])
        self.area: dict[int, str] = {}      # map area of each frame (map_offset)

    @property
    def map_offset(self) -> bool:
        """Whether frames have a map-offset state (``map_offset.enabled``)."""
        return self.areas.enabled

    def receiver_index(self, receiver: str) -> int:
        """Index of a GPS receiver name (0 without bias states)."""
        if not self.receivers:
            return 0
        if receiver not in self.receivers:
            raise ValueError(f"unknown GPS receiver {receiver!r}; configured: {self.receivers} (states.gps_receivers)")
        return self.receivers.index(receiver)

    def keys(self, k: int) -> list[int]:
        """Keys of frame k's error states (odometry error, GPS bias and multipath per receiver, map offset)."""
        n = len(self.receivers)
        return ([F.odom_state_key(k)] if self.odometry else []) + [F.gps_bias_key(k, r) for r in range(n)] + (
            [F.gps_multipath_key(k, r) for r in range(n)] if self.multipath else []) + (
            [F.map_offset_key(k)] if self.map_offset else [])

    def value(self, key: int, k: int) -> np.ndarray:
        """Initial value [2] of an error state of frame k (the area's prior mean for M, else zero)."""
        if self.map_offset and key == F.map_offset_key(k):
            return self.areas.prior(self.area.get(k, "all"))[0]
        return np.zeros(2)

    def place(self, k: int, pose_map: gtsam.Pose2) -> None:
        """Frame k is at ``pose_map``: record its map area (map offset only)."""
        if self.map_offset:
            self.area[k] = self.areas.area_of(pose_map)

    def priors(self, s: int, values: gtsam.Values | None = None) -> Factors:
        """Priors on the error states of a segment's first frame ``s`` (zero mean; the area's prior for M), and
        their values inserted into ``values``."""
        st = self.conf
        graph, kinds = gtsam.NonlinearFactorGraph(), []
        keys = ([(F.odom_state_key(s), [st["scale_sigma"], st["gyro_bias_sigma"]])] if self.odometry else []) + [
            (F.gps_bias_key(s, r), [F.gauss_markov_start_sigma(st["gps_bias_sigma"], st["gps_bias_step"])] * 2)
            for r in range(len(self.receivers)) if not self.multipath]
        for r in range(len(self.receivers) if self.multipath else 0):
            e, p = F.gps_bias_key(s, r), F.gps_multipath_key(s, r)
            for f in F.two_gauss_markov_priors(e, p, st["gps_bias_sigma"], st["gps_multipath_sigma"]):
                graph.add(f)
                kinds.append("state_prior")
            if values is not None:
                values.insert(e, np.zeros(2))
                values.insert(p, np.zeros(2))
        means = [np.zeros(2)] * len(keys)
        if self.map_offset:
            mean, sig = self.areas.prior(self.area[s])
            keys.append((F.map_offset_key(s), sig))
            means.append(mean)
        for (key, sig), mean in zip(keys, means):
            graph.add(F.point_prior(key, sig, mean))
            kinds.append("state_prior")
            if values is not None:
                values.insert(key, mean)
        return graph, kinds

    def steps(self, k: int, dt: float) -> Factors:
        """Factors of the error states from frame k-1 to k, ``dt`` seconds apart: the odometry error's random
        walk, each bias's Gauss-Markov step, the map offset's random walk inside an area or a fresh prior on
        entering another."""
        st, graph, kinds = self.conf, gtsam.NonlinearFactorGraph(), []
        if self.odometry:
            graph.add(F.random_walk_factor(F.odom_state_key(k - 1), F.odom_state_key(k),
                                           [st["scale_rw"], st["gyro_bias_rw"]], dt))
            kinds.append("state")
        for r in range(len(self.receivers)):
            if self.multipath:
                fs = F.two_gauss_markov_factors(
                    F.gps_bias_key(k - 1, r), F.gps_multipath_key(k - 1, r), F.gps_bias_key(k, r),
                    F.gps_multipath_key(k, r), dt, (st["gps_bias_sigma"], st["gps_bias_tau_s"]),
                    (st["gps_multipath_sigma"], st["gps_multipath_tau_s"]))
            else:
                fs = F.gauss_markov_factors(F.gps_bias_key(k - 1, r), F.gps_bias_key(k, r), dt,
                                            st["gps_bias_sigma"], st["gps_bias_tau_s"], st["gps_bias_step"])
            for f in fs:
                graph.add(f)
                kinds.append("state")
        if self.map_offset:
            self.area.setdefault(k, self.area.get(k - 1, "all"))    # a frame never placed: its predecessor's area
            if self.area[k] == self.area.get(k - 1):
                rw = self.offset_rw
                graph.add(F.random_walk_factor(F.map_offset_key(k - 1), F.map_offset_key(k), [rw, rw], dt))
                kinds.append("state")
            else:
                mean, sig = self.areas.prior(self.area[k])
                graph.add(F.point_prior(F.map_offset_key(k), sig, mean))
                kinds.append("state_prior")
        return graph, kinds

    def step_values(self, k: int, dt: float, values: gtsam.Values, c: np.ndarray | None,
                    biases: list[np.ndarray]) -> None:
        """Initial values of frame k's error states from frame k-1's: the odometry error ``c`` [2] (None:
        no such state), the biases [2] decayed over ``dt``, the area's prior mean for M."""
        if c is not None:
            values.insert(F.odom_state_key(k), np.asarray(c, float))
        a = np.exp(-dt / self.conf["gps_bias_tau_s"])
        for r, b in enumerate(biases):
            values.insert(F.gps_bias_key(k, r), a * np.asarray(b, float))
            if self.multipath:                      # linear: zero is as good a linearisation point as any
                values.insert(F.gps_multipath_key(k, r), np.zeros(2))
        if self.map_offset:          # linear in the offset: the area's prior mean is as good a point as any
            values.insert(F.map_offset_key(k), self.areas.prior(self.area[k])[0])

    def leaves_area(self, k: int) -> bool:
        """Whether frame k is the last frame of a visit to its map area (map offset only)."""
        return self.map_offset and self.area.get(k) != self.area.get(k + 1, self.area.get(k))
