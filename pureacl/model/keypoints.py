"""VOKD: view-consistent on-ground keypoints, plus the 'uniform' and 'random' ablations.

Keypoints are taken on the finest level from the merged confidence ``C``, only below the
principal-point row and on the ground, at most one per ``patch_size`` x ``patch_size`` input
pixels, top-K per camera, and lifted onto the ground plane into the body frame.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch
import torch.nn.functional as F

from ..geometry import Camera, Pose3, lift_to_ground
from .embedding import pixel_grid

GOLDEN = (math.sqrt(5) - 1) / 2
EPS = 1e-6


@dataclass
class Keypoints:
    """Per camera image M (= B * N): ``p2D [M, K, 2]`` input pixels, ``p3D_body [M, K, 3]``,
    ``valid [M, K]``, ``score [M, K]`` (merged confidence C, -inf where invalid)."""

    p2D: torch.Tensor
    p3D_body: torch.Tensor
    valid: torch.Tensor
    score: torch.Tensor


def sample_maps(maps: torch.Tensor, p2D: torch.Tensor, padding: str = "border") -> torch.Tensor:
    """Bilinear samples of ``maps [M, C, h, w]`` at ``p2D [M, P, 2]`` (pixels of that map) -> ``[M, P, C]``.

    Outside the map, border values are repeated (``padding='border'``) or fade to 0 within one
    pixel (``'zeros'``).
    """
    h, w = maps.shape[-2:]
    scale = p2D.new_tensor([2.0 / max(w - 1, 1), 2.0 / max(h - 1, 1)])
    grid = (p2D * scale - 1).unsqueeze(2)
    out = F.grid_sample(maps, grid, mode="bilinear", padding_mode=padding, align_corners=True)
    return out.squeeze(-1).transpose(1, 2)


def to_level_pixels(p2D: torch.Tensor, in_size: tuple[int, int], level_size: tuple[int, int]) -> torch.Tensor:
    """Input-image pixels -> pixels of a level of size (h, w): ``(c + 0.5) * s - 0.5``."""
    s = p2D.new_tensor([level_size[1] / in_size[1], level_size[0] / in_size[0]])
    return (p2D + 0.5) * s - 0.5


def merged_confidence(V: list[torch.Tensor], O: list[torch.Tensor]) -> torch.Tensor:
    """Sum over levels of the min-max normalised ``V*O``, at the finest (last) level.

    Args:
        V, O: per level ``[M, h_l, w_l]``, coarse to fine.
    Returns:
        ``C [M, h, w]`` in [0, L].
    """
    size = V[-1].shape[-2:]
    C = 0
    for v, o in zip(V, O):
        x = (v * o).flatten(1)
        lo, hi = x.min(1, keepdim=True)[0], x.max(1, keepdim=True)[0]
        x = ((x - lo) / (hi - lo).clamp(min=EPS)).view_as(v).unsqueeze(1)
        C = C + F.interpolate(x, size=size, mode="bilinear", align_corners=False).squeeze(1)
    return C


def candidate_mask(cameras: Camera, T_cam2body: Pose3, in_size: tuple[int, int], level_size: tuple[int, int],
                   max_distance: float) -> torch.Tensor:
    """``[M, h, w]`` pixels of a level below the principal-point row whose ray meets the ground."""
    h, w = level_size
    p2D = to_level_pixels(pixel_grid(w, h, cameras.data.dtype, cameras.data.device), level_size, in_size)
    p2D = p2D.expand(cameras.data.shape[0], *p2D.shape)
    p3D, valid = lift_to_ground(cameras, T_cam2body, p2D)
    below = p2D[..., 1] > cameras.c[:, None, 1]
    near = p3D[..., :2].norm(dim=-1) <= max_distance
    return (valid & below & near).view(-1, h, w)


def _scores(C: torch.Tensor, mask: torch.Tensor, cells: int, mode: str, generator) -> torch.Tensor:
    if mode == "vokd":
        s = C
    elif mode == "random":
        s = torch.rand(C.shape, generator=generator, dtype=C.dtype, device=C.device)
    elif mode == "uniform":  # patch centres, patches ranked by a golden-ratio sequence
        h, w = C.shape[-2:]
        v, u = torch.meshgrid(torch.arange(h, device=C.device), torch.arange(w, device=C.device), indexing="ij")
        pid = (v // cells) * math.ceil(w / cells) + u // cells
        centre = ((u % cells) - (cells - 1) / 2) ** 2 + ((v % cells) - (cells - 1) / 2) ** 2
        s = (torch.remainder(pid * GOLDEN, 1.0) * 1e3 - centre).to(C.dtype).expand_as(C)
    else:
        raise ValueError(f"unknown keypoint mode {mode!r} (vokd, uniform, random)")
    return torch.where(mask, s, torch.full_like(s, -math.inf))


def detect_keypoints(C: torch.Tensor, mask: torch.Tensor, cameras: Camera, T_cam2body: Pose3,
                     in_size: tuple[int, int], num: int, patch_size: int, mode: str = "vokd",
                     generator: torch.Generator | None = None) -> Keypoints:
    """Top-``num`` keypoints per camera image, at most one per patch.

    Args:
        C: ``[M, h, w]`` merged confidence at the finest level; mask: ``[M, h, w]`` candidates.
        cameras, T_cam2body: ``[M]`` at the input image size ``in_size`` (H, W).
    """
    M, h, w = C.shape
    cells = max(1, round(patch_size * w / in_size[1]))
    score = _scores(C, mask, cells, mode, generator)
    ph, pw = math.ceil(h / cells) * cells - h, math.ceil(w / cells) * cells - w
    score = F.pad(score, (0, pw, 0, ph), value=-math.inf)
    pooled, idx = F.max_pool2d(score.unsqueeze(1), cells, cells, return_indices=True)
    pooled, idx = pooled.flatten(1), idx.flatten(1)
    k = min(num, pooled.shape[1])
    top, sel = pooled.topk(k, dim=1)
    flat = idx.gather(1, sel)
    wp = w + pw
    p_level = torch.stack([flat % wp, flat // wp], -1).to(C.dtype)
    p2D = to_level_pixels(p_level, (h, w), in_size)
    p3D, lifted = lift_to_ground(cameras, T_cam2body, p2D)
    valid = torch.isfinite(top) & lifted
    C_kp = C.flatten(1).gather(1, ((flat // wp) * w + (flat % wp)).clamp(max=h * w - 1))
    return Keypoints(p2D, p3D, valid, torch.where(valid, C_kp, torch.full_like(C_kp, -math.inf)))
