"""Multi-camera fusion of keypoint features and ground confidences.

Every camera's keypoints (ground points in the body frame) are projected into every camera.
Per level, where a point is visible in several cameras, ``max`` fusion takes feature and
weights from the camera with the highest ``V*O`` there; ``mean`` fusion (ablation) averages
over the cameras that see it.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
import torch.nn.functional as F

from ..geometry import Camera, Pose3
from .backbone import LevelOutput
from .keypoints import Keypoints, sample_maps, to_level_pixels


@dataclass
class GroundPoints:
    """Fused keypoints of one level: ``f [B, P, D]`` unit features, ``V``, ``O`` ``[B, P]``
    ground confidences, ``camera [B, P]`` the camera that supplied them (-1 for mean)."""

    f: torch.Tensor
    V: torch.Tensor
    O: torch.Tensor
    camera: torch.Tensor


def project_into_cameras(p3D_body: torch.Tensor, cameras: Camera, T_cam2body: Pose3
                         ) -> tuple[torch.Tensor, torch.Tensor]:
    """Pixels of ``p3D_body [B, P, 3]`` in each of the ``[B, N]`` cameras -> ``[B, N, P, 2]``, visible ``[B, N, P]``."""
    T_body2cam = T_cam2body.inv()
    p3D_cam = p3D_body.unsqueeze(1) @ T_body2cam.R.transpose(-1, -2) + T_body2cam.t.unsqueeze(-2)
    return cameras.project(p3D_cam)


def fuse_levels(levels: list[LevelOutput], kp: Keypoints, cameras: Camera, T_cam2body: Pose3,
                in_size: tuple[int, int], mode: str = "max") -> tuple[torch.Tensor, torch.Tensor, list[GroundPoints]]:
    """Fuse the keypoints of all N cameras of each sample.

    Args:
        levels: ground SAFCE outputs with leading dim ``B * N``; kp: keypoints ``[B * N, K]``;
        cameras, T_cam2body: ``[B, N]`` at the input size (H, W).
    Returns:
        ``p3D_body [B, P, 3]``, ``valid [B, P]`` (P = N * K) and one :class:`GroundPoints` per level.
    """
    B, N = cameras.data.shape[:2]
    K = kp.valid.shape[-1]
    P = N * K
    p3D = kp.p3D_body.reshape(B, P, 3)
    valid = kp.valid.reshape(B, P)
    p2D, vis = project_into_cameras(p3D, cameras, T_cam2body)
    cam_ids = torch.arange(N, device=p3D.device)
    own = cam_ids[:, None] == cam_ids.repeat_interleave(K)[None]  # [N, P]: point p comes from camera n
    own_p2D = kp.p2D.reshape(B, 1, P, 2).expand(B, N, P, 2)
    p2D = torch.where(own[None, :, :, None], own_p2D, p2D)  # exact pixels in the source camera
    vis = vis | own[None]
    out = []
    for lvl in levels:
        h, w = lvl.feat.shape[-2:]
        pix = to_level_pixels(p2D, in_size, (h, w)).reshape(B * N, P, 2)
        # features and confidences sampled apart: the features keep their memory layout (no concatenation)
        conf = torch.stack([lvl.V * lvl.O, lvl.V, lvl.O], 1)
        out.append(_fuse(sample_maps(lvl.feat, pix).view(B, N, P, -1), sample_maps(conf, pix).view(B, N, P, 3),
                         vis, mode))
    return p3D, valid, out


def _fuse(s_f: torch.Tensor, s_c: torch.Tensor, vis: torch.Tensor, mode: str) -> GroundPoints:
    """Feature samples ``s_f [B, N, P, D]``, confidence samples ``s_c [B, N, P, 3]`` (V*O, V, O), ``vis [B, N, P]``."""
    if mode == "max":
        if s_f.shape[1] == 1:   # one camera: it supplies every point (the argmax over one camera)
            g_f, g_c = s_f[:, 0], s_c[:, 0]
            cam = torch.zeros(g_f.shape[:2], dtype=torch.long, device=g_f.device)
        else:
            score = torch.where(vis, s_c[..., 0], torch.full_like(s_c[..., 0], -1.0))
            cam = score.argmax(1)  # [B, P]
            idx = cam[:, None, :, None]
            g_f = s_f.gather(1, idx.expand(-1, 1, -1, s_f.shape[-1])).squeeze(1)
            g_c = s_c.gather(1, idx.expand(-1, 1, -1, 3)).squeeze(1)
    elif mode == "mean":
        m = vis.to(s_f.dtype).unsqueeze(-1)
        n = m.sum(1).clamp(min=1)
        g_f, g_c = (s_f * m).sum(1) / n, (s_c * m).sum(1) / n
        cam = torch.full(g_f.shape[:2], -1, dtype=torch.long, device=g_f.device)
    else:
        raise ValueError(f"unknown fusion mode {mode!r} (max, mean)")
    # contiguous first: the samples are a transposed view, over which the norm's reduction is ~5x slower
    return GroundPoints(F.normalize(g_f.contiguous(), dim=-1), g_c[..., 1], g_c[..., 2], cam)
