"""``pureacl localize``: localize one frame of a dataset, print the poses and plot the confidences."""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path

from ..data.ford import FordCrossView
from ..data.kitti import KittiCrossView
from ..data.sample import collate
from ..geometry import pose_errors
from .api import load_model, read_checkpoint, training_data
from .frame import FixedPatch, FrameLocalizer, images_from_sample, rig_from_sample
from .plotting import plot_confidence


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--dataset", required=True, type=Path, help="dataset root")
    parser.add_argument("--layout", required=True, choices=["kitti", "ford"])
    parser.add_argument("--index", required=True, type=int, help="frame index within the split")
    parser.add_argument("--out", required=True, type=Path, help="output folder (PNG and JSON)")
    parser.add_argument("--checkpoint", type=Path, default=None,
                        help="model checkpoint (default: shipped weights for the layout's rig)")
    parser.add_argument("--split", default="test", help="KITTI split name or Ford log/split (default: test)")
    parser.add_argument("--image-size", type=int, nargs=2, metavar=("W", "H"), default=None,
                        help="pre-resize ground images in the loader (default: none; the model resizes any "
                             "size to the input size its checkpoint records)")
    parser.add_argument("--seed", type=int, default=0, help="seed of the initial-pose offsets")


def _dataset_conf(args: argparse.Namespace, reader) -> dict:
    """Reader config: the checkpoint's training data config (keys the reader knows), then the flags."""
    conf: dict = {}
    if args.checkpoint is not None:
        extra = read_checkpoint(args.checkpoint).get("extra") or {}
        data = training_data(extra) or extra.get("data") or {}
        data = data.get("conf", data) if isinstance(data, dict) else {}
        conf = {k: v for k, v in data.items() if k in reader.default_conf and k != "seed"}
    if args.image_size is not None:
        conf["image_size"] = list(args.image_size)
    conf["seed"] = args.seed
    return conf


def _fmt_pose(T) -> str:
    x, y, yaw = (float(v) for v in T.data.reshape(3))
    return f"x {x:8.3f} m  y {y:8.3f} m  yaw {math.degrees(yaw):8.3f} deg"


def run(args: argparse.Namespace) -> int:
    rig = "front" if args.layout == "kitti" else "surround"
    model = load_model(args.checkpoint, rig=rig)
    reader = KittiCrossView if args.layout == "kitti" else FordCrossView
    ds = reader(args.dataset, args.split, _dataset_conf(args, reader))
    sample = ds[args.index]
    b = collate([sample])
    # the one frame localizer, on the sample's own cameras and satellite patch (cut by the loader)
    frame = FrameLocalizer(model, rig_from_sample(sample), FixedPatch(sample["sat_image"], sample["sat_camera"]))
    fix = frame.localize(images_from_sample(sample), b["T_init"].data[0].double().numpy(), diagnostics=True)
    res = fix.result
    T_gt = b["T_gt"]
    err, err0 = pose_errors(res.pose, T_gt), pose_errors(b["T_init"], T_gt)
    std = res.cov_body[0].diagonal().clamp(min=0).sqrt()
    q = {k: float(v[0]) for k, v in res.quality.items() if v[0].numel() == 1}
    print(f"frame {args.index} of {args.layout}:{args.split} ({sample['meta'].get('name', '')})")
    print(f"  initial   {_fmt_pose(b['T_init'])}")
    print(f"  estimated {_fmt_pose(res.pose)}")
    print(f"  true      {_fmt_pose(T_gt)}")
    for name, e in (("initial", err0), ("estimated", err)):
        print(f"  {name:9s} error: longitudinal {float(e['longitudinal'][0]):7.3f} m, lateral "
              f"{float(e['lateral'][0]):7.3f} m, yaw {math.degrees(float(e['yaw'][0])):7.3f} deg")
    print(f"  1-sigma (body): forward {float(std[0]):.3f} m, left {float(std[1]):.3f} m, "
          f"yaw {math.degrees(float(std[2])):.3f} deg")
    print(f"  covariance (map, x y yaw): {res.cov_map[0].tolist()}")
    print(f"  quality: {q}")
    args.out.mkdir(parents=True, exist_ok=True)
    png = args.out / f"localize_{args.layout}_{args.index:06d}.png"
    plot_confidence(res.diagnostics, b["images"], b["sat_image"], b["sat_camera"], res.pose, T_gt,
                    camera_names=sample["camera_names"], path=png)
    summary = {"initial": b["T_init"].data[0].tolist(), "estimate": res.pose.data[0].tolist(),
               "truth": T_gt.data[0].tolist(), "cov_map": res.cov_map[0].tolist(),
               "cov_body": res.cov_body[0].tolist(), "quality": q,
               "error": {k: float(v[0]) for k, v in err.items()}}
    (args.out / f"localize_{args.layout}_{args.index:06d}.json").write_text(json.dumps(summary, indent=2))
    print(f"  wrote {png}")
    return 0

