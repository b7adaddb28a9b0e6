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
    cam, T = sat_camera.data, T_init.data.to(sat_camera.data.dtype)
    lead = cam.shape[:-1]
    cam, T = cam.reshape(-1, cam.shape[-1]), T.reshape(-1, 3)
    sc = OrthoCamera(cam)
    u = torch.arange(w, dtype=cam.dtype, device=cam.device)
    v = torch.arange(h, dtype=cam.dtype, device=cam.device)
    east = sc.origin[:, :1] + (u - sc.c[:, :1]) * sc.mpp[:, None] - T[:, :1]     # [B, W] map E - t_E
    north = sc.origin[:, 1:] - (v - sc.c[:, 1:]) * sc.mpp[:, None] - T[:, 1:2]   # [B, H] map N - t_N
    cos, sin = T[:, 2:].cos(), T[:, 2:].sin()
    dx = (cos * east)[:, None, :] + (sin * north)[:, :, None]                   # [B, H, W] body x (forward)
    dy = (-sin * east)[:, None, :] + (cos * north)[:, :, None]                  # body y
    dist = torch.sqrt(dx * dx + dy * dy)
    heading = dx / dist.clamp(min=EPS)
    emb = torch.stack([heading, dist / max_distance, torch.full_like(dist, sat_height)], 1)
    return emb.reshape(*lead, 3, h, w)
