"""One frame localizer: model + camera rig + satellite patch + input resizing, numpy at its edge.

Every user of PureACL on a live or logged frame (the zenoh service, ``pureacl drift --visual
model``, the demo, ``pureacl localize``) goes through :class:`FrameLocalizer`. It is the only
place where torch meets numpy on the serving path:

- in: ``images`` camera name -> uint8 RGB ``[H, W, 3]`` at that camera's calibrated size (any
  size: the model resizes to the size it was trained at, ``PureACL.fit_images``, K scaled with
  it), and ``T_init`` = (x, y, yaw) ``T_body2map`` in the map's ENU frame (metres, radians);
- out: :class:`FrameFix` with the pose (x, y, yaw), ``cov_map`` [3, 3] over (x, y, yaw) in map
  axes (see :func:`pureacl.geometry.cov_body_to_map`), convergence and per-frame quality.

The satellite patch is cut north-up around the prior's position at the checkpoint's training
resolution (:func:`pureacl.model.patch_for`), by the one resampler of
:func:`pureacl.data.tiles.TileSource.patch`.
"""

from __future__ import annotations

import functools
import math
import time
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol

import numpy as np
import torch

from ..data.sample import resize_images
from ..geometry import Camera, GeoOrigin, OrthoCamera, Pose2, Pose3
from .api import LocalizationResult, load_model, localize, patch_for, rig_for
from .pureacl import PureACL


@dataclass
class CameraRig:
    """Calibrated cameras of one vehicle, in a fixed order.

    ``K[name]`` [3, 3] is given at ``size[name]`` = (width, height); ``T_cam2body[name]`` [4, 4]
    maps OpenCV camera axes to the body frame (x forward, y right, z down, origin on the ground).
    """

    names: list[str]
    K: dict[str, np.ndarray]
    size: dict[str, tuple[int, int]]
    T_cam2body: dict[str, np.ndarray]

    def cameras(self) -> Camera:
        """Camera [N] in ``names`` order, at the calibrated sizes."""
        return Camera(torch.stack([Camera.from_K(self.K[n], *self.size[n], dtype=torch.float32).data
                                   for n in self.names]))

    def extrinsics(self) -> Pose3:
        """``T_cam2body`` Pose3 [N] in ``names`` order."""
        T = torch.as_tensor(np.stack([self.T_cam2body[n] for n in self.names]), dtype=torch.float32)
        return Pose3.from_matrix(T)


@dataclass
class FrameFix:
    """PureACL's estimate for one camera set.

    ``pose`` [3] (x, y, yaw) ``T_body2map`` in the map ENU frame, yaw wrapped to (-pi, pi];
    ``cov_map`` [3, 3] symmetric, map axes; ``converged`` False also when anything is non-finite;
    ``quality`` floats (``cost``, ``num_points``, ``iterations``); ``result`` the full
    :class:`LocalizationResult` (with diagnostics when asked for) and the tensors it was run on;
    ``cov_inlier_map`` [3, 3] map axes or None: where the uncertainty model is a mixture (an outlier term),
    the covariance of its inlier component (weight ``quality["inlier_prob"]``; ``cov_map`` is the mixture's);
    ``timing_ms`` wall time of the call's stages: ``patch`` (cutting the satellite patch, 0 when reused) and
    ``model`` (everything else: input tensors, PureACL, the uncertainty model).
    """

    pose: np.ndarray
    cov_map: np.ndarray
    converged: bool
    quality: dict[str, float] = field(default_factory=dict)
    result: LocalizationResult | None = None
    inputs: dict[str, Any] | None = None
    cov_inlier_map: np.ndarray | None = None
    timing_ms: dict[str, float] = field(default_factory=dict)


class TileMap(Protocol):
    def patch(self, lat: float, lon: float, size_px: int, mpp: float, origin: GeoOrigin | None = None
              ) -> tuple[np.ndarray, OrthoCamera]:
        """North-up uint8 [S, S, 3] patch centred on (lat, lon) and its OrthoCamera in ``origin``'s ENU."""


class SatellitePatches:
    """Satellite patches of ``size_px`` at ``mpp`` around ENU points of one map origin, cached.

    ``step`` > 0 snaps centres to a grid of that many metres (more cache hits, same geometry:
    the OrthoCamera says where the patch lies). ``capacity`` patches are kept (least recently used
    dropped). Off the map, :class:`pureacl.data.tiles.MapCoverageError` propagates.
    """

    def __init__(self, tiles: TileMap, origin: GeoOrigin, size_px: int, mpp: float, step: float = 0.0,
                 capacity: int = 64):
        self.tiles, self.origin, self.size_px, self.mpp, self.step = tiles, origin, int(size_px), float(mpp), step
        self._cut = functools.lru_cache(maxsize=capacity)(self._cut_uncached)

    def patch(self, e: float, n: float) -> tuple[np.ndarray, OrthoCamera]:
        """uint8 [S, S, 3] patch and its OrthoCamera (ENU of ``origin``) around (e, n) metres."""
        if self.step > 0:
            e, n = round(e / self.step) * self.step, round(n / self.step) * self.step
        return self._cut(round(float(e), 3), round(float(n), 3))

    def _cut_uncached(self, e: float, n: float) -> tuple[np.ndarray, OrthoCamera]:
        lat, lon, _ = self.origin.from_enu(e, n)
        return self.tiles.patch(float(lat), float(lon), self.size_px, self.mpp, origin=self.origin)


class FixedPatch:
    """One known satellite patch (a dataset sample's: ``sat_image`` [3, S, S] in [0, 1] and its OrthoCamera),
    given for every prior: the patch source of ``pureacl localize``, whose loader already cut it around
    the sample's prior with the one resampler (:func:`pureacl.data.sample.resample_rgb`)."""

    def __init__(self, sat_image: torch.Tensor, sat_camera: OrthoCamera):
        self.image = _uint8_hwc(sat_image)
        self.camera = sat_camera

    def patch(self, e: float, n: float) -> tuple[np.ndarray, OrthoCamera]:
        return self.image, self.camera


def rig_from_sample(sample: Mapping[str, Any]) -> CameraRig:
    """The :class:`CameraRig` of a dataset sample (``cameras`` [N], ``T_cam2body`` [N], ``camera_names``)."""
    names = list(sample["camera_names"])
    K, size = sample["cameras"].K(), sample["cameras"].size
    T = sample["T_cam2body"].matrix()
    return CameraRig(names, {n: K[i].double().numpy() for i, n in enumerate(names)},
                     {n: (int(size[i, 0]), int(size[i, 1])) for i, n in enumerate(names)},
                     {n: T[i].double().numpy() for i, n in enumerate(names)})


def images_from_sample(sample: Mapping[str, Any]) -> dict[str, np.ndarray]:
    """A sample's ``images`` [N, 3, H, W] in [0, 1] as camera name -> uint8 RGB [H, W, 3]."""
    return {n: _uint8_hwc(sample["images"][i]) for i, n in enumerate(sample["camera_names"])}


def _uint8_hwc(image: torch.Tensor) -> np.ndarray:
    """[3, H, W] float in [0, 1] -> uint8 [H, W, 3] (the inverse of the loaders' ``rgb_to_tensor``)."""
    return (image.detach().float().clamp(0, 1) * 255).round().to(torch.uint8).permute(1, 2, 0).numpy()


class FrameLocalizer:
    """PureACL on one camera set, from a prior pose, against a satellite patch cut around it."""

    def __init__(self, model: PureACL, rig: CameraRig, patches: SatellitePatches | FixedPatch, device: str = "cpu",
                 sat_reuse_m: float = 0.0):
        """``sat_reuse_m`` > 0 with a prior-free satellite branch (:attr:`PureACL.prior_free_satellite`): the
        satellite patch and its features are computed once and reused for every prior within that many
        metres of the patch centre (the U-Net's satellite pass then runs once per that stretch of road)."""
        self.device = torch.device(device)
        self.model, self.rig, self.patches = model.eval().to(self.device), rig, patches
        self.cameras = rig.cameras().to(self.device)
        self.T_cam2body = rig.extrinsics().to(self.device)
        self.sat_reuse_m = float(sat_reuse_m) if model.prior_free_satellite else 0.0
        self._sat: tuple[float, float, torch.Tensor, OrthoCamera, list] | None = None   # centre, patch, levels
        self.sat_passes = 0    # satellite U-Net passes (the rest reused a patch)

    @classmethod
    def from_checkpoint(cls, checkpoint: str | Path | None, rig: CameraRig, tiles: TileMap, origin: GeoOrigin,
                        sat_size: int | None = None, sat_mpp: float | None = None, device: str = "cpu",
                        patch_step: float = 0.0, sat_reuse_m: float = 0.0) -> FrameLocalizer:
        """The checkpoint (None: the shipped weights for the rig's camera count) with patches cut
        at its training resolution unless ``sat_size``/``sat_mpp`` say otherwise."""
        kind = rig_for(len(rig.names))
        size, mpp = patch_for(checkpoint, kind, sat_size, sat_mpp)
        return cls(load_model(checkpoint, rig=kind), rig, SatellitePatches(tiles, origin, size, mpp, patch_step),
                   device, sat_reuse_m)

    def image_tensor(self, images: Mapping[str, np.ndarray]) -> tuple[torch.Tensor, Camera]:
        """Images [N, 3, H, W] float in [0, 1] in rig order, and their Camera [N].

        Each image must have its camera's calibrated size. Cameras of different sizes are each
        resized to the model's input size here (the model resizes equal-sized sets itself).

        Raises:
            KeyError: a rig camera is missing; ValueError: an image is not uint8 [H, W, 3] at its
            camera's calibrated size.
        """
        out = []
        for n in self.rig.names:
            if n not in images:
                raise KeyError(f"no image for camera {n!r}; the rig has {self.rig.names}")
            im = np.asarray(images[n])
            w, h = self.rig.size[n]
            if im.dtype != np.uint8 or im.ndim != 3 or im.shape[2] != 3 or im.shape[:2] != (h, w):
                raise ValueError(f"camera {n!r}: expected uint8 [{h}, {w}, 3] (its calibration), got "
                                 f"{im.dtype} {list(im.shape)}")
            out.append(torch.from_numpy(np.ascontiguousarray(im)).permute(2, 0, 1).to(self.device).float() / 255)
        if len({tuple(t.shape) for t in out}) == 1:
            return torch.stack(out), self.cameras
        size = self.model.image_size
        if size is None:
            raise ValueError("cameras of different sizes need a checkpoint that records its input size")
        return torch.cat([resize_images(t[None], size) for t in out]), self.cameras.resize(*size)

    @torch.inference_mode()
    def localize(self, images: Mapping[str, np.ndarray], T_init: np.ndarray, diagnostics: bool = False,
                 prior_cov: np.ndarray | None = None) -> FrameFix:
        """Localize one camera set from the prior ``T_init`` [3] (x, y, yaw) in map ENU.

        ``prior_cov`` [3, 3] (map axes), where the prior comes with one (fusion's prediction): a prior certain
        enough gets the checkpoint's tracking uncertainty model, where it has one
        (:meth:`pureacl.model.PureACL.tracking_applies`; ``quality["tracking_uncertainty"]`` says which).

        Raises:
            pureacl.data.tiles.MapCoverageError: the satellite map does not cover the patch.
        """
        t0 = time.perf_counter()
        T_init = np.asarray(T_init, dtype=np.float64).reshape(3)
        ims, cams = self.image_tensor(images)
        T0 = Pose2(torch.as_tensor(T_init, dtype=torch.float32).to(self.device))
        t_patch = time.perf_counter()
        sat_t, sat_cam, levels = self._satellite(float(T_init[0]), float(T_init[1]), T0)
        t_patch = time.perf_counter() - t_patch
        res = localize(self.model, ims, cams, self.T_cam2body, sat_t, sat_cam, T0, diagnostics=diagnostics,
                       sat_levels=levels, tracking=self.model.tracking_applies(prior_cov))
        pose = res.pose.data[0].detach().double().cpu().numpy()
        cov = res.cov_map[0].detach().double().cpu().numpy()
        q = {k: float(v[0]) for k, v in res.quality.items() if v[0].numel() == 1}
        finite = bool(np.isfinite(pose).all() and np.isfinite(cov).all()
                      and all(math.isfinite(v) for v in q.values()))
        converged = bool(q.pop("converged", 1.0)) and finite
        if np.isfinite(pose[2]):
            pose[2] = math.remainder(pose[2], 2 * math.pi)
        inputs = {"images": ims, "sat_image": sat_t, "sat_camera": sat_cam} if diagnostics else None
        c_in = res.quality.get("cov_inlier")
        c_in = None if c_in is None else c_in[0].detach().double().cpu().numpy()
        t_all = time.perf_counter() - t0
        return FrameFix(pose, 0.5 * (cov + cov.T), converged, q, res if diagnostics else None, inputs,
                        None if c_in is None else 0.5 * (c_in + c_in.T),
                        {"patch": 1e3 * t_patch, "model": 1e3 * (t_all - t_patch)})

    def _satellite(self, e: float, n: float, T0: Pose2) -> tuple[torch.Tensor, OrthoCamera, list | None]:
        """The patch [3, S, S], its OrthoCamera and, when reused (``sat_reuse_m``), its feature levels."""
        c = self._sat
        if c is not None and math.hypot(e - c[0], n - c[1]) <= self.sat_reuse_m:
            return c[2], c[3], c[4]
        sat, sat_cam = self.patches.patch(e, n)
        sat_t = torch.from_numpy(np.ascontiguousarray(sat)).permute(2, 0, 1).float().div(255).to(self.device)
        sat_cam = sat_cam.to(self.device, torch.float32)
        self.sat_passes += 1
        if self.sat_reuse_m <= 0:
            return sat_t, sat_cam, None
        levels = self.model.satellite_levels(sat_t[None], OrthoCamera(sat_cam.data[None]), Pose2(T0.data[None]))
        self._sat = (e, n, sat_t, sat_cam, levels)
        return sat_t, sat_cam, levels
