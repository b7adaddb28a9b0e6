"""One-call localization and checkpoints (one file rebuilds model and config)."""

from __future__ import annotations

import logging
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import torch

from ..config import merge_strict
from ..geometry import Camera, OrthoCamera, Pose2, Pose3
from ..paths import weights_dir
from .pureacl import PureACL

log = logging.getLogger(__name__)

CHECKPOINT_VERSION = 1
RIGS = {"front": "pureacl_front.pt", "surround": "pureacl_surround.pt"}


@dataclass
class LocalizationResult:
    """``pose`` Pose2 [B] (``T_body2map``), ``cov_map``/``cov_body`` [B, 3, 3] over (x, y, yaw)
    (body: xy in the planar body frame, forward/left), ``quality`` dict of [B] tensors (``cost``,
    ``num_points``, ``iterations``, ``converged``), ``diagnostics`` (see :func:`diagnostics_of`) or None."""

    pose: Pose2
    cov_map: torch.Tensor
    cov_body: torch.Tensor
    quality: dict[str, torch.Tensor]
    diagnostics: dict[str, Any] | None = field(default=None)


def diagnostics_of(pred: dict[str, Any], B: int, N: int) -> dict[str, Any]:
    """Confidence maps and keypoints per camera, reshaped to ``[B, N, ...]``.

    Keys: ``V``, ``O`` (lists over levels, coarse to fine, of [B, N, h, w]), ``C`` [B, N, h, w],
    ``sat_V``, ``sat_O`` (lists of [B, h, w]), ``keypoints_px`` [B, N, K, 2] (input pixels),
    ``keypoints_body`` [B, N, K, 3], ``keypoints_valid`` [B, N, K], ``keypoints_score`` [B, N, K],
    ``T_init``/``T_levels`` (Pose2 [B]).
    """
    def bn(x: torch.Tensor) -> torch.Tensor:
        return x.detach().reshape(B, N, *x.shape[1:])

    kp = pred["keypoints"]
    return {
        "V": [bn(lv.V) for lv in pred["ground_levels"]], "O": [bn(lv.O) for lv in pred["ground_levels"]],
        "C": bn(pred["C"]),
        "sat_V": [lv.V.detach() for lv in pred["sat_levels"]], "sat_O": [lv.O.detach() for lv in pred["sat_levels"]],
        "keypoints_px": bn(kp.p2D), "keypoints_body": bn(kp.p3D_body), "keypoints_valid": bn(kp.valid),
        "keypoints_score": bn(kp.score), "T_init": pred["T_init"], "T_levels": pred["T_levels"],
    }


@torch.inference_mode()
def localize(model: PureACL, images: torch.Tensor, cameras: Camera, T_cam2body: Pose3, sat_image: torch.Tensor,
             sat_camera: OrthoCamera, T_init: Pose2, diagnostics: bool = False,
             sat_levels: list | None = None, tracking: bool = False) -> LocalizationResult:
    """Localize ground views against a satellite patch (inference mode, early stopping).

    Args:
        images: [B, N, 3, H, W] (or one sample [N, 3, H, W]) in [0, 1]; cameras: Camera [B, N]
            (or [N]); T_cam2body: Pose3 [B, N] (or [N]); sat_image: [B, 3, S, S] (or [3, S, S]);
            sat_camera: OrthoCamera [B] (or []); T_init: Pose2 [B] (or []).
        sat_levels: the patch's :meth:`PureACL.satellite_levels`, computed once for an earlier prior and
            reused (only with a prior-free satellite branch, :attr:`PureACL.prior_free_satellite`).
        tracking: the priors are tracking priors: use the tracking uncertainty model where the checkpoint has
            one (``uncertainty_tracking``; see :meth:`PureACL.tracking_applies`).
    Returns:
        :class:`LocalizationResult` with a leading batch dimension B (1 for one sample).
    """
    if images.dim() == 4:
        images, sat_image = images[None], sat_image[None]
        cameras, sat_camera = Camera(cameras.data[None]), OrthoCamera(sat_camera.data[None])
        T_cam2body, T_init = Pose3(T_cam2body.R[None], T_cam2body.t[None]), Pose2(T_init.data[None])
    was_training = model.training
    if was_training:  # (Module.eval walks every submodule: ~0.6 ms a frame when it changes nothing)
        model.eval()
    try:
        batch = {"images": images, "cameras": cameras, "T_cam2body": T_cam2body, "sat_image": sat_image,
                 "sat_camera": sat_camera, "T_init": T_init}
        if sat_levels is not None:
            batch["sat_levels"] = sat_levels
        if tracking:
            batch["tracking"] = True
        pred = model(batch)
    finally:
        if was_training:
            model.train()
    diag = diagnostics_of(pred, images.shape[0], images.shape[1]) if diagnostics else None
    return LocalizationResult(pred["pose"], pred["cov_map"], pred["cov_body"], pred["quality"], diag)


def save_checkpoint(path: str | Path, model: PureACL, conf: dict[str, Any] | None = None,
                    extra: dict[str, Any] | None = None) -> Path:
    """Write model weights, its config (``conf`` overrides ``model.conf`` when given) and ``extra``."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    ckpt = {"version": CHECKPOINT_VERSION, "conf": conf if conf is not None else model.conf,
            "state_dict": model.state_dict(), "extra": extra or {}}
    torch.save(ckpt, path)
    return path


def read_checkpoint(path: str | Path) -> dict[str, Any]:
    """The raw checkpoint dict (``version``, ``conf``, ``state_dict``, ``extra``)."""
    return torch.load(Path(path), map_location="cpu", weights_only=False)


def checkpoint_path(path: str | Path | None = None, rig: str = "front") -> Path:
    """``path``, or the shipped weights ``pureacl_<rig>.pt`` in :func:`pureacl.paths.weights_dir`
    (``$PUREACL_WEIGHTS``) when ``path`` is None."""
    if path is not None:
        return Path(path)
    if rig not in RIGS:
        raise ValueError(f"unknown rig {rig!r}; choose from {sorted(RIGS)}")
    path = weights_dir() / RIGS[rig]
    if not path.exists():
        raise FileNotFoundError(f"no shipped PureACL weights at {path}: train them with `pureacl train` "
                                "or set $PUREACL_WEIGHTS / pass a checkpoint path")
    return path


def load_model(path: str | Path | None = None, rig: str = "front") -> PureACL:
    """Rebuild a model from one checkpoint file, in eval mode, with its input contract
    (``conf.input``: the ground image size and satellite patch it was trained at, see
    :func:`checkpoint_input`), so that any image size given to it is resized to that.

    Args:
        path: checkpoint file; None loads the shipped weights ``pureacl_<rig>.pt`` from
            :func:`pureacl.paths.weights_dir` (``$PUREACL_WEIGHTS``).
        rig: ``front`` (1 camera, KITTI-like) or ``surround`` (4 cameras, Ford-like).
    """
    return model_from_checkpoint(read_checkpoint(checkpoint_path(path, rig)))


def model_from_checkpoint(ckpt: Mapping[str, Any], conf_override: Mapping[str, Any] | None = None) -> PureACL:
    """A model (eval mode) from a checkpoint dict, ``conf.input`` completed by :func:`checkpoint_input`;
    ``conf_override`` (strict) switches inference options."""
    conf = merge_strict(merge_strict(PureACL.default_conf, ckpt["conf"]), conf_override or {})
    conf["input"] = checkpoint_input(ckpt)
    model = PureACL(conf)
    model.load_state_dict(ckpt["state_dict"])
    return model.eval()


# ground image size of checkpoints written before ``conf.input`` existed: the simulator's CPU sizes
LEGACY_IMAGE_SIZE = {"kitti": [320, 96], "ford": [192, 128]}


def checkpoint_input(ckpt: Mapping[str, Any]) -> dict[str, Any]:
    """The input a checkpoint was trained at: ``{"image_size": [W, H], "sat_size": px, "sat_mpp": m/px}``.

    Read from ``conf.input`` (recorded by the first training step). Older checkpoints fall back
    to their recorded training-data config, then to the simulator's CPU defaults for the layout
    (a warning says so); ``image_size`` stays None only when nothing tells it.
    """
    rec = dict((ckpt.get("conf") or {}).get("input") or {})
    data = training_data(ckpt.get("extra") or {})
    data_conf = dict(data.get("conf") or {})
    size = rec.get("image_size") or data_conf.get("image_size")
    if size is None and data.get("layout") in LEGACY_IMAGE_SIZE:
        size = LEGACY_IMAGE_SIZE[data["layout"]]
        log.warning("checkpoint records no input image size; assuming %s's simulator size %dx%d",
                    data["layout"], *size)
    sat_size = rec.get("sat_size") or data_conf.get("sat_size") or 256
    sat_mpp = rec.get("sat_mpp") or data_conf.get("sat_mpp") or 0.32
    return {"image_size": None if size is None else [int(size[0]), int(size[1])],
            "sat_size": int(sat_size), "sat_mpp": float(sat_mpp)}


def rig_for(num_cameras: int) -> str:
    """Shipped-weights rig for a camera count: ``front`` for one camera, ``surround`` otherwise."""
    return "front" if num_cameras == 1 else "surround"


def patch_for(path: str | Path | None = None, rig: str = "front", sat_size: int | None = None,
              sat_mpp: float | None = None) -> tuple[int, float]:
    """Satellite patch ``(px, m/px)`` to cut for a checkpoint: ``sat_size``/``sat_mpp`` where
    given, each missing one from :func:`native_patch`; a warning when the patch's span or resolution is
    more than 10 % off the trained one.

    Raises:
        ValueError: for a patch under 16 px or a non-positive resolution.
    """
    n_size, n_mpp = native_patch(path, rig)
    sat_size = n_size if sat_size is None else sat_size
    sat_mpp = n_mpp if sat_mpp is None else sat_mpp
    if int(sat_size) < 16 or not float(sat_mpp) > 0:
        raise ValueError(f"satellite patch must be >= 16 px at > 0 m/px, got sat_size {sat_size} px, "
                         f"sat_mpp {sat_mpp} m/px")
    span, n_span = int(sat_size) * float(sat_mpp), n_size * n_mpp
    if abs(span / n_span - 1) > 0.1 or abs(float(sat_mpp) / n_mpp - 1) > 0.1:
        log.warning("satellite patch %d px at %.3g m/px (%.0f m) differs from the %d px at %.3g m/px (%.0f m) "
                     "the weights were trained with: expect worse fixes (a smaller patch loses the points that "
                     "project outside it)", int(sat_size), float(sat_mpp), span, n_size, n_mpp, n_span)
    return int(sat_size), float(sat_mpp)


def native_patch(path: str | Path | None = None, rig: str = "front") -> tuple[int, float]:
    """Satellite patch ``(side px, metres per px)`` the checkpoint was trained with.

    The network's receptive field is learned in metres, so inference should cut patches at this
    resolution (:func:`checkpoint_input`; 256 px x 0.32 m/px where nothing records it).
    """
    rec = checkpoint_input(read_checkpoint(checkpoint_path(path, rig)))
    return rec["sat_size"], rec["sat_mpp"]


def training_data(extra: Mapping[str, Any]) -> dict[str, Any]:
    """The ``data`` section (``layout``, ``root``, ``extra_roots``, ``conf``...) of the training
    config that ``pureacl train`` records in a checkpoint's ``extra``; {} when there is none."""
    return dict((extra.get("train_conf") or {}).get("data") or {})
