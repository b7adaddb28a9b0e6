"""SLAM drift reduction on real SLAM output: KITTI odometry 00 (3.7 km), S-PTAM's trajectory as odometry.

Run: ``OMP_NUM_THREADS=1 .venv/bin/python -m benchmarks.slam_drift --out out/slam00 [--frames N]
[--outlier-share 0.1] [key=value engine overrides]``. Data: ``$PUREACL_KITTI_ODOMETRY`` (default
``../shared/data/kitti_odometry_00``), never copied into the repository.

The camera-frame poses (ground truth and S-PTAM) are converted to the planar body frame
(:func:`fusion.cases.read_kitti_odometry`); the truth is placed in a local ENU map. S-PTAM enters the
engine only as odometry in pose form (``add_odometry_pose`` before each frame, configured noise per
metre and per radian; its absolute frame is moved far away to show that it is never a fix). GPS (1 Hz,
σ 3 m white + Gauss-Markov bias σ 1.5 m / τ 30 s, reported σ 3 m) and PureACL-like visual fixes
(``fusion.drift.simulate_visual``: σ 0.5 m longitudinal, 0.3 m lateral, 1° yaw, 0.3 s late) are simulated
from the truth. Methods: SLAM alone (its own frame = the first camera = the map's start, unaligned),
SLAM + GPS and SLAM + GPS + visual, each online (fixed lag, estimate read 0.3 s after the image) and
offline (``smooth_log``). Writes TUM files (evo reads them), a JSON and the table.
"""

from __future__ import annotations

import argparse
import json
import os
import time
from pathlib import Path

import gtsam
import numpy as np

from fusion.cases import gauss_markov, read_kitti_odometry
from fusion.drift import drift_conf, simulate_visual
from fusion.drive import Drive
from fusion.engine import FusionEngine, default_conf
from fusion.metrics import nees, summary
from fusion.smoother import smooth_log, write_tum
from pureacl.config import load_config, merge_strict
from pureacl.geometry import GeoOrigin

DATA = Path(os.environ.get("PUREACL_KITTI_ODOMETRY", "../shared/data/kitti_odometry_00"))
ORIGIN = GeoOrigin(48.98, 8.39, 115.0)            # Karlsruhe; the map frame is local ENU around it
T_SLAM = gtsam.Pose2(-5000.0, 3000.0, 2.0)        # S-PTAM's frame as the engine sees it (arbitrary)


def load(frames: int | None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(stamps [K], truth [K, 3], S-PTAM [K, 3]) planar body poses."""
    t = np.loadtxt(DATA / "KITTI_00_gt_times.txt")
    gt, slam = read_kitti_odometry(DATA / "KITTI_00_gt.txt"), read_kitti_odometry(DATA / "KITTI_00_SPTAM.txt")
    n = frames or len(t)
    return t[:n] + 1000.0, gt[:n], slam[:n]


def simulate_gps(t: np.ndarray, gt: np.ndarray, rate_hz: float, rng: np.random.Generator) -> list[tuple]:
    """[(stamp, lat, lon, cov)] at ``rate_hz``: truth + white σ 3 m + Gauss-Markov bias σ 1.5 m, τ 30 s."""
    tg = np.arange(t[0] + 0.05, t[-1], 1.0 / rate_hz)
    b = gauss_markov(len(tg), 1.0 / rate_hz, 1.5, 30.0, rng)
    e = np.interp(tg, t, gt[:, 0]) + b[:, 0] + rng.normal(0, 3.0, len(tg))
    n = np.interp(tg, t, gt[:, 1]) + b[:, 1] + rng.normal(0, 3.0, len(tg))
    lat, lon, _ = ORIGIN.from_enu(e, n, 0.0)
    return [(s, la, lo, np.eye(2) * 9.0) for s, la, lo in zip(tg, lat, lon)]


def events(t, slam, gps, visual, delay: float) -> list[tuple]:
    ev = []
    for k, s in enumerate(t):
        p = T_SLAM.compose(gtsam.Pose2(*slam[k]))
        ev.append((s, 0, k, "odom_pose", np.array([p.x(), p.y(), p.theta()])))
        ev.append((s, 1, k, "frame", s))
    ev += [(g[0], 2, i, "gps", g) for i, g in enumerate(gps)]
    ev += [(t[m["key"]] + delay, 3, i, "visual", m) for i, m in enumerate(visual or [])]
    return sorted(ev, key=lambda e: e[:3])


def run_online(t, ev, conf: dict, delay: float) -> tuple[np.ndarray, np.ndarray, FusionEngine, float]:
    """Replay; frame k's estimate is read once the clock passes t_k + delay. Returns (est, cov, engine, s)."""
    eng = FusionEngine(conf, ORIGIN)
    K = len(t)
    est, cov = np.full((K, 3), np.nan), np.full((K, 3, 3), np.nan)
    nxt, t0 = 0, time.process_time()
    for e in ev:
        while nxt < min(K, len(eng.stamps)) and t[nxt] + delay < e[0]:
            _read(eng, nxt, est, cov)
            nxt += 1
        kind, p = e[3], e[4]
        if kind == "odom_pose":
            eng.add_odometry_pose(e[0], p)
        elif kind == "frame":
            eng.add_frame(p)
        elif kind == "gps":
            eng.add_gps(p[0], p[1], p[2], p[3])
        else:
            eng.add_visual(int(p["key"]), p["pose"], p["cov_map"], True)
    for k in range(nxt, min(K, len(eng.stamps))):
        _read(eng, k, est, cov)
    return est, cov, eng, time.process_time() - t0


def _read(eng, k, est, cov) -> None:
    r = eng.estimate(k)
    if r is not None:
        est[k], cov[k] = r


def offline(t, eng: FusionEngine, conf: dict) -> tuple[np.ndarray, np.ndarray, float]:
    t0 = time.process_time()
    s, poses, info = smooth_log(eng.to_log(), ORIGIN, conf)
    est, cov = np.full((len(t), 3), np.nan), np.full((len(t), 3, 3), np.nan)
    rows = np.searchsorted(t, s)
    est[rows], cov[rows] = poses, info["cov_map"]
    return est, cov, time.process_time() - t0


def row(gt, est, cov=None) -> dict:
    ok = np.isfinite(est[:, 0])
    r = summary(gt[ok], est[ok])
    r["coverage"] = float(ok.mean())
    if cov is not None:
        good = ok & np.isfinite(cov.reshape(len(cov), -1)).all(1)
        r["nees_mean"] = float(nees(gt[good], est[good], cov[good])["mean"])
    return r


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default="out/slam00")
    ap.add_argument("--frames", type=int, default=None, help="first N frames only (default: all 4541)")
    ap.add_argument("--outlier-share", type=float, default=0.0)
    ap.add_argument("--gps-hz", type=float, default=1.0)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("overrides", nargs="*", help="key=value engine overrides, e.g. odometry.pose.sigma_xy_per_m=0.01")
    a = ap.parse_args(argv)
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    t, gt, slam = load(a.frames)
    conf = load_config(default_conf, None, a.overrides)
    conf = merge_strict(conf, {"record": True})
    rng = np.random.default_rng(a.seed)
    gps = simulate_gps(t, gt, a.gps_hz, rng)
    drive = Drive("kitti00", out, ORIGIN, {}, t, np.arange(len(t)), gt, np.zeros((0, 6)), np.zeros((0, 5)))
    vconf = merge_strict(drift_conf["visual"], {"outlier_share": a.outlier_share, "seed": a.seed + 1})
    visual = simulate_visual(drive, vconf)
    delay = vconf["delay_s"]
    table, cpu = {"slam": row(gt, slam)}, {}
    for name, vis in (("slam_gps", None), ("fused", visual)):
        est, cov, eng, cpu[f"{name}_online"] = run_online(t, events(t, slam, gps, vis, delay), conf, delay)
        table[f"{name}_online"] = row(gt, est, cov)
        write_tum(out / f"kitti00_{name}_online.tum", t[np.isfinite(est[:, 0])], est[np.isfinite(est[:, 0])])
        off, off_cov, cpu[f"{name}_offline"] = offline(t, eng, conf)
        table[f"{name}_offline"] = row(gt, off, off_cov)
        write_tum(out / f"kitti00_{name}_offline.tum", t, off)
        table[f"{name}_online"]["stats"] = {k: v for k, v in eng.stats().items() if isinstance(v, (int, float))}
    write_tum(out / "kitti00_gt.tum", t, gt)
    write_tum(out / "kitti00_slam.tum", t, slam)
    length = float(np.sum(np.linalg.norm(np.diff(gt[:, :2], axis=0), axis=1)))
    result = {"frames": len(t), "length_m": length, "table": table, "cpu_s": cpu, "gps_hz": a.gps_hz,
              "outlier_share": a.outlier_share, "overrides": a.overrides}
    (out / "kitti00.json").write_text(json.dumps(result, indent=1))
    print(f"KITTI 00: {len(t)} frames, {length:.0f} m")
    print("| method | ATE RMSE (m) | RPE / 100 m (m) | max (m) | mean NEES | CPU s |")
    print("| --- | --- | --- | --- | --- | --- |")
    for m, r in table.items():
        print(f"| {m} | {r['ate_rmse']:.3f} | {r['rpe_100m']:.3f} | {r['max']:.3f} | "
              f"{r.get('nees_mean', float('nan')):.2f} | {cpu.get(m, float('nan')):.1f} |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
