"""`make demo`'s fused trajectories against the world truth and against the map-registered truth.

Run after ``make demo`` (or ``pureacl demo --out OUT``): ``.venv/bin/python -m benchmarks.demo_map_truth
[--out runs/demo] [--json OUT]``. It reads the service's journal of that run (its published fused poses and its
measurement log, which it smooths offline as the demo does) and the demo town's drive, and splits each
trajectory's position error into its mean vector (the share of the town's map misregistration, meta.json
``map_shift_m``, that the trajectory follows) and the spread about it, for the online poses after start-up and
for the smoothed ones on the same stamps.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from pureacl.app import demo
from service.journal import Journal


def _stats(err_xy: np.ndarray, shift: np.ndarray) -> dict[str, float | list[float]]:
    """``err_xy [M, 2]`` estimate minus world truth (E, N) -> ATE against the world and the map truth."""
    rms = lambda d: float(np.sqrt(np.mean(np.sum(d * d, 1))))  # noqa: E731
    mean = err_xy.mean(0)
    return {"poses": int(len(err_xy)), "ate_world_m": rms(err_xy), "ate_map_m": rms(err_xy - shift),
            "mean_error_m": [float(v) for v in mean], "spread_about_mean_m": rms(err_xy - mean),
            "share_of_map_shift": float(mean @ shift / (shift @ shift)) if shift @ shift > 0 else float("nan")}


def analyse(out: Path, config: str = "demo") -> dict:
    """The online (after start-up) and smoothed trajectories of the demo run in ``out``."""
    conf = demo.build_conf(config)
    sim = demo.sim_conf_of(conf)
    drive_dir = demo.ensure_town(sim, demo.town_cache_dir(conf, sim), False)
    journal = out / "service_journal.sqlite"
    if not journal.exists():
        raise SystemExit(f"no demo journal at {journal}: run `make demo` (or pureacl demo --out {out}) first")
    svc = demo.service_conf(conf, drive_dir, demo.resolve_checkpoint(conf), "tcp/127.0.0.1:0", journal)
    drive = demo.read_drive(drive_dir)
    shift = np.asarray(json.loads((drive_dir / "meta.json").read_text())["map_shift_m"], float)[:2]
    j = Journal(journal)
    try:
        fused = j.published(demo.VEHICLE, "fused")
    finally:
        j.close()
    online = [p for p in fused if not p.get("initializing", False)]
    e_on = demo.error_series(drive.gt_stamp, drive.gt_pose, np.array([p["stamp"] for p in online]),
                             np.array([[p["x"], p["y"], p["yaw"]] for p in online]))
    s_off, p_off = demo.smooth_journal(journal, drive.origin, svc["fusion"])
    e_off = demo.error_series(drive.gt_stamp, drive.gt_pose, s_off, p_off)
    same = np.isin(np.round(e_off["stamps"], 4), np.round(e_on["stamps"], 4))
    err = lambda e: e["est"][:, :2] - e["gt"][:, :2]  # noqa: E731
    return {"map_shift_m": [float(v) for v in shift], "map_shift_norm_m": float(np.linalg.norm(shift)),
            "fused_online_after_startup": _stats(err(e_on), shift),
            "smoothed_offline_same_stamps": _stats(err(e_off)[same], shift)}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default="runs/demo", help="the demo's output folder (its service journal)")
    ap.add_argument("--config", default="demo")
    ap.add_argument("--json", default=None)
    args = ap.parse_args()
    res = analyse(Path(args.out), args.config)
    print(f"map shift of the demo town: {res['map_shift_norm_m']:.3f} m {res['map_shift_m']}")
    for name in ("fused_online_after_startup", "smoothed_offline_same_stamps"):
        s = res[name]
        print(f"{name:30s} poses {s['poses']:4d}  ATE world {s['ate_world_m']:.3f} m  map {s['ate_map_m']:.3f} m  "
              f"mean error {np.round(s['mean_error_m'], 3)} ({s['share_of_map_shift']:.0%} of the shift)  "
              f"spread {s['spread_about_mean_m']:.3f} m")
    if args.json:
        Path(args.json).parent.mkdir(parents=True, exist_ok=True)
        Path(args.json).write_text(json.dumps(res, indent=1))


if __name__ == "__main__":
    main()
