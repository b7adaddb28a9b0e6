"""Real PureACL results on a simulator drive (``pureacl drift --visual model``), optional.

Needs ``pureacl.model`` weights, the drive's ``frames.csv`` images, the rig in ``meta.json``
(``cameras``: names, size, intrinsics, extrinsics as 4x4) and the satellite tiles
(``meta.json`` ``tiles``), cut at the resolution the weights were trained with
(:func:`pureacl.model.patch_for`) unless ``sat_size``/``sat_mpp`` say otherwise. The initial
pose of each frame is the ground truth perturbed uniformly within ``init_range`` (longitudinal m,
lateral m, yaw deg), like the paper's evaluation; the fusion then treats the results exactly like
simulated ones.
"""

from __future__ import annotations

import csv
import logging

import numpy as np
import torch
from tqdm import tqdm

from pureacl.data.sample import load_rgb, rgb_to_tensor
from pureacl.data.tiles import MapCoverageError, TileSource
from pureacl.geometry import Camera, Pose2, Pose3, perturb_pose
from pureacl.model import load_model, localize, patch_for, rig_for

from .drive import Drive

__all__ = ["model_conf", "model_visual"]

log = logging.getLogger(__name__)

model_conf: dict = {"weights": None, "every": 1, "init_range": [5.0, 5.0, 10.0],
                    "sat_size": None, "sat_mpp": None,  # None: the weights' training patch (native_patch)
                    "seed": 3}


def _rig(drive: Drive) -> tuple[list[str], Camera, Pose3]:
    c = drive.meta["cameras"]
    cams = Camera(torch.tensor(c["intrinsics"], dtype=torch.float32))
    T = Pose3.from_matrix(torch.tensor(c["extrinsics"], dtype=torch.float32))
    return list(c["names"]), cams, T


def _frames(drive: Drive) -> dict[int, list[str]]:
    with open(drive.path / "frames.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    names = list(drive.meta["cameras"]["names"])
    return {int(r["frame"]): [r[n] for n in names] for r in rows}


def model_visual(drive: Drive, conf: dict | None = None) -> list[dict]:
    """PureACL results [{key, pose [3], cov_map [3,3], converged}] for every ``every``-th frame
    (frames whose satellite patch leaves the tiles get none, with a warning)."""
    conf = {**model_conf, **(conf or {})}
    root = drive.path.parents[1]
    names, cams, T_cam2body = _rig(drive)
    rig = rig_for(len(names))
    model = load_model(conf["weights"], rig=rig)
    sat_size, mpp = patch_for(conf["weights"], rig, conf["sat_size"], conf["sat_mpp"])
    tiles = TileSource(root / drive.meta["tiles"]["folder"], int(drive.meta["tiles"]["zoom"]))
    frames = _frames(drive)
    rng = np.random.default_rng(conf["seed"])
    lo, la, yw = conf["init_range"]
    size = [int(v) for v in drive.meta["cameras"]["size"]]
    out, off_map = [], []
    for k in tqdm(range(0, len(drive.gt_pose), conf["every"]), desc="PureACL", leave=False):
        gt = Pose2(torch.tensor(drive.gt_pose[k], dtype=torch.float64))
        u = rng.uniform(-1, 1, 3)
        T_init = perturb_pose(gt, torch.tensor(u[1] * la), torch.tensor(u[0] * lo), torch.tensor(np.radians(u[2] * yw)))
        lat, lon, _ = drive.origin.from_enu(float(T_init.t[0]), float(T_init.t[1]), 0.0)
        try:
            sat, sat_cam = tiles.patch(float(lat), float(lon), sat_size, mpp, origin=drive.origin)
        except MapCoverageError:  # the patch leaves the satellite map: no visual result for this frame
            off_map.append(k)
            continue
        images = torch.stack([load_rgb(root / p, size) for p in frames[k]])
        res = localize(model, images, cams, T_cam2body, rgb_to_tensor(sat), sat_cam, T_init.to(torch.float32))
        out.append({"key": k, "pose": res.pose.data[0].double().numpy(), "cov_map": res.cov_map[0].double().numpy(),
                    "converged": bool(res.quality["converged"][0]), "outlier": False})
    if off_map:
        log.warning("PureACL skipped %d of %d frames whose %d-px satellite patch at %.2f m/px leaves the map "
                    "(frames %d..%d)", len(off_map), len(out) + len(off_map), sat_size, mpp, off_map[0], off_map[-1])
    return out
