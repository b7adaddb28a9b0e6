"""Real PureACL results on a simulator drive (``pureacl drift --visual model``), optional.

Needs ``pureacl.model`` weights, the drive's ``frames.csv`` images, the rig in ``meta.json``
(``cameras``: names, size, intrinsics, extrinsics as 4x4) and the satellite tiles
(``meta.json`` ``tiles``). Both protocols run the one frame localizer the service runs,
:class:`pureacl.model.FrameLocalizer` (patches cut at the weights' training resolution unless
``sat_size``/``sat_mpp`` say otherwise):

- ``init: closed_loop`` (default): the service's per-frame path. PureACL starts from the fusion
  engine's prediction at the frame's stamp, the patch is cut there, and the fix enters the engine
  ``visual.delay_s`` later, as in ``pureacl serve``. Before the engine's start-up (from GPS and
  odometry) there is no prediction and PureACL does not run;
- ``init: perturbed``: the paper's protocol, for comparison. Each frame starts from the ground
  truth perturbed uniformly within ``init_range`` (longitudinal m, lateral m, yaw deg); the
  fusion then treats the results exactly like simulated ones.
"""

from __future__ import annotations

import csv
import logging

import numpy as np
import torch
from tqdm import tqdm

from fusion.drive import Drive
from pureacl.data.sample import read_rgb_uint8
from pureacl.data.tiles import MapCoverageError, TileSource
from pureacl.geometry import Pose2, perturb_pose
from pureacl.model import CameraRig, FrameLocalizer

__all__ = ["model_conf", "model_visual", "closed_loop_localizer", "drive_rig", "drive_localizer"]

log = logging.getLogger(__name__)

model_conf: dict = {"weights": None, "every": 1, "init": "closed_loop", "init_range": [5.0, 5.0, 10.0],
                    "sat_size": None, "sat_mpp": None,  # None: the weights' training patch (native_patch)
                    # > 0 with a prior-free satellite branch: one patch's features for priors this close
                    "sat_reuse_m": 0.0,
                    "seed": 3}
INITS = ("closed_loop", "perturbed")


def drive_rig(drive: Drive) -> CameraRig:
    """The drive's cameras (``meta.json``) as the frame localizer's rig."""
    c = drive.meta["cameras"]
    K, size, T = {}, {}, {}
    for name, cam, T_c2b in zip(c["names"], c["intrinsics"], c["extrinsics"]):
        w, h, fx, fy, cx, cy = (float(v) for v in cam)
        K[name] = np.array([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]])
        size[name], T[name] = (round(w), round(h)), np.asarray(T_c2b, dtype=np.float64)
    return CameraRig(list(c["names"]), K, size, T)


def drive_localizer(drive: Drive, conf: dict) -> FrameLocalizer:
    """FrameLocalizer for the drive: its rig, its tiles, the weights' patch geometry."""
    root = drive.path.parents[1]
    tiles = TileSource(root / drive.meta["tiles"]["folder"], int(drive.meta["tiles"]["zoom"]))
    return FrameLocalizer.from_checkpoint(conf["weights"], drive_rig(drive), tiles, drive.origin,
                                          conf["sat_size"], conf["sat_mpp"], sat_reuse_m=conf.get("sat_reuse_m", 0.0))


def _frames(drive: Drive) -> dict[int, list[str]]:
    with open(drive.path / "frames.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    names = list(drive.meta["cameras"]["names"])
    return {int(r["frame"]): [r[n] for n in names] for r in rows}


class _FrameImages:
    """uint8 images of frame k, by camera name (read on demand)."""

    def __init__(self, drive: Drive):
        self.root, self.names, self.frames = drive.path.parents[1], list(drive.meta["cameras"]["names"]), _frames(drive)

    def __call__(self, k: int) -> dict[str, np.ndarray]:
        return {n: read_rgb_uint8(self.root / p) for n, p in zip(self.names, self.frames[k])}


def _fix(k: int, fix) -> dict:
    return {"key": k, "pose": fix.pose, "cov_map": fix.cov_map, "converged": fix.converged, "outlier": False,
            "quality": fix.quality, "cov_inlier_map": fix.cov_inlier_map}


def closed_loop_localizer(drive: Drive, conf: dict | None = None):
    """The service's per-frame path as a :data:`fusion.drift.ClosedLoop` callable: every
    ``every``-th frame is localized from ``engine.predict(stamp)``; None before start-up and off the map."""
    conf = {**model_conf, **(conf or {})}
    frame, images = drive_localizer(drive, conf), _FrameImages(drive)
    bar = tqdm(total=len(drive.gt_pose), desc="PureACL (closed loop)", leave=False)

    def localize(engine, k: int, stamp: float) -> dict | None:
        bar.update(1)
        # fusion's prediction where the map has the vehicle (map offset added), as the service starts PureACL
        pred = engine.predict_in_map(stamp) if k % conf["every"] == 0 else None
        if pred is None or k not in images.frames:
            return None
        try:
            return _fix(k, frame.localize(images(k), pred[0], prior_cov=pred[1]))
        except MapCoverageError:  # the patch leaves the satellite map: no fix, as in the service
            log.warning("PureACL skipped frame %d: its satellite patch leaves the map", k)
            return None

    return localize


def model_visual(drive: Drive, conf: dict | None = None) -> list[dict]:
    """``init: perturbed``: PureACL results [{key, pose [3], cov_map [3,3], converged}] for every
    ``every``-th frame from the perturbed truth (frames whose patch leaves the tiles get none)."""
    conf = {**model_conf, **(conf or {})}
    frame, images = drive_localizer(drive, conf), _FrameImages(drive)
    rng = np.random.default_rng(conf["seed"])
    lo, la, yw = conf["init_range"]
    out, off_map = [], []
    for k in tqdm(range(0, len(drive.gt_pose), conf["every"]), desc="PureACL", leave=False):
        gt = Pose2(torch.tensor(drive.gt_pose[k], dtype=torch.float64))
        u = rng.uniform(-1, 1, 3)
        T_init = perturb_pose(gt, torch.tensor(u[1] * la), torch.tensor(u[0] * lo), torch.tensor(np.radians(u[2] * yw)))
        try:
            out.append(_fix(k, frame.localize(images(k), T_init.data.numpy())))
        except MapCoverageError:  # the patch leaves the satellite map: no visual result for this frame
            off_map.append(k)
    if off_map:
        log.warning("PureACL skipped %d of %d frames whose %d-px satellite patch at %.2f m/px leaves the map "
                    "(frames %d..%d)", len(off_map), len(out) + len(off_map), frame.patches.size_px,
                    frame.patches.mpp, off_map[0], off_map[-1])
    return out
