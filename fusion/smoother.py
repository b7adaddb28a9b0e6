"""Offline smoothing of a measurement log (docs/CONTRACTS.md "Measurement log") and trajectory files.

``smooth_log`` replays the log through a full-mode :class:`FusionEngine` (for gating and
initial values), runs batch Levenberg-Marquardt over the whole graph of *every* frame (segments
after a re-initialisation included: :meth:`FusionEngine.batch_problem`), then re-gates the
measurements the online gate rejected against the *smoothed* marginals (which see the
future) and re-solves with the ones that now pass.
"""

from __future__ import annotations

import json
from pathlib import Path

import gtsam
import numpy as np

from pureacl.geometry.geodesy import GeoOrigin

from . import factors as F
from .adapter import frame_key
from .batch import batch_optimize, frame_marginals_map, marginals
from .engine import FusionEngine
from .gate import Measurement
from .log import read_log

__all__ = ["read_log", "replay", "replay_online", "smooth_log", "batch_marginals", "write_cov",
            "write_tum", "write_kitti", "read_tum", "read_kitti"]


def replay(records: list[dict], origin: GeoOrigin, conf: dict | None = None,
           engine: FusionEngine | None = None) -> FusionEngine:
    """Feed records to a new engine (or ``engine``) in log (arrival) order."""
    eng = FusionEngine(conf, origin) if engine is None else engine
    for r in records:
        t = r["type"]
        if t == "header":
            continue
        if t == "frame":
            eng.add_frame(r["stamp"])
        elif t == "odom":
            eng.add_odometry(r["stamp"], r["v"], r["yaw_rate"], r["var_v"], r["var_w"])
        elif t == "odom_pose":
            eng.add_odometry_pose(r["stamp"], np.asarray(r["pose"], float), r.get("cov"))
        elif t == "gps":
            eng.add_gps(r["stamp"], r["lat"], r["lon"], r["cov"], r.get("receiver", "default"))
        elif t == "visual":
            frame = r["key"] if r.get("key") is not None else r["stamp"]
            eng.add_visual(frame, np.asarray(r["pose"], float), r["cov_map"], r["converged"], r.get("quality"),
                           r.get("cov_inlier_map"))
        else:
            raise ValueError(f"unknown record type {t!r}")
    return eng


def replay_online(records: list[dict], origin: GeoOrigin, conf: dict | None = None
                  ) -> tuple[np.ndarray, np.ndarray, np.ndarray, FusionEngine]:
    """Replay a log through the online engine and keep each frame's estimate *as first published*.

    Frame k is published once its own measurements are in: everything the log delivers after the frame
    line up to the first later datum (the next frame, or odometry / GPS stamped after the frame; its
    PureACL result, stamped with the image, counts as its own). This is what the service publishes for
    that camera set. Frames before start-up have no estimate and are left out.

    Returns:
        (stamps [K], poses [K, 3] x, y, yaw, map-axes covariances [K, 3, 3], the engine).
    """
    eng = FusionEngine(conf, origin)
    out: list[tuple[float, np.ndarray, np.ndarray]] = []
    open_key: int | None = None
    for r in records:
        if r["type"] == "header":
            continue
        later = r["type"] == "frame" or (r["type"] in ("odom", "odom_pose", "gps") and r["stamp"] > eng.stamps[-1]) \
            if eng.stamps else False
        if open_key is not None and later:
            _publish(eng, open_key, out)
            open_key = None
        replay([r], origin, engine=eng)
        if r["type"] == "frame":
            open_key = len(eng.stamps) - 1
    if open_key is not None:
        _publish(eng, open_key, out)
    stamps = np.array([o[0] for o in out])
    poses = np.array([o[1] for o in out]).reshape(-1, 3)
    covs = np.array([o[2] for o in out]).reshape(-1, 3, 3)
    return stamps, poses, covs, eng


def _publish(eng: FusionEngine, key: int, out: list) -> None:
    est = eng.estimate(key)
    if est is not None:
        out.append((eng.stamps[key], est[0], est[1]))


def smooth_log(records: list[dict], origin: GeoOrigin, conf: dict | None = None, regate: bool = True,
               marginals: bool = True) -> tuple[np.ndarray, np.ndarray, dict]:
    """Batch-smoothed trajectory of a log.

    Returns:
        (stamps [K], poses [K, 3] x, y, yaw, info dict with counts and, with ``marginals``, ``cov_map``
        [K, 3, 3]: each frame's marginal covariance of (x, y, yaw) in map axes).
    """
    conf = {**(conf or {}), "mode": "full", "store_graph": True, "record": False}
    eng = replay(records, origin, conf)
    graph, values, keys = eng.batch_problem()     # every frame, segments linked where odometry agrees
    values = batch_optimize(graph, values)
    readmitted = 0
    if regate and eng.rejected():
        added = _regate(eng, graph, values)
        readmitted = added.size()
        if readmitted:
            graph.push_back(added)
            values = batch_optimize(graph, values)
    poses = np.array([[values.atPose2(frame_key(k)).x(), values.atPose2(frame_key(k)).y(),
                       values.atPose2(frame_key(k)).theta()] for k in keys]).reshape(-1, 3)
    info = {"frames": len(keys), "factors": int(graph.size()), "readmitted": int(readmitted),
            "online_stats": eng.stats()}
    if eng._mo:                # the smoothed map offset of each area, at its last frame
        last = {a: k for k, a in sorted(eng.states.area.items())}
        info["map_offsets"] = {a: values.atPoint2(F.map_offset_key(k)).tolist() for a, k in last.items()
                               if values.exists(F.map_offset_key(k))}
    if marginals:
        info["cov_map"] = batch_marginals(graph, values, keys)
    return np.array([eng.stamps[k] for k in keys]), poses, info


def batch_marginals(graph: gtsam.NonlinearFactorGraph, values: gtsam.Values, keys: list[int]) -> np.ndarray:
    """[K, 3, 3] marginal covariances of frames ``keys`` in map axes (GTSAM's body-frame marginals rotated
    by each frame's yaw, as in docs/PROTOCOL.md)."""
    return frame_marginals_map(marginals(graph, values), values, keys)


def write_cov(path: str | Path, stamps: np.ndarray, covs: np.ndarray) -> None:
    """JSON lines ``{"stamp": s, "cov": [[...3x3...]]}`` over (x, y, yaw) in map axes."""
    with open(path, "w") as f:
        for t, c in zip(stamps, covs):
            f.write(json.dumps({"stamp": float(t), "cov": np.asarray(c, float).tolist()}) + "\n")


def _regate(eng: FusionEngine, graph: gtsam.NonlinearFactorGraph, values: gtsam.Values) -> gtsam.NonlinearFactorGraph:
    """Factors for online-rejected measurements that pass the engine's gate against the smoothed marginals
    (each measurement once; those a later segment accepted online are already in the graph)."""
    marg = marginals(graph, values)
    out, seen = gtsam.NonlinearFactorGraph(), set()
    for r in eng.rejected():
        k, ident = r["key"], (r["kind"], r["key"], r["stamp"])
        if r["accepted_later"] or ident in seen or not values.exists(frame_key(k)):
            continue
        seen.add(ident)
        z = gtsam.Pose2(*r["z"]) if r["kind"] == "visual" else np.asarray(r["z"])
        m = Measurement(r["kind"], k, r["stamp"], z, np.asarray(r["cov"]), extra={"receiver": r["receiver"]})
        sk = eng.gate.state_key(m.kind, k, m.receiver)
        state = None if sk is None else (values.atPoint2(sk), marg.marginalCovariance(sk))
        d2 = eng.gate.statistic(m.kind, values.atPose2(frame_key(k)), marg.marginalCovariance(frame_key(k)),
                                m.z, m.cov, state)
        if d2 <= eng.gate.threshold[m.kind]:
            out.add(eng.gate.factor(m))
    return out


def _quat_z(yaw: np.ndarray) -> np.ndarray:
    return np.stack([np.zeros_like(yaw), np.zeros_like(yaw), np.sin(yaw / 2), np.cos(yaw / 2)], -1)


def write_tum(path: str | Path, stamps: np.ndarray, poses: np.ndarray) -> None:
    """TUM: ``stamp x y z qx qy qz qw`` per line (z = 0, rotation yaw about +z)."""
    q = _quat_z(poses[:, 2])
    with open(path, "w") as f:
        for t, p, qq in zip(stamps, poses, q):
            f.write(f"{t:.6f} {p[0]:.6f} {p[1]:.6f} 0.000000 {qq[0]:.9f} {qq[1]:.9f} {qq[2]:.9f} {qq[3]:.9f}\n")


def write_kitti(path: str | Path, poses: np.ndarray) -> None:
    """KITTI: the 3x4 ``[R | t]`` of each pose lifted to SE(3), row-major, 12 numbers per line."""
    with open(path, "w") as f:
        for x, y, yaw in poses:
            c, s = np.cos(yaw), np.sin(yaw)
            m = [c, -s, 0.0, x, s, c, 0.0, y, 0.0, 0.0, 1.0, 0.0]
            f.write(" ".join(f"{v:.9e}" for v in m) + "\n")


def read_tum(path: str | Path) -> tuple[np.ndarray, np.ndarray]:
    """(stamps [K], poses [K, 3]) from a planar TUM file."""
    a = np.loadtxt(path, ndmin=2)
    return a[:, 0], np.stack([a[:, 1], a[:, 2], 2 * np.arctan2(a[:, 6], a[:, 7])], -1)


def read_kitti(path: str | Path) -> np.ndarray:
    """poses [K, 3] from a planar KITTI file."""
    a = np.loadtxt(path, ndmin=2)
    return np.stack([a[:, 3], a[:, 7], np.arctan2(a[:, 4], a[:, 0])], -1)
