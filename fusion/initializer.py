"""Start-up and re-initialisation: where a segment of dead-reckoned frames lies on the map, and when to start over.

Start-up (``startup.*``): frames are dead-reckoned from the segment's first frame until either PureACL
results agree with each other (``min_visual_support``, not vetoed by a majority of GPS fixes) or GPS fixes
span ``min_span_m`` (yaw from a 2-D Procrustes fit of GPS to dead reckoning). Re-initialisation
(``kidnap.*``): a streak of gate rejections long enough in count and time starts a new segment from them.
Both work on data only (buffered measurements, dead reckoning); the engine owns the solver.
"""

from __future__ import annotations

import gtsam
import numpy as np

from pureacl.geometry.covariance import cov_map_to_body

from .areas import MapAreas
from .gate import Gate, Measurement

__all__ = ["Initializer", "Streaks", "dead_reckoning", "procrustes2d"]


def dead_reckoning(between: dict[int, tuple[gtsam.Pose2, np.ndarray]], start: int, n: int) -> list[gtsam.Pose2]:
    """Poses of frames ``start .. n-1`` relative to frame ``start`` by the odometry increments ``between``."""
    poses = [gtsam.Pose2()]
    for k in range(start + 1, n):
        poses.append(poses[-1].compose(between[k][0]))
    return poses


def procrustes2d(q: np.ndarray, p: np.ndarray) -> tuple[float, np.ndarray]:
    """Rotation angle and translation with ``p ≈ R q + t`` (least squares, no scale); q, p [N, 2]."""
    qc, pc = q.mean(0), p.mean(0)
    a, b = q - qc, p - pc
    theta = float(np.arctan2(np.sum(a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0]), np.sum(a * b)))
    c, s = np.cos(theta), np.sin(theta)
    return theta, pc - np.array([[c, -s], [s, c]]) @ qc


class Initializer:
    """Finds ``T_dr2map`` (the map pose of the segment's dead-reckoning frame) and its tangent covariance.

    Args:
        conf: the engine's ``startup`` section.
        gate: for the agreement test (its thresholds, zero prediction covariance, fix covariances x 4).
        areas: the map areas (a PureACL fix is in the map's frame: moved to the world by its area's prior
            offset, and the start-up pose is only as well known as that offset).
    """

    def __init__(self, conf: dict, gate: Gate, areas: MapAreas):
        self.conf, self.gate, self.areas = conf, gate, areas

    def find(self, buffer: list[Measurement], dr: list[gtsam.Pose2], start: int
             ) -> tuple[gtsam.Pose2, np.ndarray] | None:
        """(T_dr2map, tangent covariance [3, 3]) from the buffered measurements of frames ``start ..``, whose
        dead-reckoned poses are ``dr``; None until the evidence suffices."""
        if not buffer:
            return None
        return self._from_visual(buffer, dr, start) or self._from_gps(buffer, dr, start)

    def _from_visual(self, buffer, dr, start) -> tuple[gtsam.Pose2, np.ndarray] | None:
        vis = sorted((m for m in buffer if m.kind == "visual"), key=lambda m: (m.key, m.stamp))
        best = None
        for c in vis:
            T = self.areas.unshift(c.z).compose(dr[c.key - start].inverse())
            support = sum(self._agrees(T, o, dr, start) for o in vis)      # GPS is too coarse to vouch ...
            gps = [self._agrees(T, o, dr, start) for o in buffer if o.kind == "gps"]
            vetoed = len(gps) > 0 and sum(gps) < 0.5 * len(gps)            # ... but a majority of fixes can veto
            if support >= self.conf["min_visual_support"] and not vetoed and (best is None or support > best[0]):
                best = (support, T, c)
        if best is None:
            return None
        _, T, c = best
        cov = cov_map_to_body(c.cov, c.z.theta()) * self.conf["visual_cov_scale"]
        if self.areas.enabled:     # the fix is in the map's frame: the start-up pose is only as known as the offset
            cov[:2, :2] += np.diag(self.areas.prior(self.areas.area_of(c.z))[1] ** 2)
        return T, cov

    def _agrees(self, T: gtsam.Pose2, o: Measurement, dr, start) -> bool:
        pred = T.compose(dr[o.key - start])
        z = self.areas.unshift(o.z) if o.kind == "visual" else o.z
        return self.gate.statistic(o.kind, pred, np.zeros((3, 3)), z, o.cov * 4.0) < self.gate.threshold[o.kind]

    def _from_gps(self, buffer, dr, start) -> tuple[gtsam.Pose2, np.ndarray] | None:
        gps = [m for m in buffer if m.kind == "gps"]
        sc = self.conf
        if len(gps) < sc["min_fixes"]:
            return None
        q = np.array([[dr[m.key - start].x(), dr[m.key - start].y()] for m in gps])
        p = np.array([m.z for m in gps])
        if np.linalg.norm(q.max(0) - q.min(0)) < sc["min_span_m"]:
            return None
        theta, t = procrustes2d(q, p)
        cov = np.diag([sc["pos_sigma"] ** 2, sc["pos_sigma"] ** 2, sc["yaw_sigma"] ** 2])
        return gtsam.Pose2(t[0], t[1], theta), cov


class Streaks:
    """The current runs of gate rejections per kind (``kidnap.*``): an accepted measurement ends its kind's run,
    an accepted PureACL result also GPS's (the precise sensor vouches for the estimate)."""

    def __init__(self, conf: dict):
        self.conf = conf
        self.recent: dict[str, list[Measurement]] = {"visual": [], "gps": []}

    def rejected(self, m: Measurement) -> None:
        self.recent[m.kind].append(m)

    def accepted(self, kind: str) -> None:
        self.recent[kind].clear()
        if kind == "visual":
            self.recent["gps"].clear()

    def triggered(self) -> bool:
        """Whether PureACL (``consecutive`` over ``min_time_s``) or GPS alone (``consecutive_gps`` over
        ``min_time_gps_s``, longer: a GPS bias must not override good PureACL fixes) calls for a restart."""
        kc, v, g = self.conf, self.recent["visual"], self.recent["gps"]
        by_visual = len(v) >= kc["consecutive"] and v[-1].stamp - v[0].stamp >= kc["min_time_s"]
        by_gps = len(g) >= kc["consecutive_gps"] and g[-1].stamp - g[0].stamp >= kc["min_time_gps_s"]
        return by_visual or by_gps

    def measurements(self) -> list[Measurement]:
        """The streaks' measurements, PureACL's first."""
        return self.recent["visual"] + self.recent["gps"]


class Divergence:
    """Persistent disagreement of *accepted* PureACL fixes with the estimate (``kidnap.divergence_*``).

    A fix passes the gate when its innovation is within the gate's sigmas, so an estimate that is confidently
    wrong by a little less than that (after a run of tight but wrong fixes, an overconfident odometry) takes
    the next good fixes one by one and follows them slowly. The innovations ``e_i`` [3] and covariances
    ``S_i`` (map axes) of the fixes accepted in the last ``divergence_window_s`` seconds are kept; with at least
    ``divergence_min_fixes`` of them, their mean is tested: ``N ebar^T Sbar^-1 ebar`` against chi-square(3)
    at ``divergence_prob``. White innovations (a consistent estimate, independent fix errors) do not trip
    it; a common offset does, and so do fix errors that are correlated in time (see docs/RESULTS.md: why
    it is off by default). ``divergence_window_s: 0`` turns it off.
    """

    def __init__(self, conf: dict, threshold: float):
        self.window_s = float(conf["divergence_window_s"])
        self.min_fixes = int(conf["divergence_min_fixes"])
        self.threshold = threshold
        self.recent: list[tuple[Measurement, np.ndarray, np.ndarray]] = []
        self.others: list[Measurement] = []    # accepted GPS fixes of the window's frames (a restart keeps them)
        self.window_paused = False             # while a start-up replays its buffer: nothing is collected

    @property
    def enabled(self) -> bool:
        return self.window_s > 0

    def accepted(self, m: Measurement, e_map: np.ndarray, S_map: np.ndarray) -> None:
        """An accepted PureACL fix with its innovation [3] and covariance [3, 3] in map axes."""
        if not self.enabled or self.window_paused:
            return
        self.recent = [r for r in self.recent if r[0].stamp > m.stamp - self.window_s] + [(m, e_map, S_map)]
        first = self.recent[0][0].key
        self.others = [o for o in self.others if o.key >= first]

    def accepted_other(self, m: Measurement) -> None:
        """An accepted GPS fix: kept while its frame is inside the window."""
        if self.enabled and self.recent and not self.window_paused:
            self.others.append(m)

    def clear(self) -> None:
        self.recent, self.others = [], []

    def statistic(self) -> float:
        """``N ebar^T Sbar^-1 ebar`` of the window (0 with fewer than ``min_fixes``)."""
        if not self.enabled or len(self.recent) < self.min_fixes:
            return 0.0
        e = np.mean([r[1] for r in self.recent], 0)
        S = np.mean([r[2] for r in self.recent], 0)
        return float(len(self.recent) * e @ np.linalg.solve(S, e))

    def triggered(self) -> bool:
        return self.statistic() > self.threshold

    def measurements(self) -> list[Measurement]:
        """The window's PureACL fixes, then the GPS fixes accepted on its frames."""
        return [r[0] for r in self.recent] + list(self.others)
