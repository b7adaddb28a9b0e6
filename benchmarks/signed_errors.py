"""Signed per-drive errors of a checkpoint on a simulator split, and how much of them is the
satellite misregistration of each town.

``.venv/bin/python -m benchmarks.signed_errors CHECKPOINT DATASET --layout ford --split test2
[--max-frames N] [--variant full]``

The simulator shifts each town's satellite image by a constant (E, N) offset (``satellite.
misregistration_m``). A matcher that fits the satellite perfectly is then off by that shift,
seen in the vehicle frame: ``longitudinal = s . forward``, ``lateral = s . right``. This script
rebuilds each town's shift from the dataset's ``sim_config.yaml`` and prints, per drive, the
signed median errors, the part the shift alone predicts, and the residual bias beyond it.
"""

from __future__ import annotations

import collections
from pathlib import Path

import numpy as np
import torch
import yaml

from benchmarks.split_args import checkpoint_split_parser
from pureacl.geometry import pose_errors
from pureacl.sim.generate import TownAssets, plan_drives
from pureacl.train.evaluate import frame_subset, run_model
from pureacl.train.studies import ABLATIONS, DEFAULT_EVAL_CONF, eval_dataset, load_for_eval


def town_shift(conf: dict, town: int) -> np.ndarray:
    """(E, N) metres by which the simulator misregistered ``town``'s satellite image."""
    img, cam = TownAssets(conf, town).satellite()
    n, mpp = img.shape[0], float(cam.mpp)
    half = n * mpp / 2
    return np.array([float(cam.origin[0]) + half - mpp / 2, float(cam.origin[1]) - half + mpp / 2])


def drive_of(name: str) -> str:
    """Frame name -> drive folder name (Ford: ``drive/...``; KITTI: ``date/drive/frame.png``)."""
    parts = name.split("/")
    return parts[1] if len(parts) > 2 else parts[0]


def main(argv: list[str] | None = None) -> None:
    ap = checkpoint_split_parser(__doc__)
    ap.add_argument("--variant", default="full", choices=sorted(ABLATIONS))
    args = ap.parse_args(argv)
    torch.set_num_threads(1)
    sim_conf = yaml.safe_load((Path(args.dataset) / "sim_config.yaml").read_text())
    towns = {s.name: s.town for s in plan_drives(sim_conf)}
    model_o, data_o, _ = ABLATIONS[args.variant]
    model, extra = load_for_eval(args.checkpoint, model_o)
    ds = frame_subset(eval_dataset(args.dataset, args.layout, args.split, extra, DEFAULT_EVAL_CONF, data_o),
                      args.max_frames)
    res = run_model(model, ds, 1, False)
    err = {k: v.detach().double().cpu().numpy() for k, v in pose_errors(res.T_est, res.T_gt).items()}
    yaw = res.T_gt.data[..., 2].detach().double().cpu().numpy()
    by_drive = collections.defaultdict(list)
    for i, n in enumerate(res.names):
        by_drive[drive_of(n)].append(i)
    print("| drive | frames | town shift E, N (m) | signed median lon / lat (m) | shift alone lon / lat (m) "
          "| residual lon / lat (m) |")
    print("| --- | --- | --- | --- | --- | --- |")
    shifts: dict[int, np.ndarray] = {}
    for drive, idx in sorted(by_drive.items()):
        idx = np.asarray(idx)
        town = towns[drive]
        s = shifts.setdefault(town, town_shift(sim_conf, town))
        c, n = np.cos(yaw[idx]), np.sin(yaw[idx])
        lon_s, lat_s = s[0] * c + s[1] * n, s[0] * n - s[1] * c  # forward (c, n); right (n, -c) in ENU
        lon, lat = err["longitudinal"][idx], err["lateral"][idx]
        print(f"| {drive} | {len(idx)} | {s[0]:+.2f}, {s[1]:+.2f} | {np.median(lon):+.3f} / {np.median(lat):+.3f} "
              f"| {np.median(lon_s):+.3f} / {np.median(lat_s):+.3f} "
              f"| {np.median(lon - lon_s):+.3f} / {np.median(lat - lat_s):+.3f} |")


if __name__ == "__main__":
    main()
