"""A tiny flat-world dataset in the KITTI cross-view layout, for the train/eval tests.

The satellite tile is a smooth random texture; each ground image is that texture seen by a
pinhole camera over a flat ground (the exact inverse of IPM), so the true pose is recoverable.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F

from pureacl.data.kitti import KittiLayoutWriter, write_split
from pureacl.geometry import Camera, OrthoCamera, Pose2, camera_extrinsics, lift_to_ground, mercator_mpp
from pureacl.geometry.conventions import body_to_plane

LAT, LON = 49.0, 8.4
W, H = 160, 48
K = np.array([[100.0, 0, 79.5], [0, 100.0, 16.0], [0, 0, 1]])


def texture(S: int, seed: int) -> torch.Tensor:
    g = torch.Generator().manual_seed(seed)
    x = F.interpolate(torch.rand(1, 3, S // 16, S // 16, generator=g), size=(S, S), mode="bicubic")
    x = x + 0.4 * F.interpolate(torch.rand(1, 3, S // 4, S // 4, generator=g), size=(S, S), mode="bilinear")
    return x.clamp(0, 1)[0]


def render(sat: torch.Tensor, scam: OrthoCamera, cam: Camera, T_c2b, T_gt: Pose2) -> torch.Tensor:
    w, h = int(cam.size[0]), int(cam.size[1])
    v, u = torch.meshgrid(torch.arange(h, dtype=torch.float32), torch.arange(w, dtype=torch.float32), indexing="ij")
    p3D, valid = lift_to_ground(cam, T_c2b, torch.stack([u, v], -1).reshape(-1, 2))
    p_sat = scam.world2image(T_gt.transform(body_to_plane(p3D)))
    S = sat.shape[-1]
    img = F.grid_sample(sat[None], ((p_sat + 0.5) / S * 2 - 1).reshape(1, h, w, 2), align_corners=False)[0]
    return torch.where(valid.reshape(1, h, w), img, torch.full_like(img, 0.8))


def make_tiny_kitti(root: Path, frames: int = 6, seed: int = 0) -> Path:
    """Write ``frames`` frames of one drive; splits ``train`` (all, random offsets), ``test`` and
    ``val`` (frozen offsets)."""
    T_c2b = camera_extrinsics(0.0, 1.65, pitch_deg=5.0)
    cam = Camera.from_K(K, W, H, dtype=torch.float32)
    mpp = mercator_mpp(LAT, 18, 2)
    date, drive = "2011_09_26", "2011_09_26_drive_0001_sync"
    rng = np.random.default_rng(seed)
    names = []
    with KittiLayoutWriter(root, date, drive, K, (W, H), T_c2b, 1.65) as w:
        for i in range(frames):
            tile = texture(512, seed * 100 + i)
            scam = OrthoCamera.centred(512, 512, mpp, 0.0, 0.0)
            yaw = float(rng.uniform(-math.pi, math.pi))
            img = render(tile, scam, cam, T_c2b, Pose2(torch.tensor([0.0, 0.0, yaw])))
            oxts = [LAT, LON, 100.0, 0.0, 0.0, yaw] + [0.0] * 24
            to_u8 = lambda t: (t.permute(1, 2, 0).numpy() * 255).round().astype(np.uint8)  # noqa: E731
            w.add_frame(i, to_u8(img), oxts, 1.3e9 + 0.1 * i, to_u8(tile))
            names.append(f"{date}/{drive}/{i:010d}.png")
    write_split(root, "train", names)
    offsets = rng.uniform(-1, 1, size=(frames, 3))
    frozen = [f"{n} {o[0]:.6f} {o[1]:.6f} {o[2]:.6f}" for n, o in zip(names, offsets)]
    write_split(root, "test", frozen)
    write_split(root, "val", frozen[::-1])
    return root
