"""Provisional poses before fusion's start-up: how many, how far off, and is their covariance honest?

Run: ``OMP_NUM_THREADS=1 .venv/bin/python -m benchmarks.bench_provisional [--dataset DIR] [--drives 6]
[--receiver-spec] [--startup-prior SIGMA_XY SIGMA_YAW] [--json OUT]``

Each of the first ``--drives`` drives of ``--dataset`` (default ``data/sim_front``) is processed offline by the
service's own processor (oracle localizer); for every ``pose_fused`` with ``"initializing": true`` the
position error against ground truth is compared with its covariance (squared Mahalanobis distance against
the chi-square 95 % / 99 % quantiles, 2 dof) and, where the heading is known, the yaw error with its sigma.
``--receiver-spec`` gives the vehicle its receiver's white noise from each drive's meta.json
(``noise.gps.white_sigma_m``: ``vehicles.*.gps_white_sigma_m``) and fusion the drive's GPS error states
(:func:`fusion.drift.sensor_spec`), so that the provisional heading uses the receiver's error model
(:class:`service.provisional.ReceiverNoise`); without it every fix's reported sigma counts as independent.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
from scipy.stats import chi2

from fusion.drift import sensor_spec
from pureacl.app.doubles import localizer_factory
from pureacl.paths import data_dir
from service.drive_events import ground_truth
from service.offline import process_drive
from service.settings import load_service_config


def drive_conf(d: Path, receiver_spec: bool, startup_prior: list[float] | None = None) -> dict:
    """The service config of one drive (oracle localizer, in-memory journal)."""
    meta = json.loads((d / "meta.json").read_text())
    vehicle: dict = {"calibration": str(d / "meta.json")}
    update: dict = {"localizer": {"kind": "oracle"}, "journal": {"path": ":memory:"}}
    if startup_prior:
        update["localizer"]["startup_prior"] = {"max_sigma_xy": startup_prior[0], "max_sigma_yaw": startup_prior[1]}
    if receiver_spec:
        vehicle["gps_white_sigma_m"] = float(meta["noise"]["gps"]["white_sigma_m"])
        update["fusion"] = sensor_spec(meta, {})
    return load_service_config(update={**update, "vehicles": {"car1": vehicle}})


def measure(drives: list[Path], receiver_spec: bool, startup_prior: list[float] | None = None) -> dict:
    """Per-drive counts and the pooled error statistics of the provisional poses."""
    d2, zyaw, per_drive, pos_err, unknown = [], [], [], [], 0
    for d in drives:
        out = process_drive(d, drive_conf(d, receiver_spec, startup_prior), localizer_factory=localizer_factory)
        gt_t, gt = ground_truth(d)
        init = [p for p in out["fused"] if p["initializing"]]
        per_drive.append(len(init))
        for p in init:
            g = gt[int(np.argmin(np.abs(gt_t - p["stamp"])))]
            cov = np.asarray(p["cov"])
            e = g[:2] - [p["x"], p["y"]]
            pos_err.append(float(np.hypot(*e)))
            d2.append(float(e @ np.linalg.solve(cov[:2, :2], e)))
            if cov[2, 2] > 1.0:
                unknown += 1
                continue
            zyaw.append(abs(np.remainder(g[2] - p["yaw"] + np.pi, 2 * np.pi) - np.pi) / np.sqrt(cov[2, 2]))
    d2, zyaw = np.array(d2), np.array(zyaw)
    return {"drives": len(drives), "per_drive": per_drive, "poses": int(len(d2)),
            "mean_per_drive": float(np.mean(per_drive)) if per_drive else 0.0,
            "pos_rmse_m": float(np.sqrt(np.mean(np.square(pos_err)))) if pos_err else float("nan"),
            "inside95": float(np.mean(d2 < chi2.ppf(0.95, 2))), "inside99": float(np.mean(d2 < chi2.ppf(0.99, 2))),
            "median_d2": float(np.median(d2)), "heading_known": int(len(zyaw)), "heading_unknown": unknown,
            "median_yaw_z": float(np.median(zyaw)) if len(zyaw) else float("nan"),
            "within_2sigma": float(np.mean(zyaw < 2)) if len(zyaw) else float("nan")}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--dataset", default=None, help="a `pureacl sim` root (default: $PUREACL_DATA/sim_front)")
    ap.add_argument("--drives", type=int, default=6)
    ap.add_argument("--receiver-spec", action="store_true",
                    help="the receiver's error model from each drive's meta.json (see the module docstring)")
    ap.add_argument("--startup-prior", type=float, nargs=2, metavar=("SIGMA_XY", "SIGMA_YAW"), default=None,
                    help="localizer.startup_prior (m, rad): the (oracle) localizer runs from the provisional pose "
                    "when it is this certain, as in `make demo` (5 0.26)")
    ap.add_argument("--json", default=None)
    args = ap.parse_args(argv)
    root = Path(args.dataset) if args.dataset else data_dir() / "sim_front"
    drives = sorted(p.parent for p in (root / "logs").glob("*/DONE"))[:args.drives]
    if not drives:
        ap.error(f"no finished drives under {root / 'logs'}")
    r = measure(drives, args.receiver_spec, args.startup_prior)
    print(f"drives {r['drives']}, provisional poses per drive {r['per_drive']} (total {r['poses']}, mean "
          f"{r['mean_per_drive']:.1f}), position RMSE {r['pos_rmse_m']:.2f} m")
    print(f"position inside 95 % ellipse {r['inside95']:.3f}, inside 99 % {r['inside99']:.3f}, median squared "
          f"Mahalanobis {r['median_d2']:.2f} (2 dof: 1.39)")
    print(f"heading known for {r['heading_known']}, unknown (uniform) for {r['heading_unknown']}; |yaw error| / "
          f"sigma median {r['median_yaw_z']:.2f} (Gaussian: 0.67), within 2 sigma {r['within_2sigma']:.3f} "
          "(Gaussian: 0.954)")
    if args.json:
        Path(args.json).parent.mkdir(parents=True, exist_ok=True)
        Path(args.json).write_text(json.dumps({"dataset": str(root), "receiver_spec": args.receiver_spec,
                                               "startup_prior": args.startup_prior, **r},
                                              indent=1) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
