"""Per-place medians of PureACL, IPM + NCC and the initial pose on a real-photo world split.

``.venv/bin/python -m benchmarks.per_place [--dataset data/photo_front2] [--split test1]
[--checkpoint CKPT] [--json OUT]``

Each frame's place is its drive's ``logs/<drive>/meta.json`` town, named by ``sim_config.yaml``
``photo.places``. PureACL runs as ``pureacl eval`` runs it (the checkpoint's own inference settings,
frozen offsets of the split), IPM + NCC with its defaults on the same frames. Errors are against the
world pose (``data.truth`` is not set).
"""

from __future__ import annotations

import argparse
import json
from collections import defaultdict
from pathlib import Path

import numpy as np
import torch
import yaml

from pureacl.geometry import Pose2
from pureacl.model import localize
from pureacl.train.baseline import ipm_ncc_localize
from pureacl.train.evaluate import loader
from pureacl.train.metrics import frame_errors
from pureacl.train.studies import DEFAULT_EVAL_CONF, checkpoint_for, eval_dataset, load_for_eval


def _abs_errors(T: Pose2, T_gt: Pose2) -> np.ndarray:
    """``[B, 3]`` absolute lateral, longitudinal (m) and yaw (deg) errors."""
    e = frame_errors(Pose2(T.data.double()), T_gt)
    return np.stack([np.abs(e["lateral"]), np.abs(e["longitudinal"]), np.abs(e["yaw"])], -1)


def per_place(root: str | Path, split: str, checkpoint: str | None = None) -> dict[str, dict[str, dict]]:
    """{place: {method: {frames, lateral_median, lateral_r1, longitudinal_median, longitudinal_r1, yaw_median}}}."""
    root = Path(root)
    places = yaml.safe_load((root / "sim_config.yaml").read_text())["photo"]["places"]
    model, extra = load_for_eval(checkpoint_for(checkpoint, "front"))
    ds = eval_dataset(root, "kitti", split, extra, DEFAULT_EVAL_CONF)
    errs: dict[str, dict[str, list[np.ndarray]]] = defaultdict(lambda: defaultdict(list))
    towns: dict[str, int] = {}
    for b in loader(ds):
        drive = b["meta"][0]["drive"]
        if drive not in towns:
            towns[drive] = int(json.loads((root / "logs" / drive / "meta.json").read_text())["town"])
        place = places[towns[drive]]
        a = (b["images"], b["cameras"], b["T_cam2body"], b["sat_image"], b["sat_camera"])
        errs[place]["PureACL"].append(_abs_errors(localize(model, *a, b["T_init"]).pose, b["T_gt"]))
        errs[place]["IPM + NCC"].append(_abs_errors(ipm_ncc_localize(*a, b["T_init"]), b["T_gt"]))
        errs[place]["initial pose"].append(_abs_errors(b["T_init"], b["T_gt"]))
    out: dict[str, dict[str, dict]] = {}
    for place, methods in errs.items():
        out[place] = {}
        for name, chunks in methods.items():
            v = np.concatenate(chunks)
            out[place][name] = {"frames": len(v), "lateral_median": float(np.median(v[:, 0])),
                                "lateral_r1": float(np.mean(v[:, 0] <= 1)),
                                "longitudinal_median": float(np.median(v[:, 1])),
                                "longitudinal_r1": float(np.mean(v[:, 1] <= 1)),
                                "yaw_median": float(np.median(v[:, 2]))}
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--dataset", default="data/photo_front2")
    ap.add_argument("--split", default="test1")
    ap.add_argument("--checkpoint", default=None, help="default: the shipped front weights")
    ap.add_argument("--json", default=None)
    args = ap.parse_args()
    torch.set_num_threads(1)
    res = per_place(args.dataset, args.split, args.checkpoint)
    print("| place | method | frames | lateral | <= 1 m | longitudinal | <= 1 m | yaw |")
    print("| --- | --- | --- | --- | --- | --- | --- | --- |")
    for place, methods in res.items():
        for name, r in methods.items():
            print(f"| {place} | {name} | {r['frames']} | {r['lateral_median']:.2f} m | {100 * r['lateral_r1']:.0f} % | "
                  f"{r['longitudinal_median']:.2f} m | {100 * r['longitudinal_r1']:.0f} % | {r['yaw_median']:.2f} |")
    if args.json:
        Path(args.json).write_text(json.dumps(res, indent=1))


if __name__ == "__main__":
    main()
