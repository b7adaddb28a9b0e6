"""Fusion on a real trajectory: the KITTI raw sample's OXTS track (drive 0009, 447 frames, 333 m) as truth.

Run: ``OMP_NUM_THREADS=1 .venv/bin/python -m benchmarks.bench_kitti_oxts --out out/kitti_oxts [--seeds 5]
[key=value engine overrides]``. Data: ``$PUREACL_KITTI_SAMPLE`` (default ``../shared/data/kitti_raw_sample``).

Sensors simulated from the truth (:func:`fusion.cases.write_kitti_oxts_drive`): odometry with a 2 %
speed-scale error and a 0.5 °/s gyro bias, GPS σ 3 m white + a Gauss-Markov bias σ 1.5 m / τ 30 s,
PureACL-like fixes σ 0.3 m / 0.5° with 12 % outliers (5-20 m off), 0.3 s late. The engine runs with
its **default configuration** (no overrides unless given). Per seed (sensor and fix noise): ATE and
mean NEES (x, y, yaw in map axes, 3 dof) of fused online / offline and GPS + odometry online /
offline. Then gaps during the sharpest turn (3 s, 65°): all data (frames too), GPS only, PureACL only,
odometry only; the online error after the data return.
"""

from __future__ import annotations

import argparse
import copy
import dataclasses
import json
import os
from pathlib import Path

import numpy as np

from fusion.cases import write_kitti_oxts_drive
from fusion.drift import _engine_conf, _sensor_spec, drift_conf, run_drift, run_online, simulate_visual
from fusion.drive import Drive, read_drive
from fusion.metrics import nees, summary
from fusion.smoother import smooth_log
from pureacl.config import merge_strict, parse_overrides

SAMPLE = Path(os.environ.get("PUREACL_KITTI_SAMPLE", "../shared/data/kitti_raw_sample"))
VISUAL = {"sigma_lat": 0.3, "sigma_long": 0.3, "sigma_yaw_deg": 0.5, "outlier_share": 0.12}


def _nees(gt, est, cov) -> float:
    ok = np.isfinite(est[:, 0]) & np.isfinite(cov.reshape(len(cov), -1)).all(1)
    return float(nees(gt[ok], est[ok], cov[ok])["mean"])


def gps_odometry(drive: Drive, conf: dict, online: tuple[np.ndarray, np.ndarray, list[dict]] | None = None) -> dict:
    """ATE and mean NEES of GPS + odometry alone (with the drive's sensor spec), online (as first published)
    and offline (batch): ``gps_odometry`` and ``gps_odometry_offline``. ``online``: (estimates [K, 3],
    covariances [K, 3, 3], measurement log) of an online run already made (``run_drift`` makes one)."""
    conf = {**conf, "engine": _sensor_spec(drive, conf["engine"])}   # the drive's sensor spec, as run_drift
    if online is None:
        est, cov, eng = run_online(drive, None, copy.deepcopy(_engine_conf(conf)), conf["visual"]["delay_s"])
        online = (est, cov, eng.to_log())
    est, cov, log = online
    s, poses, info = smooth_log(log, drive.origin, _engine_conf(conf))
    off, off_cov = np.full_like(drive.gt_pose, np.nan), np.full((len(drive.gt_pose), 3, 3), np.nan)
    rows = np.searchsorted(drive.gt_stamp, s)
    off[rows], off_cov[rows] = poses, info["cov_map"]
    out = {}
    for name, e, c in (("gps_odometry", est, cov), ("gps_odometry_offline", off, off_cov)):
        ok = np.isfinite(e[:, 0])
        out[name] = {"ate_rmse": summary(drive.gt_pose[ok], e[ok])["ate_rmse"], "nees": _nees(drive.gt_pose, e, c)}
    return out


def consistency(drive: Drive, conf: dict) -> dict:
    """ATE and mean NEES of the four fused estimates on one drive (GPS + odometry online run once, by run_drift)."""
    res = run_drift(drive, conf)
    out = {m: {"ate_rmse": res.table[m]["ate_rmse"], "nees": res.stats["nees_mean"][m]}
           for m in ("fused_online", "fused_offline")}
    online = (res.traj["gps_odometry"], res.gps_odometry_cov, res.gps_odometry_log)
    return {**out, **gps_odometry(drive, conf, online)}


def sharpest_turn(drive: Drive, span_s: float = 3.0) -> tuple[float, float]:
    """(start stamp, turned degrees) of the ``span_s`` window with the largest heading change."""
    yaw = np.unwrap(drive.gt_pose[:, 2])
    t = drive.gt_stamp
    j = np.searchsorted(t, t + span_s)
    ok = j < len(t)
    turn = np.abs(yaw[j[ok]] - yaw[np.arange(len(t))[ok]])
    i = int(np.argmax(turn))
    return float(t[i]), float(np.degrees(turn[i]))


def gapped(drive: Drive, visual: list[dict], t0: float, t1: float, what: str) -> tuple[Drive, list[dict]]:
    """The drive with ``what`` (all | gps | visual | odometry) removed in [t0, t1); all: frames too."""
    inside = lambda s: (s >= t0) & (s < t1)  # noqa: E731
    d = drive
    if what in ("all", "gps"):
        d = dataclasses.replace(d, gps=d.gps[~inside(d.gps[:, 0])])
    if what in ("all", "odometry"):
        d = dataclasses.replace(d, odom=d.odom[~inside(d.odom[:, 0])])
    vis = [m for m in visual if not (what in ("all", "visual") and t0 <= drive.gt_stamp[m["key"]] < t1)]
    if what == "all":
        keep = ~inside(d.gt_stamp)
        new_key = np.cumsum(keep) - 1
        d = dataclasses.replace(d, gt_stamp=d.gt_stamp[keep], gt_frame=d.gt_frame[keep], gt_pose=d.gt_pose[keep])
        vis = [{**m, "key": int(new_key[m["key"]])} for m in vis]
    return d, vis


def recovery(drive: Drive, est: np.ndarray, t1: float) -> dict:
    """Online error after the data return at ``t1``: first frame, max over 5 s, at 5 s, at 15 s (m), and
    the time after which the error stays below 2 m (s)."""
    t = drive.gt_stamp
    err = np.hypot(*(est[:, :2] - drive.gt_pose[:, :2]).T)
    after = t >= t1
    w5 = after & (t <= t1 + 5.0)
    over = np.where(after & (err > 2.0))[0]
    settle = float(t[over[-1]] - t1 + 0.1) if len(over) else 0.0
    at = lambda dt: float(err[min(np.searchsorted(t, t1 + dt), len(t) - 1)])  # noqa: E731
    return {"first": float(err[after][0]), "max_5s": float(np.nanmax(err[w5])), "at_5s": at(5.0),
            "at_15s": at(15.0), "below_2m_after_s": settle, "max_before": float(np.nanmax(err[~after]))}


def gap_runs(drive: Drive, conf: dict) -> dict:
    t0, turned = sharpest_turn(drive)
    t1 = t0 + 3.0
    visual = simulate_visual(drive, conf["visual"])
    conf = {**conf, "engine": _sensor_spec(drive, conf["engine"])}
    out = {"gap_start": t0, "gap_end": t1, "turn_deg": turned}
    for what in ("all", "gps", "visual", "odometry"):
        d, vis = gapped(drive, visual, t0, t1, what)
        row = {}
        for name, v in (("fused", vis), ("gps_odometry", None)):
            est, _, eng = run_online(d, v, copy.deepcopy(_engine_conf(conf)), conf["visual"]["delay_s"])
            row[name] = recovery(d, est, t1)
            row[name]["reinit"] = eng.stats()["reinit"]
        out[what] = row
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default="out/kitti_oxts")
    ap.add_argument("--seeds", type=int, default=5)
    ap.add_argument("overrides", nargs="*", help="key=value engine overrides (default: none)")
    a = ap.parse_args(argv)
    out = Path(a.out)
    conf = merge_strict(drift_conf, {"visual": VISUAL, "engine": parse_overrides(a.overrides)})
    per_seed = []
    for seed in range(a.seeds):
        drive = read_drive(write_kitti_oxts_drive(SAMPLE, out / f"seed{seed}", {"seed": seed}))
        per_seed.append(consistency(drive, merge_strict(conf, {"visual": {"seed": seed + 1}})))
        print(seed, json.dumps(per_seed[-1]), flush=True)
    mean = {m: {k: float(np.mean([r[m][k] for r in per_seed])) for k in per_seed[0][m]} for m in per_seed[0]}
    drive = read_drive(write_kitti_oxts_drive(SAMPLE, out / "seed0", {"seed": 0}))
    gaps = gap_runs(drive, merge_strict(conf, {"visual": {"seed": 1}}))
    result = {"frames": len(drive.gt_stamp), "length_m": float(drive.path_length()[-1]), "per_seed": per_seed,
              "mean": mean, "gaps": gaps, "overrides": a.overrides}
    (out / "kitti_oxts.json").write_text(json.dumps(result, indent=1))
    print("| estimate | ATE RMSE (m), mean of seeds | mean NEES, mean of seeds | NEES per seed |")
    print("| --- | --- | --- | --- |")
    for m, r in mean.items():
        per = ", ".join(f"{s[m]['nees']:.2f}" for s in per_seed)
        print(f"| {m} | {r['ate_rmse']:.3f} | {r['nees']:.2f} | {per} |")
    print(f"\ngap {gaps['gap_start']:.1f}-{gaps['gap_end']:.1f} s, turn {gaps['turn_deg']:.1f} deg")
    print("| gap in | estimate | first frame after (m) | max over 5 s (m) | at 5 s | at 15 s | < 2 m after (s) |")
    print("| --- | --- | --- | --- | --- | --- | --- |")
    for what in ("all", "gps", "visual", "odometry"):
        for name, r in gaps[what].items():
            print(f"| {what} | {name} | {r['first']:.2f} | {r['max_5s']:.2f} | {r['at_5s']:.2f} | {r['at_15s']:.2f} "
                  f"| {r['below_2m_after_s']:.1f} |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
