"""Spatial embedding: 3 channels concatenated to the RGB input of SAFCE.

Ground camera pixel (ray ``r`` in the FRD body frame):
    0. heading cosine ``r_x / |r_xy|`` (1 = looking forward, -1 = backward);
    1. on-ground distance ``|p_xy| / max_distance`` where the ray meets the ground, else
       ``no_ground_value``;
    2. the down component ``r_z`` of the unit ray (positive below the horizon).

Satellite pixel (map point ``m``), relative to the **initial** pose ``T_init``, never the
true one: ``d = T_init^-1 m`` in the planar body frame, then
    0. ``d_x / |d|``; 1. ``|d| / max_distance``; 2. the constant ``sat_height`` (-1 by
    default, the minimum of the ground channel: a view from straight above sees no ray
    component that ground pixels have).
"""

from __future__ import annotations

import torch

from ..geometry import Camera, OrthoCamera, Pose2, Pose3, lift_to_ground, pixel_rays_body
from . import lm_fast
from .backbone import cat_inputs

EPS = 1e-6


def pixel_grid(width: int, height: int, dtype=torch.float32, device=None) -> torch.Tensor:
    """``[H*W, 2]`` pixel centres (u, v), row-major."""
    v, u = torch.meshgrid(torch.arange(height, dtype=dtype, device=device),
                          torch.arange(width, dtype=dtype, device=device), indexing="ij")
    return torch.stack([u.reshape(-1), v.reshape(-1)], -1)


def ground_embedding(cameras: Camera, T_cam2body: Pose3, height: int, width: int,
                     max_distance: float = 200.0, no_ground_value: float = 0.0) -> torch.Tensor:
    """Embedding of ground images.

    Args:
        cameras: [...] cameras at the image size; T_cam2body: [...] extrinsics.
    Returns:
        [..., 3, H, W] embedding.
    """
    dtype = cameras.data.dtype
    p2D = pixel_grid(width, height, dtype, cameras.data.device)
    p2D = p2D.expand(*cameras.data.shape[:-1], *p2D.shape)
    rays = pixel_rays_body(cameras, T_cam2body, p2D)  # [..., HW, 3]
    heading = rays[..., 0] / rays[..., :2].norm(dim=-1).clamp(min=EPS)
    p3D, valid = lift_to_ground(cameras, T_cam2body, p2D)
    dist = torch.where(valid, p3D[..., :2].norm(dim=-1) / max_distance,
                       torch.full_like(heading, no_ground_value))
    emb = torch.stack([heading, dist, rays[..., 2]], -2)  # [..., 3, HW]
    return emb.reshape(*emb.shape[:-1], height, width)


def satellite_embedding(sat_camera: OrthoCamera, T_init: Pose2, size: tuple[int, int],
                        max_distance: float = 200.0, sat_height: float = -1.0) -> torch.Tensor:
    """Embedding of satellite patches relative to the initial pose.

    The patch is a north-up grid, so a pixel's offset in the initial body frame is a sum of one term of its
    column and one of its row: computed as that outer sum ([B, W] and [B, H]), not pixel by pixel through
    :meth:`OrthoCamera.image2world` (the same values to float rounding, a third of the time at 256 px).

    Args:
        sat_camera: [B] satellite cameras; T_init: [B] initial ``T_body2map``; size: (H, W).
    Returns:
        [B, 3, H, W] embedding.
    """
    h, w = size
    lead = sat_camera.data.shape[:-1]
    east, north, cos, sin = _satellite_axes(sat_camera, T_init, size)
    dx = (cos * east)[:, None, :] + (sin * north)[:, :, None]                   # [B, H, W] body x (forward)
    dy = (-sin * east)[:, None, :] + (cos * north)[:, :, None]                  # body y
    dist = torch.sqrt(dx * dx + dy * dy)
    heading = dx / dist.clamp(min=EPS)
    emb = torch.stack([heading, dist / max_distance, torch.full_like(dist, sat_height)], 1)
    return emb.reshape(*lead, 3, h, w)


def _satellite_axes(sat_camera: OrthoCamera, T_init: Pose2, size: tuple[int, int]
                    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
    """The outer sum's terms of :func:`satellite_embedding`: ``east [B, W]`` (map E - t_E per column),
    ``north [B, H]`` (map N - t_N per row) and the prior's ``cos``, ``sin`` ``[B, 1]``."""
    h, w = size
    cam, T = sat_camera.data, T_init.data.to(sat_camera.data.dtype)
    cam, T = cam.reshape(-1, cam.shape[-1]), T.reshape(-1, 3)
    sc = OrthoCamera(cam)
    u = torch.arange(w, dtype=cam.dtype, device=cam.device)
    v = torch.arange(h, dtype=cam.dtype, device=cam.device)
    east = sc.origin[:, :1] + (u - sc.c[:, :1]) * sc.mpp[:, None] - T[:, :1]
    north = sc.origin[:, 1:] - (v - sc.c[:, 1:]) * sc.mpp[:, None] - T[:, 1:2]
    return east, north, T[:, 2:].cos(), T[:, 2:].sin()


def satellite_input(sat_image: torch.Tensor, sat_camera: OrthoCamera, T_init: Pose2, max_distance: float = 200.0,
                    sat_height: float = -1.0) -> torch.Tensor:
    """``[B, 6, H, W]``: the patch ``sat_image [B, 3, H, W]`` and its :func:`satellite_embedding`, the satellite
    U-Net's input. Where the U-Net's fused inference path runs (no gradients, a CPU, the kernels built) it is
    computed in one pass into channels-last memory (``csrc/unet_kernels.cpp``), equal to float rounding."""
    size = tuple(sat_image.shape[-2:])
    kernels = lm_fast.kernels_for_maps(sat_image, "auto") if sat_image.dim() == 4 else None
    if kernels is not None:
        east, north, cos, sin = _satellite_axes(sat_camera, T_init, size)
        return kernels.satellite_input(sat_image, east, north, torch.cat([cos, sin], -1), float(max_distance),
                                       float(sat_height), EPS)
    return cat_inputs([sat_image, satellite_embedding(sat_camera, T_init, size, max_distance, sat_height)])
