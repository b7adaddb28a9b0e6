"""Consistency of the engine's defaults on many simulator drives (issue #15): mean NEES over drives.

Run: ``OMP_NUM_THREADS=1 .venv/bin/python -m benchmarks.sim_consistency --drives 16 --frames 1000
--json runs/sim_consistency/defaults.json [key=value drift overrides]``.

One 200-s drive holds only three or four independent values of the simulator's GPS bias (Gauss-Markov,
τ 60 s) and a couple of multipath jumps, so one drive's mean NEES is a noisy figure. This benchmark draws
drives the way ``pureacl sim`` does (its towns, routes, speed profiles, GPS and odometry error models:
:func:`pureacl.sim.motion.gps_errors`, :func:`pureacl.sim.motion.odometry`), without rendering any image,
and runs ``pureacl drift``'s GPS + odometry estimate on each, online and offline (``--fused``: also
the fused ones, with simulated PureACL fixes). It reports the mean NEES (x, y, yaw; 3 dof) over drives
(each drive's mean over its frames), its spread over drives, and the ATE.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np
from tqdm import tqdm

from fusion.drift import _sensor_spec, drift_conf
from fusion.drive import Drive
from pureacl.config import merge_strict, parse_overrides
from pureacl.sim.assets import EPOCH0, DriveSpec, TownAssets, drive_motion
from pureacl.sim.defaults import DEFAULT_CONF as SIM_DEFAULT
from pureacl.sim.generate import sensor_readings

from .bench_kitti_oxts import consistency, gps_odometry

METHODS = ("gps_odometry", "gps_odometry_offline", "fused_online", "fused_offline")


def sim_drive(conf: dict, town: int, frames: int) -> Drive:
    """One drive of town ``town`` as ``pureacl sim`` logs it, held in memory (no images).

    Returns a :class:`fusion.drive.Drive` whose ``meta["noise"]`` is the simulator's error spec."""
    assets = TownAssets(conf, town)          # its satellite map and scenes are built lazily: never here
    spec = DriveSpec(town, 0, "train", frames, "summer", 100)
    traj = drive_motion(conf, assets, spec)
    frame_t = np.arange(frames) / conf["drive"]["rate_hz"]
    gt = traj.at(frame_t)
    r = sensor_readings(conf, assets, spec, traj, frame_t)
    t, var, odo = r["t_gps"], r["var"], r["odom"]
    gps = np.column_stack([EPOCH0 + t, r["lat"], r["lon"], np.full_like(t, var), np.zeros_like(t),
                           np.full_like(t, var)])
    o, n = conf["odom"], len(odo["t"])
    odom = np.column_stack([EPOCH0 + odo["t"], odo["v"], odo["yaw_rate"], np.full(n, o["v_sigma"] ** 2),
                            np.full(n, o["yaw_rate_sigma"] ** 2)])
    meta = {"origin": assets.origin.to_dict(), "noise": {"gps": conf["gps"], "odom": o}}
    pose = np.column_stack([gt["x"], gt["y"], gt["yaw"]])
    return Drive(f"town{town}", Path(f"/nonexistent/town{town}"), assets.origin, meta, EPOCH0 + frame_t,
                 np.arange(frames), pose, gps, odom)


def run(drives: int, frames: int, overrides: dict, first_town: int = 1000, fused: bool = False,
        sim_overrides: dict | None = None, progress: bool = True) -> dict:
    """Per-drive figures and their means over drives: GPS + odometry, and with ``fused`` the estimates with
    simulated PureACL fixes too (:func:`benchmarks.bench_kitti_oxts.consistency`)."""
    conf = merge_strict(drift_conf, overrides)
    sim = merge_strict(SIM_DEFAULT, sim_overrides or {})
    rows = []
    for i in tqdm(range(drives), desc="drives", disable=not progress, dynamic_ncols=True):
        drive = sim_drive(sim, first_town + i, frames)
        c = {**conf, "engine": _sensor_spec(drive, conf["engine"])}
        t0 = time.perf_counter()
        res = consistency(drive, c) if fused else gps_odometry(drive, c)
        rows.append({"town": first_town + i, "seconds": time.perf_counter() - t0, **res})
    out = {"drives": drives, "frames": frames, "overrides": overrides, "sim_overrides": sim_overrides or {},
           "per_drive": rows}
    for m in (m for m in METHODS if m in rows[0]):
        nees_ = np.array([r[m]["nees"] for r in rows])
        ate = np.array([r[m]["ate_rmse"] for r in rows])
        out[m] = {"nees_mean": float(np.nanmean(nees_)), "nees_median_drive": float(np.nanmedian(nees_)),
                  "nees_p10_p90": [float(v) for v in np.nanpercentile(nees_, [10, 90])],
                  "ate_rmse_mean": float(np.nanmean(ate))}
    return out


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--drives", type=int, default=16)
    ap.add_argument("--frames", type=int, default=1000, help="frames per drive (10 Hz)")
    ap.add_argument("--first-town", type=int, default=1000, help="town index of the first drive (seeded)")
    ap.add_argument("--fused", action="store_true", help="also the fused estimates with simulated PureACL fixes")
    ap.add_argument("--sim", nargs="*", default=[], metavar="KEY=VALUE",
                    help="simulator overrides (e.g. gps.jump_rate_hz=0)")
    ap.add_argument("--json", help="write the figures here")
    ap.add_argument("overrides", nargs="*", help="drift config overrides key=value (engine.*, visual.*)")
    a = ap.parse_args(argv)
    out = run(a.drives, a.frames, parse_overrides(a.overrides), a.first_town, a.fused, parse_overrides(a.sim))
    for m in (m for m in METHODS if m in out):
        r = out[m]
        print(f"{m:22s} mean NEES {r['nees_mean']:.2f} (drives p10-p90 {r['nees_p10_p90'][0]:.2f}-"
              f"{r['nees_p10_p90'][1]:.2f})  ATE {r['ate_rmse_mean']:.3f} m")
    if a.json:
        Path(a.json).parent.mkdir(parents=True, exist_ok=True)
        Path(a.json).write_text(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()
