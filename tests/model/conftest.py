"""Shared builders for the model tests: synthetic rigs, batches and known feature fields."""

import math

import pytest
import torch

from pureacl.geometry import Camera, OrthoCamera, Pose2, Pose3, camera_extrinsics, project_ground_to_sat
from pureacl.model.keypoints import sample_maps
from pureacl.model.optimizer import LevelProblem, make_sat_level


def rig(B: int, N: int, W: int = 320, H: int = 96, dtype=torch.float32) -> tuple[Camera, Pose3]:
    """N cameras at 90 degree yaw steps, 1.65 m high, no pitch."""
    cam = Camera.from_K([[0.5 * W, 0, W / 2 - 0.5], [0, 0.5 * W, H / 2 - 0.5], [0, 0, 1]], W, H, dtype=dtype)
    Ts = [camera_extrinsics(90.0 * i, 1.65, dtype=dtype) for i in range(N)]
    R = torch.stack([t.R for t in Ts]).expand(B, N, 3, 3).clone()
    t = torch.stack([t.t for t in Ts]).expand(B, N, 3).clone()
    return Camera(cam.data.expand(B, N, 6).clone()), Pose3(R, t)


def make_batch(B: int = 1, N: int = 1, W: int = 320, H: int = 96, S: int = 256, seed: int = 0,
               dtype=torch.float32) -> dict:
    g = torch.Generator().manual_seed(seed)
    cams, T_cam2body = rig(B, N, W, H, dtype)
    sat = OrthoCamera(OrthoCamera.centred(S, S, 0.32, 0.0, 0.0, dtype=dtype).data.expand(B, 7).clone())
    T_gt = torch.cat([torch.rand(B, 2, generator=g, dtype=dtype) * 4 - 2,
                      torch.rand(B, 1, generator=g, dtype=dtype) * 0.4 - 0.2], -1)
    return {"images": torch.rand(B, N, 3, H, W, generator=g, dtype=dtype), "cameras": cams,
            "T_cam2body": T_cam2body, "sat_image": torch.rand(B, 3, S, S, generator=g, dtype=dtype),
            "sat_camera": sat, "T_init": Pose2(torch.zeros(B, 3, dtype=dtype)), "T_gt": Pose2(T_gt)}


def field_maps(cam: OrthoCamera, wavelength: float, D: int, seed: int, linear: bool = False) -> torch.Tensor:
    """``[B, D, h, w]`` features that are a smooth function of the map position (E, N)."""
    g = torch.Generator().manual_seed(seed)
    dt = cam.data.dtype
    h, w = int(cam.size[0, 1]), int(cam.size[0, 0])
    v, u = torch.meshgrid(torch.arange(h, dtype=dt), torch.arange(w, dtype=dt), indexing="ij")
    uv = torch.stack([u.reshape(-1), v.reshape(-1)], -1).expand(cam.data.shape[0], -1, 2)
    EN = cam.image2world(uv)  # [B, hw, 2]
    ang = torch.rand(D, generator=g, dtype=torch.float64).to(dt) * 2 * math.pi
    k = torch.stack([torch.cos(ang), torch.sin(ang)], -1) * (2 * math.pi / wavelength)  # [D, 2]
    phase = EN @ k.T + torch.rand(D, generator=g, dtype=torch.float64).to(dt) * 2 * math.pi
    f = phase if linear else torch.sin(phase)
    return f.transpose(1, 2).reshape(-1, D, h, w)


def known_problem(T_gt: torch.Tensor, cam: OrthoCamera, wavelength: float, D: int = 8, P: int = 200,
                  seed: int = 0, grad_mode: str = "central", linear: bool = False) -> LevelProblem:
    """Ground keypoints whose features equal the satellite map at their true projection."""
    g = torch.Generator().manual_seed(seed + 100)
    B, dt = T_gt.shape[0], T_gt.dtype
    x = torch.rand(B, P, generator=g, dtype=torch.float64).to(dt) * 25 + 5
    y = torch.rand(B, P, generator=g, dtype=torch.float64).to(dt) * 20 - 10
    p3D = torch.stack([x, y, torch.zeros_like(x)], -1)
    feat = field_maps(cam, wavelength, D, seed, linear)
    f_grd = sample_maps(feat, project_ground_to_sat(Pose2(T_gt), p3D, cam))
    ones = torch.ones(B, *feat.shape[-2:], dtype=dt)
    return LevelProblem(p3D, torch.ones(B, P, dtype=torch.bool), f_grd, torch.ones(B, P, dtype=dt),
                        make_sat_level(feat, ones, ones, cam, grad_mode))


def to_device(batch: dict, device) -> dict:
    """The batch with every tensor and value type on ``device``."""
    out = {}
    for k, v in batch.items():
        if isinstance(v, Pose3):
            out[k] = Pose3(v.R.to(device), v.t.to(device))
        else:
            out[k] = v.to(device) if hasattr(v, "to") else v
    return out


class Builders:
    to_device = staticmethod(to_device)
    rig = staticmethod(rig)
    make_batch = staticmethod(make_batch)
    field_maps = staticmethod(field_maps)
    known_problem = staticmethod(known_problem)


@pytest.fixture
def build() -> type[Builders]:
    """The builders of this file (test modules cannot import conftest under importlib mode)."""
    return Builders


@pytest.fixture
def float64():
    old = torch.get_default_dtype()
    torch.set_default_dtype(torch.float64)
    yield
    torch.set_default_dtype(old)


@pytest.fixture(scope="session")
def kernels():
    """The compiled C++ kernels (the LM's and the U-Net's glue; built on first use), or a skip where they
    cannot be built (no compiler)."""
    from pureacl.model import lm_fast

    mod = lm_fast.extension()
    if mod is None:
        pytest.skip(f"the C++ kernels cannot be built here: {lm_fast._state['error']}")
    return mod
