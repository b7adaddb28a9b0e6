"""A classical, non-learned cross-view baseline: inverse perspective mapping + NCC search.

For every candidate yaw, the ground images are warped onto the ground plane (IPM, using each
camera's intrinsics, extrinsics and height) straight into the satellite patch's pixel axes,
centred on the vehicle. Masked normalised cross-correlation of that bird's-eye template against
the satellite patch, for every integer pixel shift inside the search window, scores (x, y); the
best (yaw, shift) wins, refined by a finer yaw pass and a parabolic sub-pixel fit.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any, Literal

import torch
import torch.nn.functional as F

from ..config import merge_strict, structured
from ..geometry import Camera, OrthoCamera, Pose2, Pose3
from ..geometry.conventions import plane_to_body, wrap_angle
from .conf import BaselineConf

# keys, types and comments in pureacl.train.conf.BaselineConf
DEFAULT_BASELINE_CONF = structured(BaselineConf)


def to_feature(images: torch.Tensor, kind: Literal["gray", "grad"]) -> torch.Tensor:
    """[..., 3, H, W] RGB in [0, 1] -> [..., 1, H, W] single-channel feature (``kind`` is
    ``BaselineConf.feature``, checked when the conf is merged)."""
    g = (0.299 * images[..., 0, :, :] + 0.587 * images[..., 1, :, :] + 0.114 * images[..., 2, :, :]).unsqueeze(-3)
    if kind == "gray":
        return g
    flat = g.reshape(-1, 1, *g.shape[-2:])
    gx = F.pad(flat[..., :, 1:] - flat[..., :, :-1], (0, 1, 0, 0))
    gy = F.pad(flat[..., 1:, :] - flat[..., :-1, :], (0, 0, 0, 1))
    return (gx.square() + gy.square()).sqrt().reshape(g.shape)


def ipm_templates(feat: torch.Tensor, cameras: Camera, T_cam2body: Pose3, yaws: torch.Tensor, mpp: float,
                  half_px: int, max_distance: float) -> tuple[torch.Tensor, torch.Tensor]:
    """Bird's-eye templates of one frame in satellite pixel axes, one per candidate yaw.

    Args:
        feat: [N, 1, H, W] ground-image features; cameras: Camera [N]; T_cam2body: Pose3 [N].
        yaws: [J] candidate headings (rad, map frame); mpp: satellite metres per pixel.
        half_px: template half size G = 2*half_px + 1 pixels.
    Returns:
        templates [J, G, G] and masks [J, G, G] (1 where some camera sees the ground point).
    """
    G = 2 * half_px + 1
    d = torch.arange(G, dtype=feat.dtype) - half_px
    dv, du = torch.meshgrid(d, d, indexing="ij")
    d_map = torch.stack([du * mpp, -dv * mpp], -1)  # sat u east, v south
    c, s = torch.cos(yaws)[:, None, None], torch.sin(yaws)[:, None, None]
    # planar body (forward, left) = R(yaw)^T d_map
    fwd = c * d_map[..., 0] + s * d_map[..., 1]
    left = -s * d_map[..., 0] + c * d_map[..., 1]
    p_plane = torch.stack([fwd, left], -1).reshape(1, -1, 2)  # [1, J*G*G, 2]
    near = p_plane.norm(dim=-1) <= max_distance
    p_body = plane_to_body(p_plane)
    p_cam = T_cam2body.inv().transform(p_body)  # [N, P, 3]
    p2D, valid = cameras.project(p_cam)
    valid = valid & near
    H, W = feat.shape[-2:]
    grid = torch.stack([(p2D[..., 0] + 0.5) / W * 2 - 1, (p2D[..., 1] + 0.5) / H * 2 - 1], -1)
    vals = F.grid_sample(feat, grid[:, None], mode="bilinear", padding_mode="border", align_corners=False)
    vals = vals[:, 0, 0]  # [N, P]
    w = valid.to(feat.dtype)
    tmpl = (vals * w).sum(0) / w.sum(0).clamp(min=1)
    mask = (w.sum(0) > 0).to(feat.dtype)
    J = yaws.shape[0]
    return tmpl.reshape(J, G, G), mask.reshape(J, G, G)


def masked_ncc(sat: torch.Tensor, tmpl: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """Masked normalised cross-correlation for every valid placement.

    Args:
        sat: [Hs, Ws] search image; tmpl, mask: [J, G, G].
    Returns:
        [J, Hs-G+1, Ws-G+1] NCC in [-1, 1] of the template centred at each placement.
    """
    n = mask.sum((-1, -2)).clamp(min=1)
    t_mean = (tmpl * mask).sum((-1, -2)) / n
    t0 = (tmpl - t_mean[:, None, None]) * mask
    t_norm = t0.square().sum((-1, -2)).sqrt().clamp(min=1e-9)
    x = sat[None, None]
    num = F.conv2d(x, t0[:, None])[0]
    s1 = F.conv2d(x, mask[:, None])[0]
    s2 = F.conv2d(x.square(), mask[:, None])[0]
    var = (s2 - s1.square() / n[:, None, None]).clamp(min=1e-9)
    return num / (t_norm[:, None, None] * var.sqrt())


def _parabola(a: torch.Tensor, b: torch.Tensor, c: torch.Tensor) -> torch.Tensor:
    """Vertex offset in [-0.5, 0.5] of the parabola through (-1, a), (0, b), (1, c)."""
    den = a - 2 * b + c
    off = torch.where(den.abs() > 1e-12, 0.5 * (a - c) / den, torch.zeros_like(den))
    return off.clamp(-0.5, 0.5)


def _search(sat_feat: torch.Tensor, feat: torch.Tensor, cameras: Camera, T_cam2body: Pose3, yaws: torch.Tensor,
            mpp: float, centre_px: torch.Tensor, conf: Mapping[str, Any]):
    """Best (per-yaw scores [J], yaw index, u, v) over shifts of the template around ``centre_px``."""
    half = int(round(conf["template_m"] / mpp))
    R = int(math.ceil(conf["search_m"] / mpp))
    tmpl, mask = ipm_templates(feat, cameras, T_cam2body, yaws, mpp, half, conf["max_distance_m"])
    u0, v0 = int(round(float(centre_px[0]))), int(round(float(centre_px[1])))
    pad = half + R
    padded = F.pad(sat_feat[None, None], (pad, pad, pad, pad), mode="replicate")[0, 0]
    crop = padded[v0 - R - half + pad: v0 + R + half + 1 + pad, u0 - R - half + pad: u0 + R + half + 1 + pad]
    ncc = masked_ncc(crop, tmpl, mask)  # [J, 2R+1, 2R+1]
    cover = mask.mean((-1, -2))
    ncc = torch.where(cover[:, None, None] >= conf["min_coverage"], ncc, torch.full_like(ncc, -2.0))
    best = int(ncc.flatten().argmax())
    j, rem = divmod(best, ncc.shape[1] * ncc.shape[2])
    a, b = divmod(rem, ncc.shape[2])
    du = float(b - R)
    dv = float(a - R)
    if 0 < a < ncc.shape[1] - 1:
        dv += float(_parabola(ncc[j, a - 1, b], ncc[j, a, b], ncc[j, a + 1, b]))
    if 0 < b < ncc.shape[2] - 1:
        du += float(_parabola(ncc[j, a, b - 1], ncc[j, a, b], ncc[j, a, b + 1]))
    return ncc.flatten(1).max(1).values, j, u0 + du, v0 + dv


@torch.no_grad()
def ipm_ncc_localize(images: torch.Tensor, cameras: Camera, T_cam2body: Pose3, sat_image: torch.Tensor,
                     sat_camera: OrthoCamera, T_init: Pose2, conf: Mapping[str, Any] | None = None) -> Pose2:
    """Estimate each sample's pose by IPM + masked NCC over (x, y, yaw) around ``T_init``.

    Args:
        images: [B, N, 3, H, W]; cameras: Camera [B, N]; T_cam2body: Pose3 [B, N];
        sat_image: [B, 3, S, S]; sat_camera: OrthoCamera [B]; T_init: Pose2 [B].
    Returns:
        Pose2 [B] estimates (``T_body2map``).
    """
    conf = merge_strict(DEFAULT_BASELINE_CONF, conf or {})
    out = []
    for b in range(images.shape[0]):
        feat = to_feature(images[b].float(), conf["feature"])
        sat_feat = to_feature(sat_image[b].float(), conf["feature"])[0]
        cam, Tc = Camera(cameras.data[b].float()), Pose3(T_cam2body.R[b].float(), T_cam2body.t[b].float())
        scam = OrthoCamera(sat_camera.data[b].double())
        mpp = float(scam.mpp)
        yaw0 = float(T_init.yaw[b])
        centre = scam.world2image(T_init.t[b].double()[None])[0]
        step = math.radians(conf["yaw_step_deg"])
        n = int(round(conf["yaw_range_deg"] / conf["yaw_step_deg"]))
        yaws = yaw0 + step * torch.arange(-n, n + 1, dtype=torch.float32)
        _, j, _, _ = _search(sat_feat, feat, cam, Tc, yaws, mpp, centre, conf)
        fine = yaws[j] + step / 4 * torch.arange(-3, 4, dtype=torch.float32)
        scores, k, u, v = _search(sat_feat, feat, cam, Tc, fine, mpp, centre, conf)
        yaw = fine[k]
        if 0 < k < len(fine) - 1:
            yaw = yaw + step / 4 * _parabola(scores[k - 1], scores[k], scores[k + 1])
        p_map = scam.image2world(torch.tensor([[u, v]], dtype=torch.float64))[0]
        out.append(torch.tensor([float(p_map[0]), float(p_map[1]), float(wrap_angle(yaw))], dtype=torch.float64))
    return Pose2(torch.stack(out))


def baseline_fn(conf: Mapping[str, Any] | None = None):
    """``fn(batch) -> Pose2 [B]`` for :func:`pureacl.train.evaluate.run_baseline`."""
    def fn(batch: Mapping[str, Any]) -> Pose2:
        return ipm_ncc_localize(batch["images"], batch["cameras"], batch["T_cam2body"], batch["sat_image"],
                                batch["sat_camera"], batch["T_init"], conf)
    return fn
