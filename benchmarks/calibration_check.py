"""Covariance calibration of a (calibrated) checkpoint on any split, without refitting its scale.

``.venv/bin/python -m benchmarks.calibration_check CHECKPOINT DATASET --layout ford --split test2
[--max-frames N] [--json OUT]``

``pureacl eval --study calibrate`` fits the scale on a validation split and reports one test split
of the same dataset; this script checks the shipped scale on further test data (e.g. another
rig's towns), with the same NEES statistics (``pureacl.train.calibration.calibration_report``).
"""

from __future__ import annotations

import json
from pathlib import Path

import torch

from benchmarks.split_args import checkpoint_split_parser
from pureacl.train.calibration import calibration_report, map_errors, nees
from pureacl.train.evaluate import run_model
from pureacl.train.studies import DEFAULT_EVAL_CONF, eval_dataset, load_for_eval


def main(argv: list[str] | None = None) -> None:
    ap = checkpoint_split_parser(__doc__)
    ap.add_argument("--json", default=None, help="write the report here")
    args = ap.parse_args(argv)
    torch.set_num_threads(1)
    model, extra = load_for_eval(args.checkpoint)
    ds = eval_dataset(args.dataset, args.layout, args.split, extra, DEFAULT_EVAL_CONF, max_frames=args.max_frames)
    res = run_model(model, ds, int(DEFAULT_EVAL_CONF["batch_size"]), True, "PureACL")
    stats = calibration_report(nees(map_errors(res.T_est, res.T_gt), res.cov_map))
    report = {"checkpoint": str(args.checkpoint), "dataset": str(args.dataset), "split": args.split,
              "cov_scale": float(model.cov_scale), **stats}
    text = json.dumps(report, indent=1)
    print(text)
    if args.json:
        Path(args.json).write_text(text + "\n")


if __name__ == "__main__":
    main()
