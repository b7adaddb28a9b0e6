"""Per-vehicle processing without any zenoh: validation, fusion, localization, journal.

:class:`VehicleProcessor` turns validated measurements into fusion calls and output
messages. The zenoh server (:mod:`service.server`) drives one per vehicle from a worker
thread; offline processing (:func:`service.offline.process_drive`) drives the same class
from a loop, so online and offline results agree by construction.
"""

from __future__ import annotations

import logging
import math
import threading
import time
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np

from pureacl.geometry import GeoOrigin

from .journal import Journal
from .localizer import Localizer
from .protocol import BadInput, ErrorCode, FrameError, GpsMsg, InternalError, OdomMsg, OdomPoseMsg, ServiceError
from .provisional import ProvisionalPose, ReceiverNoise

if TYPE_CHECKING:  # gtsam only where an engine is built (service.factories)
    from fusion.engine import FusionEngine

log = logging.getLogger(__name__)


@dataclass
class Output:
    """A message to publish: ``stream`` is ``pose/fused`` or ``pose/visual``; ``body`` its JSON fields."""

    stream: str
    body: dict[str, Any]


@dataclass
class StreamClock:
    """Last accepted stamp per stream and the newest stamp seen, for backwards/future checks."""

    max_future_s: float
    last: dict[str, float] = field(default_factory=dict)
    newest: float | None = None

    def check(self, stream: str, stamp: float) -> None:
        prev = self.last.get(stream)
        if prev is not None and stamp <= prev:
            raise BadInput(ErrorCode.STAMP_BACKWARDS,
                           f"{stream} stamp {stamp:.6f} is not after the previous {prev:.6f}")
        if self.newest is not None and stamp > self.newest + self.max_future_s:
            raise BadInput(ErrorCode.STAMP_FUTURE, f"{stream} stamp {stamp:.3f} lies {stamp - self.newest:.1f} s "
                                                   f"after the newest stamp (limit {self.max_future_s} s)")

    def accept(self, stream: str, stamp: float) -> None:
        self.last[stream] = stamp
        self.newest = stamp if self.newest is None else max(self.newest, stamp)


class VehicleProcessor:
    """Fusion + localization of one vehicle; methods are called from one thread.

    Args:
        name: vehicle name.
        engine: a ``fusion.FusionEngine`` (see docs/CONTRACTS.md "Fusion API").
        localizer: a :class:`service.localizer.Localizer`.
        origin: the ENU origin of ``engine`` and ``localizer``.
        journal: measurement/pose journal (replayed by :meth:`restore`).
        max_future_s: stamps further ahead of the newest stamp are rejected.
        visual_every: localize every n-th camera set (the others are fused from odometry and GPS).
        engine_factory: builds a fresh engine; when given, an engine exception rebuilds the engine
            from the journal (the failing measurement is dropped and reported as ``internal``).
        startup_prior: ``(max_sigma_xy m, max_sigma_yaw rad)``: before fusion's start-up, PureACL runs from
            the provisional pose (GPS + odometry) when its standard deviations are within these; None: never.
        receiver: the GPS receiver's error model for the provisional heading (:class:`ReceiverNoise`); None:
            each fix's reported sigma.
    """

    def __init__(self, name: str, engine: FusionEngine, localizer: Localizer, origin: GeoOrigin, journal: Journal,
                 max_future_s: float = 60.0, visual_every: int = 1,
                 engine_factory: Callable[[], FusionEngine] | None = None,
                 startup_prior: tuple[float, float] | None = None, receiver: ReceiverNoise | None = None):
        self.name, self.engine, self.localizer, self.origin, self.journal = name, engine, localizer, origin, journal
        self.visual_every = max(1, int(visual_every))
        self.startup_prior = startup_prior
        self.receiver = receiver
        self.provisional = ProvisionalPose(receiver=receiver)
        self.n_sets = 0  # camera sets added (journaled ones included); GPS anchor frames are not sets
        self._gps_waiting: list[float] = []  # stamps of GPS fixes newer than the newest frame
        self.engine_factory = engine_factory
        self.pending: list[Output] = []  # outputs recovered by a rebuild, published by the caller
        self.frame_errors: list[ServiceError] = []  # localizer errors of fused frames (pop_errors)
        self._key_map: dict[int, int] = {}  # journaled frame key -> engine key (differ only after a rebuild gap)
        self.last_localize_ms = 0.0
        self.n_frames = 0  # frames added to the engine (journaled ones included)
        self.clock = StreamClock(max_future_s)
        self.counters: Counter = Counter()
        self.rejected: Counter = Counter()  # fusion gate decisions by reason
        self.published: set[float] = set()
        self.lock = threading.Lock()  # guards the snapshots below (read by queryables)
        self.trajectory_snapshot: tuple[np.ndarray, np.ndarray] = (np.zeros(0), np.zeros((0, 3)))
        self.stats_snapshot: dict = {}

    # restart ------------------------------------------------------------------------------
    def restore(self) -> list[Output]:
        """Replay the journal into the engine; returns fused poses journaled but never published."""
        frames: dict[int, float] = {}
        for rec in self.journal.measurements(self.name):
            try:
                self._apply(rec)
            except Exception as e:  # a record the engine cannot take again: skip it, keep the rest
                log.warning("journal replay of %s: %s record at %.3f failed: %s", self.name, rec["type"],
                            rec["stamp"], e)
                self.counters["restore_errors"] += 1
                continue
            if rec["type"] == "frame" and not rec.get("anchor"):
                frames[self._key_map[rec["key"]]] = rec["stamp"]
            self.counters[f"restored_{rec['type']}"] += 1
        self.engine.decisions()
        self.published = set(self.journal.published_stamps(self.name, "fused"))
        outs = []
        last = max(self.published, default=-math.inf)
        for key, stamp in sorted(frames.items()):
            if stamp > last:  # in flight at the crash: journaled, never published
                out = self._fused_output(key, stamp)
                if out is not None and self._claim(out):
                    outs.append(out)
        self._snapshot()
        return outs

    def _apply(self, rec: dict) -> None:
        t, stamp = rec["type"], rec["stamp"]
        if t == "odom_pose":
            cov = np.asarray(rec["cov"], float) if rec.get("cov") is not None else None
            self.engine.add_odometry_pose(stamp, np.asarray(rec["pose"], float), cov)
            self.provisional.on_odom_pose(stamp, np.asarray(rec["pose"], float),
                                          float(cov[2, 2]) if cov is not None else 1e-4)
            self.clock.accept("odom", stamp)
        elif t == "odom":
            self.engine.add_odometry(stamp, rec["v"], rec["yaw_rate"], rec["var_v"], rec["var_w"])
            self.provisional.on_odom(stamp, rec["v"], rec["yaw_rate"], rec["var_v"], rec["var_w"])
            self.clock.accept("odom", stamp)
        elif t == "gps":
            cov = np.asarray(rec["cov"], float)
            self.engine.add_gps(stamp, rec["lat"], rec["lon"], cov)
            self.provisional.on_gps(stamp, self.origin.to_enu(rec["lat"], rec["lon"])[:2], cov)
            self.clock.accept("gps", stamp)
            if not self.engine.stamps or stamp > self.engine.stamps[-1]:
                self._gps_waiting.append(stamp)
        elif t == "frame":
            self._key_map[rec["key"]] = self.engine.add_frame(stamp)
            self._gps_waiting = [g for g in self._gps_waiting if g > stamp]
            self.n_frames += 1
            if not rec.get("anchor"):
                self.clock.accept("frame", stamp)
                self.n_sets += 1
        elif t == "visual":
            self.engine.add_visual(self._key_map.get(rec["key"], rec["key"]), np.asarray(rec["pose"], float),
                                   np.asarray(rec["cov_map"], float), bool(rec["converged"]), rec.get("quality"),
                                   rec.get("cov_inlier_map"))

    def _recover(self, err: Exception) -> InternalError:
        """After an engine exception: rebuild the engine from the journal (if possible)."""
        log.error("fusion engine of %s failed: %s: %s", self.name, type(err).__name__, err)
        self.counters["engine_failures"] += 1
        if self.engine_factory is None:
            return InternalError(f"fusion failed: {type(err).__name__}: {err}")
        self.engine = self.engine_factory()
        self.clock = StreamClock(self.clock.max_future_s)
        self.n_frames, self.n_sets, self._key_map, self._gps_waiting = 0, 0, {}, []
        self.provisional = ProvisionalPose(receiver=self.receiver)
        self.pending += self.restore()
        self.counters["engine_rebuilds"] += 1
        return InternalError(f"fusion failed ({type(err).__name__}: {err}); the measurement was dropped and the "
                             "engine rebuilt from the journal")

    def pop_pending(self) -> list[Output]:
        out, self.pending = self.pending, []
        return out

    # measurements -------------------------------------------------------------------------
    def on_odom(self, m: OdomMsg | OdomPoseMsg) -> None:
        """Odometry in twist form (``FusionEngine.add_odometry``) or pose form (``add_odometry_pose``)."""
        self._guarded(self._on_odom_pose if isinstance(m, OdomPoseMsg) else self._on_odom, m)

    def on_gps(self, m: GpsMsg) -> None:
        self._guarded(self._on_gps, m)

    def on_camera_set(self, stamp: float, images: dict[str, np.ndarray]) -> list[Output]:
        """Localize one camera set at ``stamp``, fuse it and return the messages to publish.

        When PureACL fails for this set (``map_coverage`` off the satellite map, or a localizer exception) the
        frame is still fused from odometry and GPS and its fused pose returned; the error is queued for
        :meth:`pop_errors` (counted in ``counters.localize_errors`` and ``frames_without_prior``)."""
        return self._guarded(self._on_camera_set, stamp, images)

    def _guarded(self, fn, *args):
        try:
            return fn(*args)
        except ServiceError:
            raise
        except Exception as e:  # engine (or localizer) bug: keep serving on a consistent engine
            raise self._recover(e) from None

    def _on_odom(self, m: OdomMsg) -> None:
        self.clock.check("odom", m.stamp)
        rec = {"type": "odom", "stamp": m.stamp, "v": m.v, "yaw_rate": m.yaw_rate, "var_v": m.var_v,
               "var_w": m.var_yaw_rate}
        self.journal.append(self.name, rec)
        self._apply(rec)
        self.counters["odom"] += 1

    def _on_odom_pose(self, m: OdomPoseMsg) -> None:
        self.clock.check("odom", m.stamp)
        rec = {"type": "odom_pose", "stamp": m.stamp, "pose": m.pose.tolist()}
        if m.cov is not None:
            rec["cov"] = m.cov.tolist()
        self.journal.append(self.name, rec)
        self._apply(rec)
        self.counters["odom"] += 1

    def _on_gps(self, m: GpsMsg) -> None:
        self.clock.check("gps", m.stamp)
        rec = {"type": "gps", "stamp": m.stamp, "lat": m.lat, "lon": m.lon, "cov": m.cov_en.tolist()}
        self.journal.append(self.name, rec)
        self._apply(rec)
        self.counters["gps"] += 1
        self._count_decisions()

    @property
    def last_odom_stamp(self) -> float | None:
        return self.clock.last.get("odom")

    def _on_camera_set(self, stamp: float, images: dict[str, np.ndarray]) -> list[Output]:
        self.clock.check("frame", stamp)
        self._anchor_gps(stamp)
        prior = self._prior(stamp) if self.n_sets % self.visual_every == 0 else None
        T_init = prior[0] if prior is not None else None
        visual = self._localize(images, T_init, stamp, prior[1]) if prior is not None else None
        if T_init is None:
            self.last_localize_ms = 0.0
        key = self.engine.add_frame(stamp)
        self._gps_waiting = [g for g in self._gps_waiting if g > stamp]
        recs = [{"type": "frame", "stamp": stamp, "key": key}]
        c_in = getattr(visual, "cov_inlier_map", None)   # the mixture's inlier component, where the model has one
        if visual is not None:
            recs.append({"type": "visual", "stamp": stamp, "key": key, "pose": visual.pose.tolist(),
                         "cov_map": visual.cov_map.tolist(), "converged": bool(visual.converged),
                         "quality": visual.quality})
            if c_in is not None:                  # journaled for replays and smoothing
                recs[-1]["cov_inlier_map"] = np.asarray(c_in, float).tolist()
        self.journal.append(self.name, *recs)
        self.clock.accept("frame", stamp)
        self.n_frames += 1
        self.n_sets += 1
        outs = []
        if visual is not None:
            gate = self.engine.add_visual(key, visual.pose, visual.cov_map, visual.converged, visual.quality, c_in)
            outs.append(Output("pose/visual", self._visual_body(stamp, visual, T_init, gate)))
        else:
            self.counters["frames_without_prior"] += 1
        self.counters["frames"] += 1
        self._count_decisions()
        fused = self._fused_output(key, stamp) or self._provisional_output(key, stamp)
        stages = getattr(visual, "timing_ms", None) or {}
        fused.body["timing_ms"] = {"localize": self.last_localize_ms,
                                   **{k: float(stages[k]) for k in ("patch", "model") if k in stages}}
        if self._claim(fused):
            outs.append(fused)
        self._snapshot()
        return outs

    def _prior(self, stamp: float) -> tuple[np.ndarray, np.ndarray] | None:
        """PureACL's prior (pose [3], map-axes covariance [3, 3]): fusion's prediction in the map's frame (its map
        offset added, :meth:`fusion.engine.FusionEngine.predict_in_map`), or before start-up the provisional pose
        when it is certain enough (``startup_prior``); None: PureACL does not run for this set."""
        pred = self.engine.predict_in_map(stamp)
        if pred is not None:
            return pred[0], pred[1]
        if self.startup_prior is None:
            return None
        pose, cov = self.provisional.pose(stamp)
        sd = np.sqrt(np.diag(cov))
        return (pose, cov) if sd[0] <= self.startup_prior[0] and sd[2] <= self.startup_prior[1] else None

    def _anchor_gps(self, stamp: float) -> None:
        """Give every waiting GPS fix a frame to attach to: a fix whose nearest frame (the newest one or
        this set) would lie more than ``gps.max_dt`` away, because the camera frames around it were dropped,
        gets a frame of its own at its stamp (journaled as an ``anchor`` frame; no pose is published for it)."""
        max_dt = float(getattr(self.engine, "conf", {}).get("gps", {}).get("max_dt", 0.1))
        for g in sorted(self._gps_waiting):
            last = self.engine.stamps[-1] if self.engine.stamps else -math.inf
            if not last < g < stamp or min(g - last, stamp - g) <= max_dt:
                continue
            key = self.engine.add_frame(g)
            self.journal.append(self.name, {"type": "frame", "stamp": g, "key": key, "anchor": True})
            self.n_frames += 1
            self.counters["gps_anchor_frames"] += 1

    def _localize(self, images: dict[str, np.ndarray], T_init: np.ndarray, stamp: float,
                  prior_cov: np.ndarray | None = None):
        """PureACL at the predicted pose, or None when it fails for this frame (off the map, a localizer
        error, a non-finite result): the error is queued for :meth:`pop_errors` and the frame is still fused
        (odometry + GPS)."""
        t0 = time.perf_counter()
        try:
            res = self.localizer.localize(images, T_init, stamp, prior_cov=prior_cov)
            if not (np.isfinite(res.pose).all() and np.isfinite(res.cov_map).all()):
                raise FrameError(ErrorCode.NONFINITE, f"PureACL returned a non-finite pose "
                                                      f"{np.asarray(res.pose).tolist()} or covariance; the result is "
                                                      "rejected and the set fused from odometry and GPS")
            return res
        except ServiceError as e:  # e.g. map_coverage
            err = e
        except Exception as e:  # a localizer failure leaves the engine untouched: no rebuild
            err = FrameError(ErrorCode.INTERNAL, f"localizer failed: {type(e).__name__}: {e}")
        finally:
            self.last_localize_ms = 1e3 * (time.perf_counter() - t0)
        self.counters["localize_errors"] += 1
        self.frame_errors.append(err)
        return None

    def pop_errors(self) -> list[ServiceError]:
        """Per-frame errors (``map_coverage``, ``internal`` localizer failures) of frames that were still
        fused; the caller publishes them like a raised :class:`~service.protocol.ServiceError`."""
        out, self.frame_errors = self.frame_errors, []
        return out

    # outputs ------------------------------------------------------------------------------
    def _claim(self, out: Output) -> bool:
        stamp = out.body["stamp"]
        if stamp in self.published or not self.journal.record_pose(self.name, "fused", stamp, out.body):
            self.counters["duplicate_outputs_suppressed"] += 1
            return False
        self.published.add(stamp)
        return True

    def _fused_output(self, key: int, stamp: float) -> Output | None:
        est = self.engine.estimate(key)
        if est is None:
            return None
        x, y, yaw = (float(v) for v in est[0])
        cov = np.asarray(est[1], float)
        if not (np.isfinite([x, y, yaw]).all() and np.isfinite(cov).all()):
            return None
        return self._pose_output(key, stamp, np.array([x, y, yaw]), cov, initializing=False)

    def _provisional_output(self, key: int, stamp: float) -> Output:
        """The pose of a frame fusion has no estimate for yet (before start-up): GPS + odometry."""
        pose, cov = self.provisional.pose(stamp)
        self.counters["provisional_poses"] += 1
        return self._pose_output(key, stamp, pose, cov, initializing=True)

    def _pose_output(self, key: int, stamp: float, pose: np.ndarray, cov: np.ndarray, initializing: bool) -> Output:
        x, y, yaw = (float(v) for v in pose)
        lat, lon, _ = self.origin.from_enu(x, y)
        return Output("pose/fused", {
            "type": "pose_fused", "vehicle": self.name, "stamp": stamp, "key": key, "x": x, "y": y, "yaw": yaw,
            "lat": float(lat), "lon": float(lon), "cov": np.asarray(cov, float).tolist(), "cov_frame": "map",
            "frame": "enu", "origin": self.origin.to_dict(), "initializing": initializing})

    def _visual_body(self, stamp: float, visual, T_init: np.ndarray, gate) -> dict:
        accepted = bool(getattr(gate, "accepted", False))
        self.counters["visual_accepted" if accepted else "visual_rejected"] += 1
        maha = getattr(gate, "mahalanobis", None)
        return {"type": "pose_visual", "vehicle": self.name, "stamp": stamp,
                "x": float(visual.pose[0]), "y": float(visual.pose[1]), "yaw": float(visual.pose[2]),
                "cov": visual.cov_map.tolist(), "cov_frame": "map", "converged": bool(visual.converged),
                "quality": {k: _finite(v) for k, v in visual.quality.items()}, "accepted": accepted,
                "cov_inlier": None if getattr(visual, "cov_inlier_map", None) is None
                else np.asarray(visual.cov_inlier_map, float).tolist(),
                "reason": getattr(gate, "reason", None),
                "mahalanobis": _finite(maha) if maha is not None else None, "init": [float(v) for v in T_init]}

    def _count_decisions(self) -> None:
        for g in self.engine.decisions():
            if not g.accepted and g.reason != "pending":
                self.rejected[f"{g.kind}:{g.reason}"] += 1

    def _snapshot(self) -> None:
        stamps, poses = self.engine.trajectory()
        stats = dict(self.engine.stats())
        with self.lock:
            self.trajectory_snapshot = (np.asarray(stamps, float).copy(), np.asarray(poses, float).copy())
            self.stats_snapshot = stats

    def trajectory_body(self) -> dict:
        with self.lock:
            stamps, poses = self.trajectory_snapshot
        return {"type": "trajectory", "vehicle": self.name, "frame": "enu", "origin": self.origin.to_dict(),
                "poses": [[float(s), *(float(v) for v in p)] for s, p in zip(stamps, poses)]}


def _finite(v) -> float | None:
    try:
        v = float(v)
    except (TypeError, ValueError):
        return None
    return v if math.isfinite(v) else None
