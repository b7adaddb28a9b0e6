"""The cross-view sample shared by every loader, its batching, and the initial-pose noise.

A sample is a dict (see ``docs/CONTRACTS.md``): ground ``images [N,3,H,W]``, ``cameras``
(:class:`Camera` [N]), ``T_cam2body`` (:class:`Pose3` [N]), ``sat_image [3,S,S]``,
``sat_camera`` (:class:`OrthoCamera` []), ``T_init`` / ``T_gt`` (:class:`Pose2` [], both
``T_body2map`` in the sample's local ENU frame), ``camera_names`` and ``meta``.

The local ENU frame of a sample is anchored at the **initial** position, so ``T_init`` has
zero translation, the satellite patch is centred on it, and ``meta['lat'/'lon']`` are the
initial (not the true) geodetic position. Offsets are (lateral, longitudinal, yaw) fractions
in [-1, 1] of the configured ranges, applied in the ground-truth vehicle frame with
:func:`pureacl.geometry.perturb_pose`.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
import torch

from pureacl.geometry import Camera, GeoOrigin, OrthoCamera, Pose2, Pose3, perturb_pose

SAMPLE_DTYPE = torch.float32


class SatelliteCoverageError(ValueError):
    """The satellite patch for the largest configured offset does not fit inside the source imagery."""


@dataclass(frozen=True)
class OffsetRanges:
    """Half-widths of the uniform initial-pose noise: metres, metres, degrees."""

    lateral: float = 5.0
    longitudinal: float = 5.0
    yaw_deg: float = 15.0

    @classmethod
    def from_conf(cls, conf: Mapping) -> OffsetRanges:
        return cls(float(conf["lateral"]), float(conf["longitudinal"]), float(conf["yaw_deg"]))

    @property
    def max_radius(self) -> float:
        """Largest possible position offset (m)."""
        return math.hypot(self.lateral, self.longitudinal)


DEFAULT_RANGES = OffsetRanges()


def sample_offsets(n: int, seed: int | None = None, index: int | None = None) -> np.ndarray:
    """Offset triples uniform in [-1, 1]^3 (lateral, longitudinal, yaw).

    Args:
        n: number of triples.
        seed: None draws fresh entropy; an int makes the draw reproducible.
        index: with a seed, derive an independent stream per sample index.
    Returns:
        [n, 3] float64 array.
    """
    key = None if seed is None else ([seed] if index is None else [seed, index])
    return np.random.default_rng(key).uniform(-1.0, 1.0, size=(n, 3))


def initial_pose(T_gt: Pose2, offsets, ranges: OffsetRanges = DEFAULT_RANGES) -> Pose2:
    """Initial pose offset from the truth in the ground-truth vehicle frame.

    Args:
        T_gt: [...] ground-truth ``T_body2map``.
        offsets: [..., 3] (lateral right +, longitudinal forward +, yaw CCW +) fractions in [-1, 1].
        ranges: the half-widths the fractions scale.
    Returns:
        [...] initial poses.
    """
    o = torch.as_tensor(offsets, dtype=T_gt.dtype)
    if (o.abs() > 1.0 + 1e-9).any():
        raise ValueError(f"offsets must lie in [-1, 1], got {o.tolist()}")
    return perturb_pose(T_gt, o[..., 0] * ranges.lateral, o[..., 1] * ranges.longitudinal,
                        o[..., 2] * math.radians(ranges.yaw_deg))


def local_frame(lat: float, lon: float, alt: float, yaw_gt: float, offsets,
                ranges: OffsetRanges) -> tuple[GeoOrigin, Pose2, Pose2]:
    """Anchor a sample's local ENU frame at the initial position.

    Args:
        lat, lon, alt: true geodetic position; yaw_gt: true ENU yaw (rad).
        offsets: [3] offset fractions.
    Returns:
        origin (the initial position), ``T_init`` (zero translation) and ``T_gt`` in that frame.
    """
    T_gt0 = Pose2(torch.tensor([0.0, 0.0, yaw_gt], dtype=torch.float64))
    T_init0 = initial_pose(T_gt0, offsets, ranges)
    lat_i, lon_i, _ = GeoOrigin(lat, lon, alt).from_enu(float(T_init0.t[0]), float(T_init0.t[1]))
    origin = GeoOrigin(float(lat_i), float(lon_i), alt)
    e, n, _ = origin.to_enu(lat, lon, alt)
    T_gt = Pose2(torch.tensor([e, n, yaw_gt], dtype=torch.float64))
    T_init = Pose2(torch.tensor([0.0, 0.0, float(T_init0.yaw)], dtype=torch.float64))
    return origin, T_init, T_gt


def check_patch_fits(tile_camera: OrthoCamera, p_gt_map: torch.Tensor, patch_size: int, patch_mpp: float,
                     ranges: OffsetRanges, where: str = "") -> None:
    """Raise :class:`SatelliteCoverageError` unless a patch centred anywhere within the largest
    offset of the true position lies wholly inside the tile.

    Args:
        tile_camera: [] camera of the source tile; p_gt_map: [2] true position in its map frame.
    """
    half = patch_size * patch_mpp / 2 + ranges.max_radius
    corners = p_gt_map.double() + torch.tensor([[-half, -half], [half, half], [-half, half], [half, -half]],
                                               dtype=torch.float64)
    uv = tile_camera.to(torch.float64).world2image(corners)
    w, h = tile_camera.size.double().tolist()
    if (uv < -0.5).any() or (uv[:, 0] > w - 0.5).any() or (uv[:, 1] > h - 0.5).any():
        raise SatelliteCoverageError(
            f"satellite patch of {patch_size} px at {patch_mpp} m/px plus the largest initial offset "
            f"({ranges.max_radius:.2f} m) needs {2 * half:.1f} m around the true position, but the tile "
            f"{where} ({int(w)}x{int(h)} px at {float(tile_camera.mpp):.4f} m/px) does not cover it; "
            "reduce sat_size/sat_mpp/offset ranges or use larger tiles")


def resample_rgb(src: np.ndarray, map_x: np.ndarray, map_y: np.ndarray, decimation: float) -> np.ndarray:
    """The one satellite resampler (training patches, evaluation, the service's tiles).

    Args:
        src: [H, W, 3] uint8 source image; map_x, map_y: [S, S] source pixel (pixel-centre
            convention) of each output pixel; decimation: source pixels per output pixel.
    Returns:
        [S, S, 3] uint8: a Gaussian low-pass of sigma ``0.5 sqrt(d^2 - 1)`` first when the source is
        decimated by d > 1.2 (against aliasing), then bilinear, the border replicated.
    """
    if decimation > 1.2:
        src = cv2.GaussianBlur(src, (0, 0), sigmaX=0.5 * math.sqrt(decimation**2 - 1))
    return cv2.remap(src, map_x.astype(np.float32), map_y.astype(np.float32), cv2.INTER_LINEAR,
                     borderMode=cv2.BORDER_REPLICATE)


def cut_patch(tile_rgb: np.ndarray, tile_camera: OrthoCamera, patch_size: int,
              patch_mpp: float, centre: tuple[float, float] = (0.0, 0.0)) -> tuple[torch.Tensor, OrthoCamera]:
    """Resample a north-up patch centred on ``centre`` (E, N) of the map frame (default its origin) out of a
    tile.

    Args:
        tile_rgb: [H, W, 3] uint8 tile; tile_camera: [] its camera in the sample's map frame.
        patch_size: S pixels; patch_mpp: metres per pixel of the patch.
    Returns:
        sat_image [3, S, S] float in [0, 1] and its camera (centre pixel images ``centre``).
    """
    patch_cam = OrthoCamera.centred(patch_size, patch_size, patch_mpp, float(centre[0]), float(centre[1]),
                                    dtype=torch.float64)
    tile_cam = tile_camera.to(torch.float64)
    # the map is affine between the two north-up cameras: uv_tile = scale * uv_patch + b
    scale = patch_mpp / float(tile_cam.mpp)
    b = tile_cam.world2image(patch_cam.image2world(torch.zeros(1, 2, dtype=torch.float64)))[0].numpy()
    g = np.arange(patch_size, dtype=np.float64) * scale
    map_x, map_y = np.meshgrid(g + b[0], g + b[1])
    out = resample_rgb(tile_rgb, map_x, map_y, scale)
    img = torch.from_numpy(np.ascontiguousarray(out)).permute(2, 0, 1).to(SAMPLE_DTYPE) / 255.0
    return img, patch_cam.to(SAMPLE_DTYPE)


def rgb_to_tensor(rgb: np.ndarray, size: Sequence[int] | None = None) -> torch.Tensor:
    """[H, W, 3] uint8 RGB -> [3, H', W'] float in [0, 1], optionally resized to (W', H') with
    :func:`resize_images` (the one resize of ground images: loaders and the model share it)."""
    image = torch.from_numpy(np.ascontiguousarray(rgb)).permute(2, 0, 1).to(SAMPLE_DTYPE) / 255.0
    if size is not None and (rgb.shape[1], rgb.shape[0]) != (int(size[0]), int(size[1])):
        image = resize_images(image[None], size)[0]
    return image


def resize_images(images: torch.Tensor, size: Sequence[int]) -> torch.Tensor:
    """Images ``[B, C, H, W]`` resized to ``size`` = (W', H'): antialiased bilinear (an area-like
    filter when shrinking), pixel-centre aligned, so ``Camera.resize`` maps K exactly alike."""
    W, H = int(size[0]), int(size[1])
    if W < 1 or H < 1:
        raise ValueError(f"image size must be positive, got {W}x{H}")
    if tuple(images.shape[-2:]) == (H, W):
        return images
    shrink = H < images.shape[-2] or W < images.shape[-1]
    return torch.nn.functional.interpolate(images, size=(H, W), mode="bilinear", align_corners=False,
                                           antialias=shrink)


def load_rgb(path, size: Sequence[int] | None = None) -> torch.Tensor:
    """Read an image file as RGB float in [0, 1] [3, H, W], optionally resized to (W, H)."""
    return rgb_to_tensor(read_rgb_uint8(path), size)


def read_rgb_uint8(path) -> np.ndarray:
    """Read an image file as an [H, W, 3] RGB uint8 array."""
    bgr = cv2.imread(str(path), cv2.IMREAD_COLOR)
    if bgr is None:
        raise FileNotFoundError(f"cannot read image {path}")
    return cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)


def write_rgb_uint8(path, rgb: np.ndarray) -> None:
    """Write an [H, W, 3] RGB uint8 array as PNG (creating folders)."""
    path = str(path)
    if rgb.dtype != np.uint8 or rgb.ndim != 3 or rgb.shape[2] != 3:
        raise ValueError(f"expected an HxWx3 uint8 image, got {rgb.dtype} {rgb.shape}")
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    if not cv2.imwrite(path, cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR)):
        raise OSError(f"cannot write {path}")


def _stack_values(values: list):
    v0 = values[0]
    if isinstance(v0, torch.Tensor):
        return torch.stack(values)
    if isinstance(v0, Pose2):
        return Pose2(torch.stack([v.data for v in values]))
    if isinstance(v0, Camera):
        return Camera(torch.stack([v.data for v in values]))
    if isinstance(v0, OrthoCamera):
        return OrthoCamera(torch.stack([v.data for v in values]))
    if isinstance(v0, Pose3):
        return Pose3(torch.stack([v.R for v in values]), torch.stack([v.t for v in values]))
    return list(values)


def collate(samples: Sequence[Mapping]) -> dict:
    """Batch sample dicts: tensors and value types gain a leading B; other values become lists.

    Args:
        samples: B dicts with the same keys.
    Returns:
        dict, e.g. ``images [B,N,3,H,W]``, ``cameras`` Camera [B,N], ``T_init`` Pose2 [B],
        ``camera_names`` list[list[str]], ``meta`` list[dict].
    """
    if not samples:
        raise ValueError("collate needs at least one sample")
    keys = samples[0].keys()
    for s in samples[1:]:
        if s.keys() != keys:
            raise ValueError(f"samples have different keys: {sorted(keys)} vs {sorted(s.keys())}")
    return {k: _stack_values([s[k] for s in samples]) for k in keys}
