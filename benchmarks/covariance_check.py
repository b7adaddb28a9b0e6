"""How honest a checkpoint's covariance is on a split, without fitting anything.

``.venv/bin/python -m benchmarks.covariance_check --dataset data/photo_front2 --split test2
[--checkpoint CKPT] [--truth world|map] [--json OUT]``

PureACL runs through ``pureacl eval``'s own :func:`~pureacl.train.evaluate.run_model` (the checkpoint's
inference settings, the split's frozen offsets); the figures are those ``pureacl eval --study calibrate``
reports for its test split (:func:`~pureacl.train.calibration.calibration_report`: NEES, ellipse coverage)
plus the AUROC of ``1 - quality.inlier_prob`` for "position error > 1 m". ``--truth map`` measures against
the map-registered pose (``data.truth=map``), which is what an image matcher can find.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
import torch

from pureacl.config import merge_strict
from pureacl.train.calibration import auroc, calibration_report, map_errors, nees
from pureacl.train.evaluate import run_model
from pureacl.train.studies import DEFAULT_EVAL_CONF, INLIER_RADIUS_M, checkpoint_for, eval_dataset, load_for_eval


def covariance_check(root: str | Path, split: str, checkpoint: str | None = None, truth: str = "world") -> dict:
    """``calibration_report`` of the split plus ``auroc_error_gt_1m`` and ``frames_error_gt_1m``."""
    model, extra = load_for_eval(checkpoint_for(checkpoint, "front"))
    conf = merge_strict(DEFAULT_EVAL_CONF, {"data": {"truth": truth}} if truth != "world" else {})
    res = run_model(model, eval_dataset(root, "kitti", split, extra, conf), progress=False)
    err = map_errors(res.T_est, res.T_gt)
    out = calibration_report(nees(err, res.cov_map))
    far = err[:, :2].norm(dim=-1).numpy() > INLIER_RADIUS_M
    if "inlier_prob" in res.quality:
        out["auroc_error_gt_1m"] = auroc(1 - np.asarray(res.quality["inlier_prob"], np.float64), far)
    out["frames_error_gt_1m"] = int(far.sum())
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--dataset", default="data/photo_front2")
    ap.add_argument("--split", default="test2")
    ap.add_argument("--checkpoint", default=None, help="default: the shipped front weights")
    ap.add_argument("--truth", choices=("world", "map"), default="world")
    ap.add_argument("--json", default=None)
    args = ap.parse_args()
    torch.set_num_threads(1)
    out = covariance_check(args.dataset, args.split, args.checkpoint, args.truth)
    print(json.dumps(out, indent=1))
    if args.json:
        Path(args.json).parent.mkdir(parents=True, exist_ok=True)
        Path(args.json).write_text(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()
