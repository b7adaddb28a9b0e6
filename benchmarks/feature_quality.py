"""Do the selection and the features work? Occluder share of keypoints, feature spread, landscape sharpness.

``.venv/bin/python -m benchmarks.feature_quality CHECKPOINT DATASET --layout kitti [--split test2]
[--max-frames N] [--json OUT] [model.key=value ...]``

Per frame, from the truth (no LM involved):

- **occluders**: the share of the selected keypoints (VOKD, valid ones), and of their finest-level LM weight
  V * O (``occluder_weight_share``, one camera), whose pixel is not ground plane in the dataset's occluder
  mask (``masks/`` of a simulator dataset, or hand-drawn road masks in the same format). Frames without a
  mask are left out of that figure;
- **feature spread**: over the valid below-horizon pixels of the finest ground level, the mean
  per-channel standard deviation of the unit feature vectors (an even spread over the sphere would
  give about ``1/sqrt(D)``) and the mean cosine of a pixel's feature to the frame's mean feature;
- **landscape sharpness**: on each level, the cost at the true pose against the best cost on a
  grid (``+-6 m`` at 1 m, ``+-15 deg`` at 2.5 deg) outside the true basin (2 m / 5 deg):
  ``margin = (c_wrong - c_true) / c_true`` (> 0: the truth wins), and the share of frames it wins.
"""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path

import numpy as np
import torch
from tqdm import tqdm

from pureacl.config import parse_overrides
from pureacl.data.sample import collate
from pureacl.geometry import Camera, Pose3
from pureacl.geometry.conventions import wrap_angle
from pureacl.model.keypoints import candidate_mask
from pureacl.model.optimizer import grid_costs, pose_grid
from pureacl.train.evaluate import frame_subset
from pureacl.train.studies import DEFAULT_EVAL_CONF, eval_dataset, load_for_eval


def frame_stats(model, batch: dict) -> dict[str, float]:
    """The three figures for one frame (batch of one)."""
    with torch.inference_mode():
        pred = model(batch)
    kp, st = pred["keypoints"], model.lm_settings()
    out: dict[str, float] = {}
    if "ground_mask" in batch:
        m = batch["ground_mask"].flatten(0, 1)  # [N, H, W] at the loader's image size
        H, W = m.shape[-2:]
        h_in, w_in = batch["images"].shape[-2:]
        if model.image_size is not None:  # keypoints are in the model's input pixels
            w_in, h_in = model.image_size
        scale = kp.p2D.new_tensor([W / w_in, H / h_in])
        uv = ((kp.p2D + 0.5) * scale - 0.5).round().long()
        u, v = uv[..., 0].clamp(0, W - 1), uv[..., 1].clamp(0, H - 1)
        label = m[torch.arange(m.shape[0])[:, None], v, u]
        known = kp.valid & (label >= 0)
        if bool(known.any()):
            out["occluder_share"] = float(((label == 0) & known).sum() / known.sum())
            w = pred["problems"][-1].w_grd    # the finest level's LM weight (V * O), in keypoint order
            if w.numel() == label.numel():      # one camera: one weight per keypoint
                wk = w.reshape(label.shape) * known
                out["occluder_weight_share"] = float((wk * (label == 0)).sum() / wk.sum().clamp(min=1e-12))
    lv = pred["ground_levels"][-1]
    M, D, h, w = lv.feat.shape
    images, cams = model.fit_images(batch["images"], batch["cameras"])
    Tc = batch["T_cam2body"]
    mask = candidate_mask(Camera(cams.data.flatten(0, 1)), Pose3(Tc.R.flatten(0, 1), Tc.t.flatten(0, 1)),
                          tuple(images.shape[-2:]), (h, w), model.conf["keypoints"]["max_distance"])
    f = lv.feat.permute(0, 2, 3, 1)[mask]  # [Q, D]
    if len(f) > 1:
        out["feature_std"] = float(f.std(0).mean())
        mean = torch.nn.functional.normalize(f.mean(0), dim=0)
        out["feature_cos_to_mean"] = float((f @ mean).mean())
    T_gt = batch["T_gt"].data.to(torch.float32)
    grid = pose_grid(T_gt, 6.0, 1.0, math.radians(15), math.radians(2.5))
    d = grid - T_gt[:, None]
    far = (d[..., :2].norm(dim=-1) > 2.0) | (wrap_angle(d[..., 2]).abs() > math.radians(5))
    for i, prob in enumerate(pred["problems"]):
        costs, _ = grid_costs(prob, grid, st)
        c_true = costs[0, int(np.argmin(d[0].abs().sum(-1).numpy()))]
        c_wrong = costs[0][far[0]].min()
        out[f"margin/{i}"] = float((c_wrong - c_true) / c_true.clamp(min=1e-9))
    return out


def summarise(rows: list[dict[str, float]]) -> dict[str, float]:
    keys = sorted({k for r in rows for k in r})
    out: dict[str, float] = {"frames": len(rows)}
    for k in keys:
        v = np.array([r[k] for r in rows if k in r], np.float64)
        out[k + "_mean"] = float(v.mean())
        if k.startswith("margin/"):
            out[k + "_median"] = float(np.median(v))
            out[k.replace("margin", "truth_wins") + "_share"] = float((v > 0).mean())
        out[k + "_frames"] = int(v.size)
    return out


def main(argv: list[str] | None = None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("checkpoint")
    ap.add_argument("dataset")
    ap.add_argument("--layout", choices=("kitti", "ford"), required=True)
    ap.add_argument("--split", default="test2")
    ap.add_argument("--max-frames", type=int, default=100)
    ap.add_argument("--json", default=None)
    ap.add_argument("overrides", nargs="*", help="model.key=value and data.key=value overrides (e.g. "
                    "model.keypoints.patch_size=4 data.truth=map)")
    args = ap.parse_intermixed_args(argv)
    torch.set_num_threads(1)
    over = parse_overrides(args.overrides)
    unknown = sorted(set(over) - {"model", "data"})
    if unknown:
        ap.error(f"overrides must start with model. or data., got {unknown}")
    model, extra = load_for_eval(args.checkpoint, over.get("model", {}))
    data = {**({"masks": True} if args.layout == "kitti" else {}), **over.get("data", {})}
    ds = eval_dataset(args.dataset, args.layout, args.split, extra, DEFAULT_EVAL_CONF, overrides=data)
    ds = frame_subset(ds, args.max_frames)
    rows = [frame_stats(model, collate([ds[i]])) for i in tqdm(range(len(ds)), desc="feature quality")]
    report = {"checkpoint": str(args.checkpoint), "dataset": str(args.dataset), "split": args.split,
              "overrides": args.overrides, **summarise(rows)}
    text = json.dumps(report, indent=1)
    print(text)
    if args.json:
        Path(args.json).parent.mkdir(parents=True, exist_ok=True)
        Path(args.json).write_text(text + "\n")
    return report


if __name__ == "__main__":
    main()
