import math

import torch
import torch.nn.functional as F

from pureacl.geometry import Camera, OrthoCamera, Pose2, camera_extrinsics, lift_to_ground
from pureacl.geometry.conventions import body_to_plane
from pureacl.train.baseline import ipm_ncc_localize, masked_ncc


def _texture(S: int, seed: int = 0) -> torch.Tensor:
    g = torch.Generator().manual_seed(seed)
    x = torch.rand(1, 3, S // 8, S // 8, generator=g)
    x = F.interpolate(x, size=(S, S), mode="bicubic", align_corners=False)
    x = x + 0.3 * F.interpolate(torch.rand(1, 3, S // 2, S // 2, generator=g), size=(S, S), mode="bilinear")
    return x.clamp(0, 1)[0]


def _render(sat: torch.Tensor, scam: OrthoCamera, cam: Camera, T_c2b, T_gt: Pose2) -> torch.Tensor:
    """Ground image of a flat world textured by the satellite image (exact IPM inverse)."""
    W, H = int(cam.size[0]), int(cam.size[1])
    v, u = torch.meshgrid(torch.arange(H, dtype=torch.float32), torch.arange(W, dtype=torch.float32), indexing="ij")
    p2D = torch.stack([u, v], -1).reshape(-1, 2)
    p3D, valid = lift_to_ground(cam, T_c2b, p2D)
    p_map = T_gt.transform(body_to_plane(p3D))
    p_sat = scam.world2image(p_map)
    S = sat.shape[-1]
    grid = ((p_sat + 0.5) / S * 2 - 1).reshape(1, H, W, 2)
    img = F.grid_sample(sat[None], grid, align_corners=False)[0]
    return torch.where(valid.reshape(1, H, W), img, torch.full_like(img, 0.7))


def test_masked_ncc_finds_the_template():
    g = torch.Generator().manual_seed(3)
    sat = torch.rand(40, 40, generator=g)
    tmpl = sat[10:21, 15:26].clone() * 2 + 1  # affine intensity change keeps NCC = 1
    mask = torch.ones(1, 11, 11)
    mask[0, :3] = 0
    ncc = masked_ncc(sat, tmpl[None] * mask, mask)
    assert ncc.shape == (1, 30, 30)
    a, b = divmod(int(ncc.flatten().argmax()), 30)
    assert (a, b) == (10, 15)
    assert abs(float(ncc.max()) - 1) < 1e-4


def test_ipm_ncc_recovers_pose_on_flat_world():
    S, mpp = 256, 0.32
    sat = _texture(S)
    scam = OrthoCamera.centred(S, S, mpp, 0.0, 0.0)
    cam = Camera(torch.tensor([160.0, 64.0, 90.0, 90.0, 79.5, 20.0]))
    T_c2b = camera_extrinsics(0.0, 1.65, pitch_deg=8.0)
    T_gt = Pose2(torch.tensor([1.2, -0.7, math.radians(30.0)]))
    img = _render(sat, scam, cam, T_c2b, T_gt)
    T_init = Pose2(torch.tensor([3.5, 2.0, math.radians(38.0)]))
    est = ipm_ncc_localize(img[None, None], Camera(cam.data[None, None]),
                           type(T_c2b)(T_c2b.R[None, None], T_c2b.t[None, None]), sat[None],
                           OrthoCamera(scam.data[None]), Pose2(T_init.data[None]))
    err_t = (est.t[0].float() - T_gt.t).norm()
    err_yaw = abs(math.degrees(float(est.yaw[0]) - float(T_gt.yaw)))
    assert err_t < 0.3, (est, T_gt)
    assert err_yaw < 0.6
