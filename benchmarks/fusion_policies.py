"""Which use of PureACL's inlier probability pays in fusion? One set of fixes, several engine policies.

``.venv/bin/python -m benchmarks.fusion_policies DRIVE_DATASET [--weights CKPT] [--every N] [--json OUT]``

PureACL runs once per frame from the truth perturbed by +-5 m / +-10 deg (``init: perturbed``; the
fixes are cached next to ``--json``), then the same fixes are fused under each policy of
:data:`POLICIES`: the chi-square gate alone, a minimum inlier probability, the covariance divided
by the probability, and combinations. Reported per policy: ATE online and offline, mean NEES
online, fixes accepted, and fixes more than 1 m off that fusion accepted.
"""

from __future__ import annotations

import argparse
import json
import pickle
from pathlib import Path

import numpy as np

from fusion.drift import run_drift
from fusion.drive import find_drive, read_drive
from pureacl.app.model_visual import model_visual

POLICIES: dict[str, dict] = {
    "gate only": {},
    "min_prob 0.2": {"visual": {"inlier": {"min_prob": 0.2}}},
    "min_prob 0.5": {"visual": {"inlier": {"min_prob": 0.5}}},
    "weight 1/p": {"visual": {"inlier": {"weight": True}}},
    "weight 1/p + min_prob 0.2": {"visual": {"inlier": {"weight": True, "min_prob": 0.2}}},
    "cauchy kernel": {"visual": {"kernel": "cauchy"}},
    "divergence re-init, 2 s at 1 - 1e-8": {"kidnap": {"divergence_window_s": 2.0}},
    "divergence re-init, 2 s at 0.9999": {"kidnap": {"divergence_window_s": 2.0, "divergence_prob": 0.9999}},
}


def main(argv: list[str] | None = None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("dataset")
    ap.add_argument("--weights", default=None)
    ap.add_argument("--every", type=int, default=1)
    ap.add_argument("--json", default="runs/fusion_policies/policies.json")
    args = ap.parse_args(argv)
    out = Path(args.json)
    out.parent.mkdir(parents=True, exist_ok=True)
    drive = read_drive(find_drive(args.dataset))
    cache = out.with_suffix(".fixes.pkl")
    if cache.exists():
        visual = pickle.loads(cache.read_bytes())
    else:
        visual = model_visual(drive, {"weights": args.weights, "every": args.every, "init": "perturbed"})
        cache.write_bytes(pickle.dumps(visual))
    gt = np.asarray(drive.gt_pose)
    err = np.array([np.hypot(*(m["pose"][:2] - gt[m["key"], :2])) for m in visual])
    rows = {}
    for name, engine in POLICIES.items():
        res = run_drift(drive, {"engine": {"odometry": {"corr_time": 2.0}, **engine}}, visual)
        on = res.stats["online"]
        rows[name] = {"ate_online": res.table["fused_online"]["ate_rmse"],
                      "ate_offline": res.table["fused_offline"]["ate_rmse"],
                      "nees_online": res.stats["nees_mean"]["fused_online"],
                      "nees_offline": res.stats["nees_mean"]["fused_offline"],
                      "visual_accepted": on.get("visual_accepted"), "visual_rejected": on.get("visual_rejected"),
                      "reinit": on.get("reinit", 0), "divergence": on.get("divergence", 0),
                      **res.stats["visual_wrong_accepted"]}
        print(name, json.dumps(rows[name]))
    report = {"dataset": args.dataset, "weights": args.weights, "fixes": len(visual),
              "fix_error_median_m": float(np.median(err)), "fix_error_gt_1m_share": float((err > 1).mean()),
              "gps_odometry_ate": res.table["gps_odometry"]["ate_rmse"], "policies": rows}
    out.write_text(json.dumps(report, indent=1) + "\n")
    return report


if __name__ == "__main__":
    main()
