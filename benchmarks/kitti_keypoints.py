"""Where do PureACL's keypoints land on real KITTI photos? Judged with hand-drawn road masks.

``.venv/bin/python -m benchmarks.kitti_keypoints [--checkpoint CKPT] [--json OUT] [--plot PNG] [model.key=value ...]``

Six frames of the real KITTI raw sample (``$PUREACL_KITTI_SAMPLE``) have road polygons drawn by
hand (``benchmarks/data/kitti_road_masks.json``). The keypoints do not depend on the satellite
image, so the frames run against a blank patch at their OXTS pose. Reported per frame and overall:
the share of the selected keypoints off the road (cars, hedges, walls, sidewalks, sky), and how
well the on-ground confidence O ranks road above the rest (AUROC over the below-horizon pixels of
the finest level).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import cv2
import numpy as np
import torch

from pureacl.config import parse_overrides
from pureacl.data.kitti import KittiDrive, load_calib, raw_root
from pureacl.data.sample import read_rgb_uint8, rgb_to_tensor
from pureacl.geometry import Camera, OrthoCamera, Pose2, Pose3
from pureacl.model.api import checkpoint_path
from pureacl.model.keypoints import candidate_mask, sample_maps, to_level_pixels
from pureacl.paths import kitti_sample_dir
from pureacl.train.calibration import auroc
from pureacl.train.studies import load_for_eval

MASKS = Path(__file__).parent / "data" / "kitti_road_masks.json"


def road_mask(poly: list, size: tuple[int, int]) -> np.ndarray:
    """bool [H, W]: inside the hand-drawn road polygon."""
    m = np.zeros((size[1], size[0]), np.uint8)
    cv2.fillPoly(m, [np.asarray(poly, np.int32)], 1)
    return m.astype(bool)


def run_frame(model, calib, rgb: np.ndarray, road: np.ndarray) -> dict:
    cam = Camera.from_K(calib.K, rgb.shape[1], rgb.shape[0], dtype=torch.float32)
    T = calib.T_cam2body(1.65)
    S = int(model.conf["input"]["sat_size"] or 256)
    sat_cam = OrthoCamera.centred(S, S, float(model.conf["input"]["sat_mpp"] or 0.32), 0.0, 0.0, dtype=torch.float32)
    batch = {"images": rgb_to_tensor(rgb)[None, None], "cameras": Camera(cam.data[None, None]),
             "T_cam2body": Pose3(T.R[None, None], T.t[None, None]), "sat_image": torch.full((1, 3, S, S), 0.5),
             "sat_camera": OrthoCamera(sat_cam.data[None]), "T_init": Pose2(torch.zeros(1, 3))}
    with torch.inference_mode():
        pred = model(batch)
    kp = pred["keypoints"]
    w_in, h_in = model.image_size or (rgb.shape[1], rgb.shape[0])
    scale = kp.p2D.new_tensor([rgb.shape[1] / w_in, rgb.shape[0] / h_in])
    uv = ((kp.p2D[0] + 0.5) * scale - 0.5).round().long()
    u, v = uv[:, 0].clamp(0, rgb.shape[1] - 1).numpy(), uv[:, 1].clamp(0, rgb.shape[0] - 1).numpy()
    valid = kp.valid[0].numpy()
    on_road = road[v, u][valid]
    O = pred["ground_levels"][-1].O  # [1, h, w]
    h, w = O.shape[-2:]
    cams = cam.resize(w_in, h_in)
    cand = candidate_mask(Camera(cams.data[None]), Pose3(T.R[None], T.t[None]), (h_in, w_in), (h, w), 100.0)[0]
    vv, uu = torch.nonzero(cand, as_tuple=True)
    p_in = to_level_pixels(torch.stack([uu, vv], -1).float(), (h, w), (h_in, w_in))
    p_full = ((p_in + 0.5) * scale - 0.5).round().long()
    lab = road[p_full[:, 1].clamp(0, rgb.shape[0] - 1).numpy(), p_full[:, 0].clamp(0, rgb.shape[1] - 1).numpy()]
    o = sample_maps(O[:, None], torch.stack([uu, vv], -1).float()[None])[0, :, 0].numpy()
    return {"keypoints": int(valid.sum()), "off_road_share": float(1 - on_road.mean()) if on_road.size else None,
            "O_auroc_road": auroc(o, lab), "O_road_mean": float(o[lab].mean()), "O_other_mean": float(o[~lab].mean()),
            "uv": np.stack([u[valid], v[valid]], 1).tolist()}


def main(argv: list[str] | None = None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--checkpoint", default=None, help="default: the shipped front weights")
    ap.add_argument("--json", default=None)
    ap.add_argument("--plot", default=None, help="PNG of the keypoints over the road masks")
    ap.add_argument("overrides", nargs="*", help="model.key=value overrides")
    args = ap.parse_args(argv)
    torch.set_num_threads(1)
    root = kitti_sample_dir()
    spec = json.loads(MASKS.read_text())
    if not (root / spec["date"]).is_dir():
        raise SystemExit(f"KITTI raw sample not found at {root} (set $PUREACL_KITTI_SAMPLE)")
    path = checkpoint_path(args.checkpoint, "front")
    model, _ = load_for_eval(path, parse_overrides(args.overrides).get("model", {}))
    calib = load_calib(root / spec["date"])
    drv = KittiDrive(raw_root(root), spec["date"], spec["drive"])
    rows, tiles = {}, []
    for f, poly in spec["frames"].items():
        rgb = read_rgb_uint8(drv.image_path(int(f)))
        road = road_mask(poly, tuple(spec["size"]))
        rows[f] = run_frame(model, calib, rgb, road)
        if args.plot:
            im = rgb.copy()
            im[road] = (0.6 * im[road] + 0.4 * np.array([0, 255, 0])).astype(np.uint8)
            for u, v in rows[f]["uv"]:
                cv2.circle(im, (int(u), int(v)), 4, (255, 0, 0) if road[v, u] else (255, 255, 0), -1)
            tiles.append(im)
    shares = [r["off_road_share"] for r in rows.values() if r["off_road_share"] is not None]
    report = {"checkpoint": str(path), "overrides": args.overrides,
              "off_road_share_mean": float(np.mean(shares)),
              "O_auroc_road_mean": float(np.nanmean([r["O_auroc_road"] for r in rows.values()])),
              "frames": {f: {k: v for k, v in r.items() if k != "uv"} for f, r in rows.items()}}
    print(json.dumps(report, indent=1))
    if args.json:
        Path(args.json).parent.mkdir(parents=True, exist_ok=True)
        Path(args.json).write_text(json.dumps(report, indent=1) + "\n")
    if args.plot and tiles:
        grid = np.vstack(tiles)
        cv2.imwrite(args.plot, cv2.cvtColor(cv2.resize(grid, (grid.shape[1] // 2, grid.shape[0] // 2)),
                                            cv2.COLOR_RGB2BGR))
    return report


if __name__ == "__main__":
    main()
