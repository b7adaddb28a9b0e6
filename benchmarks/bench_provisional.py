"""Provisional poses before fusion's start-up: how many, and is their covariance honest?

Run: ``OMP_NUM_THREADS=1 .venv/bin/python -m benchmarks.bench_provisional [--drives 6]``

Each of the first ``--drives`` ``data/sim_front`` drives is processed offline by the service's own
processor (oracle localizer); for every ``pose_fused`` with ``"initializing": true`` the position error
against ground truth is compared with its covariance (squared Mahalanobis distance against the
chi-square 95 % / 99 % quantiles, 2 dof) and, where the heading is known, the yaw error with its sigma.
"""

from __future__ import annotations

import argparse

import numpy as np
from scipy.stats import chi2

from pureacl.app.doubles import localizer_factory
from pureacl.paths import data_dir
from service.drive_events import ground_truth
from service.offline import process_drive
from service.settings import load_service_config


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--drives", type=int, default=6)
    args = ap.parse_args(argv)
    drives = sorted(p.parent for p in (data_dir() / "sim_front" / "logs").glob("*/DONE"))[:args.drives]
    d2, zyaw, per_drive, unknown = [], [], [], 0
    for d in drives:
        conf = load_service_config(update={"vehicles": {"car1": {"calibration": str(d / "meta.json")}},
                                           "localizer": {"kind": "oracle"}, "journal": {"path": ":memory:"}})
        out = process_drive(d, conf, localizer_factory=localizer_factory)
        gt_t, gt = ground_truth(d)
        init = [p for p in out["fused"] if p["initializing"]]
        per_drive.append(len(init))
        for p in init:
            g = gt[int(np.argmin(np.abs(gt_t - p["stamp"])))]
            cov = np.asarray(p["cov"])
            e = g[:2] - [p["x"], p["y"]]
            d2.append(float(e @ np.linalg.solve(cov[:2, :2], e)))
            if cov[2, 2] > 1.0:
                unknown += 1
                continue
            zyaw.append(abs(np.remainder(g[2] - p["yaw"] + np.pi, 2 * np.pi) - np.pi) / np.sqrt(cov[2, 2]))
    d2, zyaw = np.array(d2), np.array(zyaw)
    print(f"drives {len(drives)}, provisional poses per drive {per_drive} (total {len(d2)})")
    print(f"position inside 95 % ellipse {np.mean(d2 < chi2.ppf(0.95, 2)):.3f}, inside 99 % "
          f"{np.mean(d2 < chi2.ppf(0.99, 2)):.3f}, median squared Mahalanobis {np.median(d2):.2f} (2 dof: 1.39)")
    print(f"heading known for {len(zyaw)}, unknown (uniform) for {unknown}; |yaw error| / sigma median "
          f"{np.median(zyaw):.2f} (Gaussian: 0.67), within 2 sigma {np.mean(zyaw < 2):.3f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
