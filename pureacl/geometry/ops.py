"""Cross-view geometry: lift ground-camera pixels onto the ground, project into the satellite."""

from __future__ import annotations

import torch

from .camera import Camera, OrthoCamera
from .conventions import body_to_plane
from .pose2 import Pose2
from .se3 import Pose3

MIN_RAY_DOWN = 1e-3  # rays flatter than this never meet the ground


def pixel_rays_body(cam: Camera, T_cam2body: Pose3, p2D: torch.Tensor) -> torch.Tensor:
    """Unit viewing rays of pixels in the body frame.

    Args:
        cam: camera [...]; T_cam2body: extrinsics [...]; p2D: [..., N, 2] pixels.
    Returns:
        [..., N, 3] unit rays in the FRD body frame.
    """
    rays_cam = cam.rays(p2D)
    rays_body = rays_cam @ T_cam2body.R.transpose(-1, -2)
    return rays_body / rays_body.norm(dim=-1, keepdim=True)


def lift_to_ground(cam: Camera, T_cam2body: Pose3, p2D: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Intersect pixel rays with the ground plane (body z = 0).

    The camera height is ``-T_cam2body.t[2]``.

    Args:
        cam: camera [...]; T_cam2body: extrinsics [...]; p2D: [..., N, 2] pixels.
    Returns:
        p3D_body [..., N, 3] ground points (z = 0) and valid [..., N] (ray points downwards).
    """
    rays = pixel_rays_body(cam, T_cam2body, p2D)
    origin = T_cam2body.t.unsqueeze(-2)  # [..., 1, 3]
    down = rays[..., 2]
    valid = down > MIN_RAY_DOWN
    depth = -origin[..., 2] / down.clamp(min=MIN_RAY_DOWN)
    p3D = origin + depth.unsqueeze(-1) * rays
    p3D = torch.cat([p3D[..., :2], torch.zeros_like(p3D[..., 2:])], -1)
    return p3D, valid


def project_ground_to_sat(T_body2map: Pose2, p3D_body: torch.Tensor,
                          sat: OrthoCamera) -> torch.Tensor:
    """Satellite pixels of ground points under a pose.

    Args:
        T_body2map: [...] poses; p3D_body: [..., N, 3] (or [..., N, 2] FRD xy) ground points;
        sat: [...] satellite camera.
    Returns:
        [..., N, 2] satellite pixels.
    """
    p2D_map = T_body2map.transform(body_to_plane(p3D_body))
    return sat.world2image(p2D_map)


def J_project_ground_to_sat(T_body2map: Pose2, p3D_body: torch.Tensor,
                            sat: OrthoCamera) -> tuple[torch.Tensor, torch.Tensor]:
    """:func:`project_ground_to_sat` and its analytic Jacobian w.r.t. (x, y, yaw).

    Returns:
        p2D_sat [..., N, 2] and J_p2D_pose [..., N, 2, 3].
    """
    p_plane = body_to_plane(p3D_body)
    p2D_map = T_body2map.transform(p_plane)
    J_map_pose = T_body2map.J_transform(p_plane)  # [..., N, 2, 3]
    J_sat_map = sat.J_world2image().unsqueeze(-3)  # [..., 1, 2, 2]
    return sat.world2image(p2D_map), J_sat_map @ J_map_pose
