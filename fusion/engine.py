"""Online fusion of PureACL priors, odometry and GPS in an iSAM2 factor graph.

One ``gtsam.Pose2`` per camera frame (key ``X(index)``) in the local ENU map of a
:class:`GeoOrigin`. Frames are chained by integrated odometry (``BetweenFactorPose2``);
PureACL results are ``PriorFactorPose2`` on their *own* frame (however late they arrive);
GPS fixes are ``PoseTranslationPrior2D`` on the nearest frame. Every absolute measurement is
gated (squared Mahalanobis distance of its innovation against the predicted marginal,
chi-square threshold) and, once accepted, enters with a robust kernel.

Sensor errors are states (``states``): per frame, the odometry's speed-scale error and gyro bias
(``C(k)``, random walk) and a Gauss-Markov GPS bias per receiver (``B_r(k)``); see docs/CONTRACTS.md.
Odometry is velocity (``add_odometry``, held at most ``odometry.max_hold_s``, then a motion model whose
covariance grows with the gap) or poses (``add_odometry_pose``: relative motion only).

Start-up: frames are dead-reckoned until either PureACL results agree with each other or GPS
fixes span ``startup.min_span_m`` (yaw from a 2-D Procrustes fit of GPS to dead reckoning).
Kidnapping: ``kidnap.consecutive`` gate rejections in a row spanning ``kidnap.min_time_s``
re-initialise a new segment from the rejected measurements. A long GPS outage needs nothing
special: odometry carries the estimate and its covariance grows, so the gate widens.

Order independence: the factors a measurement produces depend only on the measurement and
the frame stamps, so :meth:`FusionEngine.smooth` (batch LM over all stored factors) returns
the same estimate whatever the arrival order, provided the same gate decisions.

The engine composes parts that each hold one kind of data: :class:`~fusion.gate.Gate` (chi-square tests
and measurement factors), :class:`~fusion.initializer.Initializer` and :class:`~fusion.initializer.Streaks`
(start-up and re-initialisation), :class:`~fusion.backend.Backend` (iSAM2 / fixed lag),
:class:`~fusion.log.MeasurementLog`, :class:`~fusion.areas.MapAreas` and :mod:`fusion.batch` (the batch
smoother shared with ``pureacl smooth``). The engine itself keeps the frames, the odometry, the segments
and the decisions.
"""

from __future__ import annotations

import bisect
from collections import Counter, deque
from pathlib import Path

import gtsam
import numpy as np

from pureacl.config import merge_strict
from pureacl.geometry.covariance import G_body2map, cov_body_to_map
from pureacl.geometry.geodesy import GeoOrigin

from . import factors as F
from .adapter import enu_from_geodetic, frame_key, from_gtsam, to_gtsam
from .backend import Backend
from .batch import batch_optimize, link_consistent, marginals, segment_factors
from .conf import default_engine_conf
from .gate import Gate, GateResult, Measurement
from .initializer import Divergence, Initializer, Streaks, dead_reckoning
from .log import MeasurementLog, write_log
from .odometry import OdometryBuffer
from .states import ErrorStates
from .stats import chi2_ppf

__all__ = ["FusionEngine", "GateResult", "default_conf", "batch_optimize"]

# every key with its type, default and unit: fusion/conf.py (EngineConf)
default_conf: dict = default_engine_conf()


class FusionEngine:
    """Online iSAM2 fusion; see the module docstring and docs/CONTRACTS.md "Fusion API"."""

    def __init__(self, conf: dict | None, origin: GeoOrigin):
        self.conf = merge_strict(default_conf, conf or {})
        self.origin = origin
        self.stamps: list[float] = []
        self._speed: list[float] = []              # held odometry speed at each frame (m/s)
        self._between: dict[int, tuple[gtsam.Pose2, np.ndarray]] = {}
        self._Jc: dict[int, np.ndarray | None] = {}   # d(odometry)/d(error state) of each link (velocity form)
        st = self.conf["states"]
        self.odometry = OdometryBuffer(self.conf["odometry"], st["odometry"])
        self.states = ErrorStates(self.conf)
        self._pending_gps: list[tuple[float, np.ndarray, np.ndarray]] = []
        self.areas = self.states.areas
        self._offset_left: dict[str, tuple[np.ndarray, np.ndarray, int]] = {}   # areas whose frames left
        self._decisions: deque[GateResult] = deque(maxlen=self.conf["max_pending_decisions"])
        self._counts: Counter = Counter()
        self._log = MeasurementLog(origin.to_dict(), self.conf) if self.conf["record"] else None
        self._frozen: dict[int, np.ndarray] = {}   # final estimates of frames that left the solver
        self._rejected: deque[Measurement] = deque(maxlen=self.conf["max_rejected"])   # offline re-gating
        self._closed: list[tuple[int, gtsam.NonlinearFactorGraph, list[str]]] = []   # earlier segments (full)
        self._accepted_ids: set[tuple[str, int, float]] = set()   # accepted measurements (full, for re-gating)
        self.gate = Gate(self.conf, self._mo, bool(self.states.receivers))
        self.initializer = Initializer(self.conf["startup"], self.gate, self.areas)
        self._reset_segment(0)

    # segments ------------------------------------------------------------------------------
    @property
    def _mo(self) -> bool:
        """Whether the map-offset state is on (``map_offset.enabled``)."""
        return self.areas.enabled

    def _reset_segment(self, start: int) -> None:
        if self._keeps_graph() and getattr(self, "initialized", False):
            self._closed.append((self.seg_start, self._graph, self._graph_kinds))   # for whole-log smoothing
        self.seg_start = start
        self.initialized = False
        old = getattr(self, "backend", None)
        if old is not None:                  # backend counters accumulate over re-initialisations
            self._counts["updates_before"] += old.updates
            self._counts["qr_fallbacks_before"] += old.fallbacks
        self.backend = Backend(self.conf)
        self._buffer: list[Measurement] = []      # measurements waiting for start-up
        self._streaks = Streaks(self.conf["kidnap"])   # current rejection streaks (re-initialisation)
        kc = self.conf["kidnap"]
        self._divergence = Divergence(kc, chi2_ppf(kc["divergence_prob"], 3))   # accepted fixes' mean innovation
        self._graph = gtsam.NonlinearFactorGraph()
        self._graph_kinds: list[str] = []
        self._last_key = start - 1           # last frame inside the solver
        self._freeze_next = start            # fixed lag: first frame whose estimate is not frozen yet

    def _record(self, rec: dict) -> None:
        if self._log is not None:
            self._log.append(rec)

    # inputs --------------------------------------------------------------------------------
    def add_frame(self, stamp: float) -> int:
        """Register a camera frame; returns its integer key. Stamps must increase strictly."""
        stamp = float(stamp)
        if self.stamps and stamp <= self.stamps[-1]:
            raise ValueError(f"frame stamp {stamp} does not increase (last {self.stamps[-1]})")
        key = len(self.stamps)
        self.stamps.append(stamp)
        self._speed.append(self.odometry.held_speed(stamp))
        self._counts["frames"] += 1
        self._record({"type": "frame", "stamp": stamp, "key": key})
        if key > self.seg_start:
            delta, cov, J = self.odometry.motion(self.stamps[key - 1], stamp)
            self._between[key] = (delta, cov)
            self._Jc[key] = J
        if self.initialized:
            self._commit_frame(key)
        else:
            self._try_initialize()
        self._resolve_pending_gps()
        self._prune_odometry()
        return key

    def add_odometry(self, stamp: float, v: float, yaw_rate: float, var_v: float, var_w: float) -> None:
        """Body forward speed (m/s) and yaw rate (rad/s) with variances, held until the next reading."""
        stamp = float(stamp)
        self._record({"type": "odom", "stamp": stamp, "v": float(v), "yaw_rate": float(yaw_rate),
                      "var_v": float(var_v), "var_w": float(var_w)})
        newest = self.stamps[-1] if self.stamps else None
        ok = self.odometry.add_twist(stamp, float(v), float(yaw_rate), float(var_v), float(var_w), newest)
        self._counts["odometry" if ok else "odom_late"] += 1   # a late reading cannot change committed odometry

    def add_odometry_pose(self, stamp: float, pose: np.ndarray, cov: np.ndarray | None = None) -> None:
        """Odometry in pose form (SLAM, wheel odometry, nav_msgs/Odometry poses).

        Args:
            stamp: seconds; time order, before the frames it covers (like ``add_odometry``).
            pose: [3] (x, y, yaw) of the odometry source in its own fixed frame (m, rad CCW). Only the
                motion between consecutive poses is used (``BetweenFactorPose2`` between the frames,
                interpolated to the frame stamps); the absolute pose is never a fix.
            cov: optional [3, 3] covariance of the motion since the previous ``add_odometry_pose``, in
                GTSAM's Pose2 tangent (dx, dy, dtheta) of the earlier pose's body frame; None: the
                configured noise per metre and per radian (``odometry.pose``).
        """
        stamp = float(stamp)
        z = np.asarray(pose, float).reshape(3)
        c = None if cov is None else np.asarray(cov, float).reshape(3, 3)
        rec = {"type": "odom_pose", "stamp": stamp, "pose": z.tolist()}
        if c is not None:
            rec["cov"] = c.tolist()
        self._record(rec)
        ok = self.odometry.add_pose(stamp, z, c, self.stamps[-1] if self.stamps else None)
        self._counts["odometry" if ok else "odom_late"] += 1

    def add_gps(self, stamp: float, lat: float, lon: float, cov_enu, receiver: str = "default") -> GateResult:
        """A GNSS fix (degrees) with its ENU covariance [2, 2] m²; attaches to the nearest frame.
        ``receiver`` names its Gauss-Markov bias state (one of ``states.gps_receivers``)."""
        stamp = float(stamp)
        cov = np.asarray(cov_enu, float).reshape(2, 2)
        rec = {"type": "gps", "stamp": stamp, "lat": float(lat), "lon": float(lon), "cov": cov.tolist()}
        if receiver != "default":
            rec["receiver"] = receiver
        self._record(rec)
        self._counts["gps_received"] += 1
        r = self.states.receiver_index(receiver)
        p = enu_from_geodetic(self.origin, lat, lon)
        if not self.stamps or stamp > self.stamps[-1]:
            self._pending_gps.append((stamp, p, cov, r))
            return GateResult(False, float("nan"), float("nan"), "pending", "gps", None, stamp)
        return self._attach_gps(stamp, p, cov, r)

    def add_visual(self, frame: int | float, pose_map, cov_map, converged: bool,
                   quality: dict | None = None, cov_inlier_map: np.ndarray | None = None) -> GateResult:
        """A PureACL result for the frame with this key (int) or image stamp (float).

        Args:
            pose_map: [3] T_body2map (x, y, yaw) in ENU metres and radians (a torch ``Pose2 []`` is taken
                too). cov_map: [3, 3] (x, y, yaw) in map axes.
            cov_inlier_map: [3, 3] map axes, or None: the covariance of the fix's inlier component, where its
                uncertainty model is a mixture (``visual.inlier.mixture``).
        """
        key = self._resolve_key(frame)
        z = to_gtsam(pose_map)
        cov = np.asarray(cov_map, float).reshape(3, 3)
        stamp = self.stamps[key] if key is not None else float(frame)
        cov_in = None if cov_inlier_map is None else np.asarray(cov_inlier_map, float).reshape(3, 3)
        rec = {"type": "visual", "stamp": stamp, "key": key, "pose": [z.x(), z.y(), z.theta()],
               "cov_map": cov.tolist(), "converged": bool(converged), "quality": _plain(quality or {})}
        if cov_in is not None:
            rec["cov_inlier_map"] = cov_in.tolist()
        self._record(rec)
        cov = cov * self.conf["visual"]["cov_scale"]
        self._counts["visual_received"] += 1
        if key is None:
            return self._decide(False, np.nan, np.nan, "unknown_frame", "visual", None, stamp)
        reason = "ok"
        if not converged:
            if self.conf["visual"]["nonconverged"] == "reject":
                return self._decide(False, np.nan, np.nan, "not_converged", "visual", key, stamp)
            cov, reason = cov * self.conf["visual"]["inflate"], "inflated"
        p_in, pol = (quality or {}).get("inlier_prob"), self.conf["visual"]["inlier"]
        if p_in is not None and np.isfinite(p_in):
            if p_in < pol["min_prob"]:
                return self._decide(False, np.nan, np.nan, "low_inlier_prob", "visual", key, stamp)
            if pol["weight"]:
                cov = cov / max(float(p_in), 0.05)
        m = Measurement("visual", key, stamp, z, cov, reason)
        if pol["mixture"] and cov_in is not None and p_in is not None and reason == "ok":
            m.extra["mixture"] = _mixture(float(p_in), cov, cov_in * self.conf["visual"]["cov_scale"])
        return self._submit(m)

    # decisions -----------------------------------------------------------------------------
    def _decide(self, accepted: bool, d2: float, thr: float, reason: str, kind: str, key, stamp,
                undo: str | None = None, was_accepted: bool = False) -> GateResult:
        """Record one decision; ``undo`` = the reason of an earlier decision of the same measurement that this
        one replaces (``was_accepted``: that one accepted it; a re-initialisation re-decides the measurements
        it starts from), so each measurement counts once."""
        r = GateResult(bool(accepted), float(d2), float(thr), reason, kind, key, float(stamp))
        if undo is not None:
            self._counts[f"{kind}_{'accepted' if was_accepted else 'rejected'}"] -= 1
            self._counts[f"{kind}_{undo}"] -= 1
            self._counts["redecided"] += 1
        self._counts[f"{kind}_{'accepted' if accepted else 'rejected'}"] += 1
        if len(self._decisions) == self._decisions.maxlen:
            self._counts["decisions_overflow"] += 1     # the caller did not drain decisions(); still counted
        self._counts[f"{kind}_{reason}"] += 1
        self._decisions.append(r)
        return r

    def _submit(self, m: Measurement) -> GateResult:
        if not self.initialized or m.key < self.seg_start:
            if m.key < self.seg_start:
                return self._decide(False, np.nan, np.nan, "too_late", m.kind, m.key, m.stamp, m.extra.get("decided"),
                                    m.extra.get("decided_accepted", False))
            self._buffer.append(m)
            self._try_initialize()
            return GateResult(False, float("nan"), float("nan"), "pending", m.kind, m.key, m.stamp)
        return self._process(m)

    def _process(self, m: Measurement) -> GateResult:
        """Gate one measurement against the predicted marginal of its frame, then add it."""
        undo, was_accepted = m.extra.get("decided"), m.extra.get("decided_accepted", False)
        if m.key > self._last_key or not self.backend.alive(self.stamps[m.key]):
            return self._decide(False, np.nan, np.nan, "too_late", m.kind, m.key, m.stamp, undo, was_accepted)
        x_hat = self.backend.estimate(m.key)
        e, S = self._innovation(m, x_hat)
        d2, thr = F.mahalanobis2(e, S), self.gate.threshold[m.kind]
        if not self.gate.passes(m.kind, d2):
            self._rejected.append(m)
            self._streaks.rejected(m)
            result = self._decide(False, d2, thr, "gate", m.kind, m.key, m.stamp, undo, was_accepted)
            self._check_kidnap()
            return result
        self._streaks.accepted(m.kind)
        graph = gtsam.NonlinearFactorGraph()
        graph.add(self.gate.factor(m))
        self._push(graph, [m.kind])
        if self._keeps_graph():
            self._accepted_ids.add((m.kind, m.key, m.stamp))
        self.backend.update(graph, gtsam.Values(), {})
        result = self._decide(True, d2, thr, m.reason, m.kind, m.key, m.stamp, undo, was_accepted)
        if not self._divergence.enabled:
            return result
        if m.kind != "visual":
            self._divergence.accepted_other(m)
        else:
            G = G_body2map(x_hat.theta())     # e, S are in x_hat's tangent
            self._divergence.accepted(m, G @ e, G @ S @ G.T)
            if self._divergence.triggered():
                self._counts["divergence"] += 1
                self._restart(self._divergence.measurements(), accepted=True)
        return result

    def _innovation(self, m: Measurement, x_hat: gtsam.Pose2) -> tuple[np.ndarray, np.ndarray]:
        """Innovation and its covariance (:meth:`Gate.innovation`) of a measurement against its frame's current
        estimate ``x_hat`` and marginal (and the marginal of the map offset / GPS bias it also measures)."""
        sk = self.gate.state_key(m.kind, m.key, m.receiver)
        state = None if sk is None else (self.backend.estimate_point(sk), self.backend.marginal_key(sk))
        return self.gate.innovation(m.kind, x_hat, self.backend.marginal(m.key), m.z, m.cov, state)

    def _keeps_graph(self) -> bool:
        return self.conf["store_graph"] and self.conf["mode"] == "full"

    def _push(self, graph: gtsam.NonlinearFactorGraph, kinds: list[str]) -> None:
        if self._keeps_graph():
            self._graph.push_back(graph)
            self._graph_kinds.extend(kinds)

    # frames --------------------------------------------------------------------------------
    def _commit_frame(self, key: int) -> None:
        graph, kinds = self._link_factors(key)
        values = gtsam.Values()
        # the error states enter every factor linearly and are never relinearised (isam2.state_relinearize_
        # threshold): a zero linearisation point loses nothing and needs no estimate of the previous states
        c = np.zeros(2) if self.conf["states"]["odometry"] else None
        prev = self.backend.estimate(key - 1)
        self.states.place(key, prev.compose(self._between[key][0]))
        self._link_values(key, values, prev, c, [np.zeros(2)] * len(self.states.receivers))
        self._push(graph, kinds)
        self._freeze_leaving(self.stamps[key])
        self.backend.update(graph, values, {key: self.stamps[key]})
        self._last_key = key
        self._prune_between()

    def _link_factors(self, k: int) -> tuple[gtsam.NonlinearFactorGraph, list[str]]:
        """Factors from frame k-1 to k: odometry (with the odometry-error state when it has one) and the
        steps of the sensor-error states."""
        graph, kinds = gtsam.NonlinearFactorGraph(), []
        delta, cov = self._between[k]
        J = self._Jc.get(k)
        graph.add(F.odom_state_factor(k - 1, k, delta, J, cov) if J is not None
                  else F.between_factor(k - 1, k, delta, cov))
        kinds.append("odom")
        g, kk = self.states.steps(k, self.stamps[k] - self.stamps[k - 1])
        graph.push_back(g)
        kinds += kk
        return graph, kinds

    def _link_values(self, k: int, values: gtsam.Values, prev: gtsam.Pose2, c: np.ndarray | None,
                     biases: list[np.ndarray]) -> None:
        """Initial values of frame k (pose, error states) from frame k-1's."""
        delta = self._between[k][0]
        J = self._Jc.get(k)
        if J is not None and c is not None:
            delta = delta.compose(gtsam.Pose2.Expmap(J @ c))
        values.insert(frame_key(k), prev.compose(delta))
        self.states.step_values(k, self.stamps[k] - self.stamps[k - 1], values, c, biases)

    # map offset ----------------------------------------------------------------------------
    def map_offsets(self) -> dict[str, dict]:
        """Current map-offset estimate per area seen: ``{area: {"offset": [2], "cov": [2, 2] or None, "frame": k}}``
        (the newest frame of the area still in the solver, else the one it had when its last frame left)."""
        if not self._mo:
            return {}
        out = {a: {"offset": m.tolist(), "cov": None if P is None else P.tolist(), "frame": k}
               for a, (m, P, k) in self._offset_left.items()}
        if self.initialized:
            for k in range(self._last_key, self.seg_start - 1, -1):
                a = self.states.area.get(k)
                if a is None or not self.backend.alive(self.stamps[k]) or (a in out and out[a]["frame"] >= k):
                    continue
                mk = F.map_offset_key(k)
                if self.backend.has(mk):
                    out[a] = {"offset": self.backend.estimate_point(mk).tolist(),
                              "cov": self.backend.marginal_key(mk).tolist(), "frame": k}
        return out

    def predict_in_map(self, stamp: float) -> tuple[np.ndarray, np.ndarray] | None:
        """:meth:`predict` in the satellite map's frame, where PureACL's prior belongs: the map offset's estimate
        (if the state exists) added to the position. The covariance is the prediction's: the offset's own
        uncertainty is left out, because PureACL's calibrated covariance already covers the maps' typical
        misregistration (it is fitted against the world pose on maps shifted as the simulator shifts them).
        The service and ``pureacl drift --visual model`` start PureACL from it."""
        pred = self.predict(stamp)
        if pred is None:
            return None
        pose, cov = np.array(pred[0], float), np.array(pred[1], float)
        off = self.map_offset()
        if off is not None:
            pose[:2] += off[0]
        return pose, cov

    def map_offset(self, key: int | None = None) -> tuple[np.ndarray, np.ndarray] | None:
        """(offset [2], cov [2, 2]) at frame ``key`` (default the newest; None without the state): add it to a
        world position to get the position in the satellite map (e.g. where to cut the next patch)."""
        if not (self._mo and self.initialized):
            return None
        k = self._last_key if key is None else int(key)
        mk = F.map_offset_key(k)
        if not (self.seg_start <= k <= self._last_key and self.backend.alive(self.stamps[k]) and self.backend.has(mk)):
            return None
        return self.backend.estimate_point(mk), self.backend.marginal_key(mk)

    def _freeze_leaving(self, new_stamp: float) -> None:
        """Fixed lag: remember the final estimate of frames the next update marginalises."""
        if not self.backend.fixed_lag:
            return
        cutoff = new_stamp - self.conf["lag_s"] + 1e-6
        while self._freeze_next <= self._last_key and self.stamps[self._freeze_next] <= cutoff:
            k = self._freeze_next
            if self.conf["keep_trajectory"]:
                self._frozen[k] = from_gtsam(self.backend.estimate(k))
            if self.states.leaves_area(k):
                mk = F.map_offset_key(k)       # the last frame of an area visit leaves: keep its offset
                est = (self.backend.estimate_point(mk), self.backend.marginal_key(mk), k)
                self._offset_left[self.states.area[k]] = est
            self._freeze_next += 1

    def _prune_between(self) -> None:
        if self.backend.fixed_lag:
            while self._between:      # keys were inserted in increasing order
                k = next(iter(self._between))
                if k >= self._last_key - 2 or self.backend.alive(self.stamps[k]):
                    break
                del self._between[k]
                self._Jc.pop(k, None)

    def _prune_odometry(self) -> None:
        """Keep the readings of the last ``odom_keep_s`` before the latest frame (for predict) and newer."""
        self.odometry.prune(self.stamps[-1] - self.conf["odom_keep_s"])

    def _resolve_key(self, frame: int | float) -> int | None:
        if isinstance(frame, (int, np.integer)):
            return int(frame) if 0 <= frame < len(self.stamps) else None
        i = self._nearest(float(frame))
        return i if i is not None and abs(self.stamps[i] - float(frame)) <= self.conf["visual"]["frame_tol_s"] else None

    def _nearest(self, stamp: float) -> int | None:
        if not self.stamps:
            return None
        j = bisect.bisect_left(self.stamps, stamp)
        cands = [i for i in (j - 1, j) if 0 <= i < len(self.stamps)]
        return min(cands, key=lambda i: (abs(self.stamps[i] - stamp), i))

    # gps -----------------------------------------------------------------------------------
    def _resolve_pending_gps(self) -> None:
        ready = [g for g in self._pending_gps if g[0] <= self.stamps[-1]]
        self._pending_gps = [g for g in self._pending_gps if g[0] > self.stamps[-1]]
        for stamp, p, cov, r in ready:
            self._attach_gps(stamp, p, cov, r)

    def _attach_gps(self, stamp: float, p: np.ndarray, cov: np.ndarray, receiver: int = 0) -> GateResult:
        key = self._nearest(stamp)
        dt = abs(self.stamps[key] - stamp)
        if dt > self.conf["gps"]["max_dt"]:
            return self._decide(False, np.nan, np.nan, "no_frame", "gps", None, stamp)
        v = self._speed[key]
        cov = cov * self.conf["gps"]["cov_scale"] + np.eye(2) * (v * dt) ** 2
        return self._submit(Measurement("gps", key, stamp, p, cov, extra={"receiver": receiver}))

    # start-up and kidnapping ---------------------------------------------------------------
    def _try_initialize(self) -> None:
        if not self.stamps or not self._buffer:
            return
        dr = dead_reckoning(self._between, self.seg_start, len(self.stamps))
        found = self.initializer.find(self._buffer, dr, self.seg_start)
        if found is not None:
            self._start(*found, dr)

    def _start(self, T_dr2map: gtsam.Pose2, cov_body: np.ndarray, dr) -> None:
        """Insert the dead-reckoned frames, a start-up prior, then gate the buffered measurements."""
        s = self.seg_start
        for k in range(s, len(self.stamps)):
            self.states.place(k, T_dr2map.compose(dr[k - s]))
        graph, values = gtsam.NonlinearFactorGraph(), gtsam.Values()
        graph.add(F.prior_factor(s, T_dr2map, cov_body))
        kinds = ["startup"]
        g, kk = self.states.priors(s, values)
        graph.push_back(g)
        kinds += kk
        for k in range(s, len(self.stamps)):
            values.insert(frame_key(k), T_dr2map.compose(dr[k - s]))
            if k > s:
                g, kk = self._link_factors(k)
                graph.push_back(g)
                kinds += kk
                for key in self.states.keys(k):
                    values.insert(key, self.states.value(key, k))
        self._push(graph, kinds)
        self.backend.update(graph, values, {k: self.stamps[k] for k in range(s, len(self.stamps))})
        self._last_key = len(self.stamps) - 1
        self.initialized = True
        self._counts["initializations"] += 1
        self._freeze_marginalised(values)
        buffered, self._buffer = sorted(self._buffer, key=lambda m: (m.key, m.kind, m.stamp)), []
        backend, divergence = self.backend, self._divergence
        divergence.window_paused = True      # the fixes it starts from do not re-trigger it
        for m in buffered:
            # a re-initialisation triggered by one of these (kidnap) starts a new segment: the rest are
            # decided against that one (too_late when older than it), never against a discarded solver
            self._process(m) if self.backend is backend else self._submit(m)
        divergence.window_paused = False
        divergence.clear()

    def _freeze_marginalised(self, values: gtsam.Values) -> None:
        """Fixed lag: a segment that starts late (start-up or re-initialisation long after its first frame)
        spans more than the lag, so its first update already marginalises the oldest frames; their final
        estimate is the start-up value (``_freeze_leaving`` only sees frames that leave a later update)."""
        if not self.backend.fixed_lag:
            return
        live = self.backend.live_indices()
        while self._freeze_next <= self._last_key and self._freeze_next not in live:
            if self.conf["keep_trajectory"]:
                self._frozen[self._freeze_next] = from_gtsam(values.atPose2(frame_key(self._freeze_next)))
            self._freeze_next += 1

    def _check_kidnap(self) -> None:
        if self._streaks.triggered():
            self._restart(self._streaks.measurements(), accepted=False)

    def _restart(self, measurements: list[Measurement], accepted: bool) -> None:
        """Re-initialise from ``measurements`` (a rejection streak, or the accepted fixes that disagree): a new
        segment from the oldest one's frame, started from them as at start-up. Each is decided again, and its
        earlier decision is taken back from the counters."""
        self._counts["reinit"] += 1
        r = [m for m in measurements if all(k in self._between for k in range(m.key + 1, len(self.stamps)))]
        if not r:
            return
        start = min(m.key for m in r)
        self._freeze_all()
        for k in range(start, len(self.stamps)):
            self._frozen.pop(k, None)
        self._reset_segment(start)
        self._buffer = [Measurement(m.kind, m.key, m.stamp, m.z, m.cov, m.reason,
                                    {**m.extra, "decided": m.reason if accepted else "gate",
                                     "decided_accepted": accepted}) for m in r]
        self._try_initialize()

    def _freeze_all(self) -> None:
        if not self.initialized:
            return
        est = self.backend.all_estimates()
        for k in range(self.seg_start, self._last_key + 1):
            if est.exists(frame_key(k)):
                self._frozen[k] = from_gtsam(est.atPose2(frame_key(k)))

    # outputs -------------------------------------------------------------------------------
    def estimate(self, key: int) -> tuple[np.ndarray, np.ndarray] | None:
        """Current estimate of frame ``key`` (x, y, yaw) [3] and its map-axes covariance [3, 3] (None if unknown)."""
        if not self.initialized or not (self.seg_start <= key <= self._last_key) \
                or not self.backend.alive(self.stamps[key]):
            return None
        x = self.backend.estimate(key)
        return from_gtsam(x), cov_body_to_map(self.backend.marginal(key), x.theta())

    def latest(self) -> tuple[int, float, np.ndarray, np.ndarray] | None:
        """(key, stamp, pose [3], map-axes cov [3, 3]) of the newest frame in the solver."""
        if not self.initialized:
            return None
        k = self._last_key
        pose, cov = self.estimate(k)
        return k, self.stamps[k], pose, cov

    def predict(self, stamp: float) -> tuple[np.ndarray, np.ndarray] | None:
        """Fused pose (x, y, yaw) [3] and map-axes covariance [3, 3] at ``stamp``: the newest estimate at or
        before it plus odometry."""
        if not self.initialized:
            return None
        k = self._last_key
        while k > self.seg_start and self.stamps[k] > stamp and self.backend.alive(self.stamps[k - 1]):
            k -= 1
        x, P = self.backend.estimate(k), self.backend.marginal(k)
        if stamp <= self.stamps[k]:
            return from_gtsam(x), cov_body_to_map(P, x.theta())
        delta, Q, J = self.odometry.motion(self.stamps[k], float(stamp))
        if J is not None:                   # the current odometry-error estimate and its uncertainty
            ck = F.odom_state_key(k)
            delta = delta.compose(gtsam.Pose2.Expmap(J @ self.backend.estimate_point(ck)))
            Q = Q + J @ self.backend.marginal_key(ck) @ J.T
        A = F.Ad_inv(delta)
        P_pred = A @ P @ A.T + Q
        y = x.compose(delta)
        return from_gtsam(y), cov_body_to_map(P_pred, y.theta())

    def trajectory(self) -> tuple[np.ndarray, np.ndarray]:
        """Stamps [K] and (x, y, yaw) [K, 3] of every frame with an estimate (frozen or live)."""
        rows = dict(self._frozen)
        if self.initialized:
            est = self.backend.all_estimates()
            for k in range(self.seg_start, self._last_key + 1):
                if est.exists(frame_key(k)):
                    rows[k] = from_gtsam(est.atPose2(frame_key(k)))
        keys = sorted(rows)
        return np.array([self.stamps[k] for k in keys]), np.array([rows[k] for k in keys]).reshape(-1, 3)

    def decisions(self) -> list[GateResult]:
        """Decisions made since the last call (including those on earlier "pending" results)."""
        out = list(self._decisions)
        self._decisions.clear()
        return out

    def stats(self) -> dict:
        """Counters: frames, odometry, {gps,visual}_{received,accepted,rejected,<reason>}, reinit, ..."""
        base = ["frames", "odometry", "odom_late", "initializations", "reinit"] + [
            f"{k}_{s}" for k in ("gps", "visual") for s in ("received", "accepted", "rejected")]
        out = {k: 0 for k in base}
        out.update({k: v for k, v in self._counts.items() if not k.endswith("_before")})
        out.update(updates=self.backend.updates + self._counts["updates_before"],
                   qr_fallbacks=self.backend.fallbacks + self._counts["qr_fallbacks_before"],
                   initialized=self.initialized, mode=self.conf["mode"],
                   pending_gps=len(self._pending_gps), buffered=len(self._buffer))
        return out

    def rejected(self) -> list[dict]:
        """Every gate rejection (kind, key, stamp, measurement) for reporting or offline re-gating;
        ``accepted_later`` (full mode) marks one a later segment accepted (a re-initialisation's streak)."""
        return [{"kind": m.kind, "key": m.key, "stamp": m.stamp, "z": _zlist(m.z), "cov": m.cov.tolist(),
                 "receiver": m.extra.get("receiver", 0),
                 "accepted_later": (m.kind, m.key, m.stamp) in self._accepted_ids} for m in self._rejected]

    def to_log(self) -> list[dict]:
        """The measurement log (docs/CONTRACTS.md "Measurement log"): header first, then every input."""
        if self._log is None:
            raise RuntimeError("measurement log not recorded (conf record=False)")
        return self._log.records()

    def write_log(self, path: str | Path) -> None:
        write_log(path, self.to_log())

    # batch ---------------------------------------------------------------------------------
    def graph(self, include_startup: bool = False) -> gtsam.NonlinearFactorGraph:
        """Stored factors of the current segment (full mode). Start-up priors are left out when
        an absolute measurement was accepted, which makes the result independent of arrival order."""
        absolute = any(k in ("visual", "gps") for k in self._graph_kinds)
        g = gtsam.NonlinearFactorGraph()
        for i, kind in enumerate(self._graph_kinds):
            if kind != "startup" or include_startup or not absolute:
                g.add(self._graph.at(i))
        return g

    def smooth(self, max_iterations: int = 100) -> dict[int, np.ndarray]:
        """Deterministic batch Levenberg-Marquardt over every stored factor of every segment (full mode):
        one (x, y, yaw) [3] per frame of the drive, re-initialisations included (see :meth:`batch_problem`)."""
        if not self._keeps_graph():
            raise RuntimeError("smooth() needs mode='full' and store_graph=True")
        if not self.initialized and not self._closed:
            return {}
        graph, initial, keys = self.batch_problem()
        values = batch_optimize(graph, initial, max_iterations)
        return {k: from_gtsam(values.atPose2(frame_key(k))) for k in keys}

    def batch_problem(self) -> tuple[gtsam.NonlinearFactorGraph, gtsam.Values, list[int]]:
        """(graph, initial values, frame keys) of the whole drive for offline smoothing (full mode).

        Every segment (a re-initialisation starts one) contributes its stored factors on its own frames;
        odometry links consecutive segments into one graph unless the link is inconsistent with both
        segments' estimates (a true discontinuity: a kidnapped vehicle or a jump of the absolute sensor),
        in which case the segments are solved side by side, each from its own measurements. A trailing
        segment that never initialised hangs off the previous one by odometry.
        """
        if not self._keeps_graph():
            raise RuntimeError("batch_problem() needs mode='full' and store_graph=True")
        segs = list(self._closed) + ([(self.seg_start, self._graph, self._graph_kinds)] if self.initialized else [])
        if not segs:
            raise RuntimeError("the log never initialised the engine (no absolute measurements)")
        n = len(self.stamps)
        ends = [s for s, _, _ in segs[1:]] + [self.seg_start if not self.initialized else n]
        graph, starts = gtsam.NonlinearFactorGraph(), []
        for (start, g, kinds), end in zip(segs, ends):
            if start < end:                       # a re-initialisation at a segment's own start empties it
                graph.push_back(segment_factors(g, kinds, start, end, self.conf["startup"]["min_fixes"]))
                starts.append(start)
        initial = self._initial_values()
        for k in range(ends[-1], n):              # uninitialised tail: odometry from the last segment
            graph.push_back(self._link_factors(k)[0])
        junctions = starts[1:]
        if junctions:
            values = batch_optimize(graph, initial)
            for k in self._consistent_junctions(graph, values, junctions):
                graph.push_back(self._link_factors(k)[0])
        return graph, initial, list(range(n))

    def _initial_values(self) -> gtsam.Values:
        """Online estimates (frozen earlier segments + the current one); odometry where there is none."""
        stamps, traj = self.trajectory()
        rows = {self._nearest(t): r for t, r in zip(stamps, traj)}
        values = gtsam.Values()
        for k in range(len(self.stamps)):
            if k in rows:
                p = gtsam.Pose2(*rows[k])
            else:
                p = values.atPose2(frame_key(k - 1)).compose(self._between[k][0])
            values.insert(frame_key(k), p)
            for key in self.states.keys(k):
                values.insert(key, self.states.value(key, k))
        return values

    def _consistent_junctions(self, graph: gtsam.NonlinearFactorGraph, values: gtsam.Values,
                              junctions: list[int]) -> list[int]:
        """Segment starts whose odometry link agrees with the separately smoothed segments (chi-square gate)."""
        marg, thr = marginals(graph, values), self.gate.threshold["link"]
        return [k for k in junctions if link_consistent(marg, values, k, *self._between[k], thr)]


def _zlist(z) -> list[float]:
    return from_gtsam(z).tolist() if isinstance(z, gtsam.Pose2) else np.asarray(z).tolist()


def _mixture(p: float, cov: np.ndarray, cov_in: np.ndarray) -> tuple[float, np.ndarray, np.ndarray] | None:
    """(p, inlier cov, outlier cov) of a fix whose moment-matched covariance ``cov = cov_in + (1 - p) D`` is
    given with its inlier component ``cov_in``: the outlier component is ``cov_in + D``. None where that is
    not a proper mixture (p outside (0, 1), or cov - cov_in not positive semi-definite)."""
    if not (0.0 < p < 1.0) or not np.isfinite(cov_in).all():
        return None
    D = (cov - cov_in) / (1.0 - p)
    D = 0.5 * (D + D.T)
    if np.linalg.eigvalsh(D).min() < -1e-9 * max(1.0, float(np.abs(D).max())):
        return None
    return p, cov_in, cov_in + D


def _plain(d: dict) -> dict:
    """JSON-safe copy of a quality dict (tensors/arrays -> floats or lists)."""
    out = {}
    for k, v in d.items():
        try:
            out[k] = v.tolist() if hasattr(v, "tolist") else (float(v) if not isinstance(v, (str, bool)) else v)
        except (TypeError, ValueError):
            out[k] = str(v)
    return out


