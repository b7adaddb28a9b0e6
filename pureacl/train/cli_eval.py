"""``pureacl eval``: the paper's metric table on a split, with baselines, ablations and studies.

    pureacl eval --dataset DIR --layout kitti|ford --split NAME [--checkpoint F] [--json OUT]
                 [--ablation NAME|all] [--study convergence|calibrate|figure] [key=value ...]

Without ``--checkpoint`` the shipped weights of the rig (kitti -> front, ford -> surround) are used.
Initial offsets are the split's frozen ones (or seeded per frame by ``offset_seed``), so two runs
give identical numbers.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from torch.utils.data import ConcatDataset

from ..config import load_config
from ..model import save_checkpoint
from .metrics import format_table
from .studies import (
    ABLATIONS,
    DEFAULT_EVAL_CONF,
    ablation_names,
    calibrate,
    checkpoint_for,
    confidence_figure,
    convergence_study,
    eval_dataset,
    evaluate_methods,
    load_for_eval,
    run_ablation,
    to_jsonable,
)

STUDIES = ("table", "convergence", "calibrate", "figure")


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--dataset", required=True, help="dataset root")
    parser.add_argument("--layout", required=True, choices=("kitti", "ford"))
    parser.add_argument("--split", required=True, help="split name (the test split of the study)")
    parser.add_argument("--checkpoint", default=None, help="model checkpoint (default: shipped weights)")
    parser.add_argument("--rig", default=None, choices=("front", "surround"),
                        help="shipped weights to use without --checkpoint (default from --layout)")
    parser.add_argument("--json", default=None, help="write the figures as JSON here")
    parser.add_argument("--config", default=None, help="eval YAML (e.g. eval_default); keys of DEFAULT_EVAL_CONF")
    parser.add_argument("--ablation", default=None, help=f"one of {sorted(ABLATIONS)} or 'all'")
    parser.add_argument("--ablation-checkpoint", action="append", default=[], metavar="NAME=PATH",
                        help="trained checkpoint of an architectural ablation (single_confidence, no_embedding)")
    parser.add_argument("--study", default="table", choices=STUDIES)
    parser.add_argument("--val-split", default="val", help="calibration: split(s) the uncertainty is fitted on, "
                                                           "joined by + (e.g. val+test1)")
    parser.add_argument("--save-calibrated", default=None, help="calibration: write the calibrated checkpoint")
    parser.add_argument("--as", dest="target", default="wide", choices=("wide", "tracking"),
                        help="calibration: fit the main uncertainty model (wide: the splits' offsets, ±5 m / ±15°) "
                             "or the tracking one (uncertainty_tracking: run with data.offset_ranges set to "
                             "tracking-sized priors)")
    parser.add_argument("--plot", default=None, help="PNG of the convergence / calibration / confidence study")
    parser.add_argument("--max-frames", type=int, default=None, help="evaluate this many frames (spread evenly)")
    parser.add_argument("overrides", nargs="*", help="key=value eval-config overrides, e.g. batch_size=8")


def _table(args, conf, path: Path) -> dict:
    model, extra = load_for_eval(path, conf["model"])
    ds = eval_dataset(args.dataset, args.layout, args.split, extra, conf, max_frames=args.max_frames)
    res, table = evaluate_methods(model, ds, conf)
    print(format_table({k: v.table() for k, v in res.items()}, title=f"{args.split} ({table['frames']} frames)"))
    return table


def _ablations(args, conf, path: Path) -> dict:
    trained = dict(s.split("=", 1) for s in args.ablation_checkpoint)
    names = ablation_names(args.layout, trained) if args.ablation == "all" else [args.ablation]
    tables = {n: run_ablation(n, path, args.dataset, args.layout, args.split, conf, trained) for n in names}
    print(format_table(tables, title=f"ablations on {args.split}"))
    return tables[names[0]] | {"ablations": tables} if len(names) > 1 else tables[names[0]]


def run(args: argparse.Namespace) -> int:
    conf = load_config(DEFAULT_EVAL_CONF, args.config, args.overrides)
    if args.max_frames:
        conf["max_frames"] = args.max_frames
    rig = args.rig or ("front" if args.layout == "kitti" else "surround")
    path = checkpoint_for(args.checkpoint, rig)
    if args.ablation:
        out = _ablations(args, conf, path)
    elif args.study == "table":
        out = _table(args, conf, path)
    else:
        model, extra = load_for_eval(path, conf["model"])
        ds = eval_dataset(args.dataset, args.layout, args.split, extra, conf, max_frames=args.max_frames)
        if args.study == "convergence":
            out = convergence_study(model, extra, args.dataset, args.layout, args.split, conf, args.plot)
        elif args.study == "calibrate":
            val = ConcatDataset([eval_dataset(args.dataset, args.layout, split, extra, conf, max_frames=args.max_frames)
                                 for split in args.val_split.split("+")])
            out = calibrate(model, val, ds, conf, args.plot, target=args.target)
            if args.save_calibrated:
                key = "calibration" if args.target == "wide" else "calibration_tracking"
                save_checkpoint(args.save_calibrated, model, extra={**extra, key: to_jsonable(out)})
        else:
            out = {"figures": [str(p) for p in confidence_figure(model, ds, conf["figure"]["frames"],
                                                                   args.plot or "confidence.png")]}
        print(json.dumps(to_jsonable(out), indent=1)[:4000])
    out = {**to_jsonable(out), "checkpoint": str(path), "split": args.split, "dataset": str(args.dataset)}
    if args.json:
        Path(args.json).parent.mkdir(parents=True, exist_ok=True)
        Path(args.json).write_text(json.dumps(out, indent=1))
    return 0
