"""Pose errors decomposed as the cross-view papers report them."""

from __future__ import annotations

import torch

from .conventions import wrap_angle
from .pose2 import Pose2


def pose_errors(T_est: Pose2, T_gt: Pose2) -> dict[str, torch.Tensor]:
    """Signed errors of estimates in the ground-truth vehicle frame.

    Args:
        T_est, T_gt: [...] ``T_body2map`` poses.
    Returns:
        dict of [...] tensors: ``longitudinal`` (m, forward +), ``lateral`` (m, right +, the
        FRD body y), ``yaw`` (rad, wrapped ``yaw_est - yaw_gt``) and ``translation`` (m).
    """
    d_map = T_est.t - T_gt.t
    c, s = torch.cos(T_gt.yaw), torch.sin(T_gt.yaw)
    forward = c * d_map[..., 0] + s * d_map[..., 1]
    left = -s * d_map[..., 0] + c * d_map[..., 1]
    return {
        "longitudinal": forward,
        "lateral": -left,
        "yaw": wrap_angle(T_est.yaw - T_gt.yaw),
        "translation": d_map.norm(dim=-1),
    }


def perturb_pose(T_gt: Pose2, lateral: torch.Tensor, longitudinal: torch.Tensor,
                 yaw: torch.Tensor) -> Pose2:
    """Pose offset from ``T_gt`` by (lateral right +, longitudinal forward +) metres in the
    ground-truth vehicle frame and ``yaw`` radians: the inverse of :func:`pose_errors`."""
    c, s = torch.cos(T_gt.yaw), torch.sin(T_gt.yaw)
    left = -lateral
    dx = c * longitudinal - s * left
    dy = s * longitudinal + c * left
    return Pose2(torch.stack([T_gt.data[..., 0] + dx, T_gt.data[..., 1] + dy,
                              wrap_angle(T_gt.yaw + yaw)], -1))
