"""Drift-reduction experiment on one drive: odometry, GPS + odometry, PureACL only, fused online, fused offline.

PureACL measurements are either simulated (the ground truth perturbed by a vehicle-frame
covariance, with a share of outliers 5-20 m off) or produced by ``pureacl.model.localize``
(optional: needs the model package, the drive's frames and tiles). Events are replayed in
arrival order; a PureACL result arrives ``visual.delay_s`` after its image.
"""

from __future__ import annotations

import copy
import heapq
from collections.abc import Callable
from dataclasses import dataclass, field

import gtsam
import numpy as np

from pureacl.config import load_yaml, merge_strict
from pureacl.geometry.covariance import G_body2map, cov_body_to_map

from . import factors as F
from .adapter import geodetic_from_enu
from .conf import default_drift_conf
from .drive import Drive
from .engine import FusionEngine, default_conf
from .metrics import nees, summary
from .smoother import smooth_log

# (engine, frame key, frame stamp) -> a PureACL fix {key, pose [3], cov_map [3, 3], converged} or None
ClosedLoop = Callable[[FusionEngine, int, float], "dict | None"]

__all__ = ["drift_conf", "simulate_visual", "confident_then_honest", "run_drift", "DriftResult", "dead_reckon",
           "sensor_spec"]

# every key with its type and default: fusion/conf.py (DriftConf)
drift_conf: dict = default_drift_conf()


@dataclass
class DriftResult:
    """Per-method trajectories (frame-aligned with the ground truth) and the metric table."""

    gt: np.ndarray                        # [K, 3]
    stamps: np.ndarray                    # [K]
    traj: dict[str, np.ndarray]           # method -> [K, 3] (NaN rows where no estimate)
    table: dict[str, dict[str, float]]    # method -> {ate_rmse, rpe_100m, max, coverage}
    nees: dict[str, float]
    stats: dict
    gps_odometry_cov: np.ndarray | None = None   # [K, 3, 3] map axes, as published online (NaN: no estimate)
    gps_odometry_log: list[dict] = field(default_factory=list)  # that engine's measurement log
    visual: list[dict] = field(default_factory=list)  # the PureACL fixes: {key, pose, cov_map, converged, ...}
    fused_online_cov: np.ndarray | None = None   # [K, 3, 3] map axes, as published online (NaN: no estimate)
    fused_offline_cov: np.ndarray | None = None  # [K, 3, 3] map axes, the batch marginals (NaN: none)


def simulate_visual(drive: Drive, conf: dict) -> list[dict]:
    """PureACL-like results: [{key, pose [3], cov_map [3,3], converged, outlier}] for every ``every``-th frame."""
    rng = np.random.default_rng(conf["seed"])              # inlier noise: identical whatever the outlier share
    rng_out = np.random.default_rng(conf["seed"] + 1000)   # outliers drawn from their own stream
    sig = np.array([conf["sigma_long"], conf["sigma_lat"], np.radians(conf["sigma_yaw_deg"])])
    cov_body = np.diag(sig**2)
    out = []
    for k in range(0, len(drive.gt_pose), conf["every"]):
        gt = drive.gt_pose[k]
        n = rng.normal(0.0, sig)
        u, r, a, y = rng_out.random(), rng_out.uniform(conf["outlier_min_m"], conf["outlier_max_m"]), \
            rng_out.uniform(-np.pi, np.pi), rng_out.uniform(-1, 1)
        outlier = u < conf["outlier_share"]
        if outlier:
            n = n + np.array([r * np.cos(a), r * np.sin(a), np.radians(y * conf["outlier_yaw_deg"])])
        G = G_body2map(gt[2])
        z = gt + G @ n
        z[:2] += np.asarray(conf["map_offset_m"], float)
        out.append({"key": k, "pose": z, "cov_map": cov_body_to_map(cov_body, z[2]),
                    "converged": True, "outlier": bool(outlier)})
    return out


def confident_then_honest(drive: Drive, conf: dict, shift_m: float, sigma_m: float, switch_s: float) -> list[dict]:
    """:func:`simulate_visual` fixes (``conf``, per-axis sigma ``sigma_m``), except that until ``switch_s``
    seconds into the drive they lie ``shift_m`` metres east of the truth with a 5-cm sigma: the engine
    converges there, confidently, then meets honest fixes that each pass the gate (the divergence case of
    ``kidnap.divergence_*``)."""
    vis = simulate_visual(drive, dict(conf, sigma_lat=sigma_m, sigma_long=sigma_m))
    t0 = drive.gt_stamp[0]
    for m in vis:
        if drive.gt_stamp[m["key"]] - t0 < switch_s:
            m["pose"] = drive.gt_pose[m["key"]] + np.array([shift_m, 0.0, 0.0])
            m["cov_map"] = cov_body_to_map(np.diag([0.05**2, 0.05**2, 0.002**2]), m["pose"][2])
    return vis


def dead_reckon(drive: Drive, conf: dict) -> np.ndarray:
    """Odometry only from the true first pose: [K, 3]."""
    samples = [F.OdomSample(*row) for row in drive.odom]
    x = [drive.gt_pose[0].copy()]
    T = gtsam.Pose2(*drive.gt_pose[0])
    for k in range(1, len(drive.gt_stamp)):
        delta, _, _ = F.integrate_odometry(samples, drive.gt_stamp[k - 1], drive.gt_stamp[k], conf)
        T = T.compose(delta)
        x.append(np.array([T.x(), T.y(), T.theta()]))
    return np.array(x)


def _events(drive: Drive, visual: list[dict] | None, delay: float) -> list[tuple]:
    """(arrival time, order, kind, payload) sorted: odometry before frames before fixes at equal times."""
    ev = [(r[0], 0, i, "odom", r) for i, r in enumerate(drive.odom)]
    ev += [(t, 1, k, "frame", float(t)) for k, t in enumerate(drive.gt_stamp)]
    ev += [(r[0], 2, i, "gps", r) for i, r in enumerate(drive.gps)]
    for i, m in enumerate(visual or []):
        ev.append((drive.gt_stamp[m["key"]] + delay, 3, i, "visual", m))
    heapq.heapify(ev)
    return [heapq.heappop(ev) for _ in range(len(ev))]


def position_errors_online(drive: Drive, visual: list[dict] | None, engine_conf: dict, delay: float = 0.3
                           ) -> tuple[FusionEngine, dict[int, float]]:
    """Replay and read each frame's online position error (m) as soon as the frame is added, once the
    engine is initialised: {frame index: error}. The engine is returned for its stats."""
    eng, err = FusionEngine(engine_conf, drive.origin), {}
    for e in _events(drive, visual, delay):
        _feed(eng, e[3], e[4])
        if e[3] == "frame" and eng.initialized:
            k = len(eng.stamps) - 1
            err[k] = float(np.linalg.norm(eng.estimate(k)[0][:2] - drive.gt_pose[k, :2]))
    return eng, err


def run_online(drive: Drive, visual: list[dict] | None, engine_conf: dict, delay: float,
               closed_loop: ClosedLoop | None = None) -> tuple[np.ndarray, np.ndarray, FusionEngine]:
    """Replay; the online estimate of frame k is read once the clock passes ``t_k + delay``.

    With ``closed_loop`` (the service's per-frame path), each frame it accepts is localized from
    the engine's prediction at its stamp, and the fix arrives ``delay`` later; the fixes are
    appended to ``visual`` (a list the caller passes in, usually empty)."""
    eng = FusionEngine(engine_conf, drive.origin)
    K = len(drive.gt_stamp)
    est, cov = np.full((K, 3), np.nan), np.full((K, 3, 3), np.nan)
    nxt = 0
    events = _events(drive, None if closed_loop is not None else visual, delay)
    heapq.heapify(events)
    while events:
        t, _, _, kind, p = heapq.heappop(events)
        while nxt < K and drive.gt_stamp[nxt] + delay < t and nxt < len(eng.stamps):
            _read(eng, nxt, est, cov)
            nxt += 1
        _feed(eng, kind, p)
        if kind == "frame" and closed_loop is not None:
            k = len(eng.stamps) - 1
            fix = closed_loop(eng, k, float(p))
            if fix is not None:
                visual.append(fix)
                heapq.heappush(events, (float(p) + delay, 3, k, "visual", fix))
    for k in range(nxt, min(K, len(eng.stamps))):
        _read(eng, k, est, cov)
    return est, cov, eng


def _read(eng: FusionEngine, k: int, est: np.ndarray, cov: np.ndarray) -> None:
    r = eng.estimate(k)
    if r is not None:
        est[k], cov[k] = r


def _feed(eng: FusionEngine, kind: str, p) -> None:
    if kind == "odom":
        eng.add_odometry(p[0], p[1], p[2], p[3], p[4])
    elif kind == "frame":
        eng.add_frame(p)
    elif kind == "gps":
        eng.add_gps(p[0], p[1], p[2], [[p[3], p[4]], [p[4], p[5]]])
    else:
        eng.add_visual(int(p["key"]), p["pose"], p["cov_map"], p["converged"], p.get("quality"),
                       p.get("cov_inlier_map"))


def _table_row(gt: np.ndarray, est: np.ndarray, rpe_m: float) -> dict[str, float]:
    ok = ~np.isnan(est[:, 0])
    if ok.sum() < 2:
        return {"ate_rmse": float("nan"), "rpe_100m": float("nan"), "max": float("nan"), "coverage": 0.0}
    row = summary(gt[ok], est[ok], rpe_m)
    row["coverage"] = float(ok.mean())
    return row


def run_drift(drive: Drive, conf: dict | None = None, visual: list[dict] | None = None,
              closed_loop: ClosedLoop | None = None) -> DriftResult:
    """All five methods on one drive. ``visual`` overrides the simulated PureACL results;
    ``closed_loop`` produces them inside the online run instead, from the engine's prediction
    (as ``pureacl serve`` does; see :func:`pureacl.app.model_visual.closed_loop_localizer`)."""
    conf = merge_strict(drift_conf, conf or {})
    conf["engine"] = _sensor_spec(drive, conf["engine"])
    if closed_loop is not None or conf["visual"]["mode"] == "model":  # fixes against the drive's own map
        conf["engine"] = _map_spec(drive, conf["engine"])
    vc = conf["visual"]
    gt = drive.gt_pose
    traj = {"odometry": dead_reckon(drive, _engine_conf(conf)["odometry"])}
    traj["gps_odometry"], gps_cov, gps_eng = _online(drive, None, conf)
    if closed_loop is not None:
        visual = []
        traj["fused_online"], cov, eng = _online(drive, visual, conf, closed_loop)
    else:
        visual = simulate_visual(drive, vc) if visual is None else visual
        traj["fused_online"], cov, eng = _online(drive, visual, conf)
    vis = np.full_like(gt, np.nan)
    vis_cov = np.full((len(gt), 3, 3), np.nan)
    for m in visual:
        vis[m["key"]], vis_cov[m["key"]] = m["pose"], m["cov_map"]
    traj["visual"] = vis
    off = np.full_like(gt, np.nan)
    off_cov = np.full((len(gt), 3, 3), np.nan)
    try:
        s, poses, info = smooth_log(eng.to_log(), drive.origin, _engine_conf(conf))
        rows = np.searchsorted(drive.gt_stamp, s)
        off[rows] = poses
        if info.get("cov_map") is not None:  # marginals in map axes, where the smoother gives them
            off_cov[rows] = np.asarray(info.pop("cov_map"))
    except RuntimeError as err:           # e.g. never initialised: reported as NaN rows, not a crash
        info = {"readmitted": 0, "error": str(err)}
    traj["fused_offline"] = off
    table = {m: _table_row(gt, e, conf["rpe_m"]) for m, e in traj.items()}
    ok = ~np.isnan(traj["fused_online"][:, 0])
    n = nees(gt[ok], traj["fused_online"][ok], cov[ok]) if ok.any() else {
        k: float("nan") for k in ("mean", "mean_lo", "mean_hi", "frame_lo", "frame_hi", "share_inside")}
    planted = int(sum(m.get("outlier", False) for m in visual))
    stats = {"online": eng.stats(), "offline": info, "outliers_planted": planted,
             "distance_m": float(drive.path_length()[-1]), "frames": int(len(gt)),
             "nees_mean": {"fused_online": _nees_mean(gt, traj["fused_online"], cov),
                           "fused_offline": _nees_mean(gt, off, off_cov),
                           "visual": _nees_mean(gt, vis, vis_cov),
                           "gps_odometry": _nees_mean(gt, traj["gps_odometry"], gps_cov)},
             "visual_wrong_accepted": _wrong_accepted(gt, visual, _final_decisions(eng, visual)),
             "map_offsets": {"online": eng.map_offsets(), "offline": info.pop("map_offsets", {})}}
    return DriftResult(gt, drive.gt_stamp, traj, table, n, stats, gps_cov, gps_eng.to_log(), visual, cov, off_cov)


def _nees_mean(gt: np.ndarray, est: np.ndarray, cov: np.ndarray) -> float:
    """Mean 3-DoF NEES over the frames that have an estimate and a finite covariance (NaN if none)."""
    ok = np.isfinite(est).all(1) & np.isfinite(cov.reshape(len(cov), -1)).all(1)
    return float(nees(gt[ok], est[ok], cov[ok])["mean"]) if ok.any() else float("nan")


def _final_decisions(eng: FusionEngine, visual: list[dict]) -> dict[int, bool]:
    """Fusion's final word on each PureACL fix (frame key -> accepted), drained from the engine; each fix dict
    gains it as ``accepted`` (None where fusion never decided)."""
    last = {d.key: d.accepted for d in eng.decisions() if d.kind == "visual"}
    for m in visual:
        m["accepted"] = last.get(m["key"])
    return last


def _wrong_accepted(gt: np.ndarray, visual: list[dict], last: dict[int, bool], limit_m: float = 1.0) -> dict:
    """PureACL fixes more than ``limit_m`` off the truth, and how many of them fusion accepted (``last``:
    :func:`_final_decisions`)."""
    accepted = {k for k, ok in last.items() if ok}
    wrong = [m["key"] for m in visual if np.hypot(*(m["pose"][:2] - gt[m["key"], :2])) > limit_m]
    return {"wrong": len(wrong), "wrong_accepted": sum(k in accepted for k in wrong), "fixes": len(visual)}


# The simulator's odometry model error as the engine's slip terms (m per sqrt(m), rad per sqrt(m)): set on the
# fresh 1.6-km drive (town seed 78; zero gave mean NEES 3.52 / 4.74, this 2.96 / 3.23 online / offline) and
# checked on the demo town's drive (3.11 / 3.49; the real-car defaults 2.12 / 1.81).
SIM_ODOM_RESIDUAL = (0.005, 0.0005)


def _sensor_spec(drive: Drive, engine: dict) -> dict:
    """:func:`sensor_spec` of a drive's meta.json."""
    return sensor_spec(drive.meta, engine)


def sensor_spec(meta: dict, engine: dict) -> dict:
    """Odometry and GPS-bias error models from the simulator's noise *spec* in meta.json (its sigmas, not
    the drawn values; GPS: :func:`_gps_spec`), unless the caller set them: ``noise.odom.scale_sigma`` and
    ``yaw_rate_bias_sigma``, and the side-slip terms ``lateral_sigma`` / ``yaw_sigma_per_m``:
    ``noise.odom.lateral_slip_sigma`` / ``yaw_slip_sigma_per_m`` where stated, else
    :data:`SIM_ODOM_RESIDUAL`. The simulator's car follows its heading exactly, so there is no side-slip
    for its odometry to miss (the engine's defaults describe a real car's, measured on KITTI OXTS), only
    the residual of integrating 50-Hz samples piecewise against the continuous trajectory: zero slip was
    over-confident (docs/RESULTS.md, issue #15)."""
    noise = meta.get("noise") if isinstance(meta.get("noise"), dict) else {}
    engine = _gps_spec(noise.get("gps") or {}, engine)
    spec = noise.get("odom") or {}
    odo = dict(engine.get("odometry", {}))
    if "scale_sigma" in spec:
        odo.setdefault("rel_sigma_v", float(spec["scale_sigma"]))
    if "yaw_rate_bias_sigma" in spec:
        odo.setdefault("sigma_w_bias", float(spec["yaw_rate_bias_sigma"]))
    if spec:                                                   # a pureacl sim drive
        odo.setdefault("lateral_sigma", float(spec.get("lateral_slip_sigma", SIM_ODOM_RESIDUAL[0])))
        odo.setdefault("yaw_sigma_per_m", float(spec.get("yaw_slip_sigma_per_m", SIM_ODOM_RESIDUAL[1])))
    return {**engine, "odometry": odo} if odo else engine


def _gps_spec(spec: dict, engine: dict) -> dict:
    """The GPS receiver's error model from a drive's noise spec, as a receiver's datasheet would state it, unless
    the caller set it: the Gauss-Markov bias (``noise.gps.bias_sigma_m`` / ``bias_tau_s``) as the engine's
    ``states.gps_bias_sigma`` / ``gps_bias_tau_s``, and the multipath jumps (``jump_rate_hz``,
    ``jump_sigma_m``, ``jump_duration_s``) as its multipath state ``states.gps_multipath_sigma`` /
    ``gps_multipath_tau_s`` (:func:`fusion.factors.shot_noise_gauss_markov`; none where the rate is 0 or with the
    built-in bias step)."""
    st = dict(engine.get("states", {}))
    for src, dst in (("bias_sigma_m", "gps_bias_sigma"), ("bias_tau_s", "gps_bias_tau_s")):
        if src in spec:
            st.setdefault(dst, float(spec[src]))
    jumps = all(k in spec for k in ("jump_rate_hz", "jump_sigma_m", "jump_duration_s"))
    if jumps and float(spec["jump_rate_hz"]) > 0 and st.get("gps_bias_step", "exact") == "exact":
        sigma, tau = F.shot_noise_gauss_markov(float(spec["jump_rate_hz"]), float(spec["jump_sigma_m"]),
                                             tuple(spec["jump_duration_s"]))
        st.setdefault("gps_multipath_sigma", sigma)
        st.setdefault("gps_multipath_tau_s", tau)
    return {**engine, "states": st} if st else engine


def _map_spec(drive: Drive, engine: dict) -> dict:
    """The map's misregistration as a state (``map_offset``), with the error model the map states for itself:
    the simulator's ``satellite.misregistration_m`` (sim_config.yaml beside the drive's logs; the sigma of its
    per-town constant shift, not the drawn shift), unless the caller configured ``map_offset``. Without it
    every PureACL fix carries the same map shift as if it were independent noise, and the fused covariance
    shrinks below that shift (docs/RESULTS.md "Round 6")."""
    if "map_offset" in engine:
        return engine
    path = drive.path.parent.parent / "sim_config.yaml"
    try:
        sigma = float(((load_yaml(path.read_text()) or {}).get("satellite") or {}).get("misregistration_m", 0.0))
    except (OSError, TypeError, ValueError, AttributeError):
        return engine
    return {**engine, "map_offset": {"enabled": True, "prior_sigma_m": sigma}} if sigma > 0 else engine


def _engine_conf(conf: dict) -> dict:
    return merge_strict(default_conf, {"record": True, **conf["engine"]})   # the log feeds the offline smoother


def _online(drive: Drive, visual, conf: dict, closed_loop: ClosedLoop | None = None):
    return run_online(drive, visual, copy.deepcopy(_engine_conf(conf)), conf["visual"]["delay_s"], closed_loop)


def to_geodetic(origin, traj: np.ndarray) -> np.ndarray:
    """[K, 2] (lat, lon) of a trajectory (for maps)."""
    return np.array([geodetic_from_enu(origin, x, y) for x, y in traj[:, :2]])
