"""Cost of the sensor-error states: engine CPU time per frame with and without them.

Run: ``OMP_NUM_THREADS=1 .venv/bin/python -m benchmarks.bench_fusion_states [--duration 100]``. A synthetic
drive (``fusion.synthetic``, 10 Hz frames, 50 Hz odometry, 5 Hz GPS) replayed with PureACL-like fixes on
every frame (0.3 s late) and without them (GPS + odometry), in fixed-lag (10 s) and full iSAM2 mode; CPU
time (``time.process_time``) of the whole replay divided by the frames.
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time

from fusion.drift import _events, _feed, drift_conf, simulate_visual
from fusion.drive import read_drive
from fusion.engine import FusionEngine
from fusion.synthetic import write_synthetic_drive

OFF = {"states": {"odometry": False, "gps_bias": False}}


def run(drive, visual, conf: dict) -> float:
    eng = FusionEngine(conf, drive.origin)
    t0 = time.process_time()
    for e in _events(drive, visual, 0.3):
        _feed(eng, e[3], e[4])
    return (time.process_time() - t0) / len(drive.gt_stamp) * 1e3


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=100.0)
    ap.add_argument("--json", default=None)
    a = ap.parse_args(argv)
    with tempfile.TemporaryDirectory() as tmp:
        drive = read_drive(write_synthetic_drive(tmp, conf={"duration_s": a.duration, "seed": 2}))
        vis = simulate_visual(drive, drift_conf["visual"])
        rows = {}
        for mode in ("fixed_lag", "full"):
            for fixes, v in (("visual", vis), ("gps_odometry", None)):
                rows[f"{mode}/{fixes}"] = {name: run(drive, v, {**c, "mode": mode})
                                           for name, c in (("states", {}), ("no_states", OFF))}
    print(f"ms CPU per frame, {len(drive.gt_stamp)} frames")
    print("| mode / fixes | states (default) | no states |")
    print("| --- | --- | --- |")
    for k, r in rows.items():
        print(f"| {k} | {r['states']:.2f} | {r['no_states']:.2f} |")
    if a.json:
        with open(a.json, "w") as f:
            json.dump(rows, f, indent=1)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
