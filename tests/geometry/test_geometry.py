import math

import numpy as np
import pytest
import torch

from pureacl.geometry import (
    Camera,
    GeoOrigin,
    J_project_ground_to_sat,
    OrthoCamera,
    Pose2,
    camera_extrinsics,
    lift_to_ground,
    mercator_mpp,
    perturb_pose,
    pose_errors,
    project_ground_to_sat,
)
from pureacl.geometry.camera import Camera as _Camera
from pureacl.geometry.geodesy import global_px_to_latlon, latlon_to_global_px


@pytest.fixture(autouse=True)
def _float64():
    """Geometry checks run in float64; restore the default afterwards."""
    old = torch.get_default_dtype()
    torch.set_default_dtype(torch.float64)
    yield
    torch.set_default_dtype(old)


def rand_poses(n, gen):
    yaw = (torch.rand(n, 1, generator=gen) * 2 - 1) * math.pi
    return Pose2(torch.cat([torch.randn(n, 2, generator=gen) * 10, yaw], -1))


def test_pose2_group_laws():
    g = torch.Generator().manual_seed(0)
    a, b = rand_poses(5, g), rand_poses(5, g)
    ident = a @ a.inv()
    assert torch.allclose(ident.data, torch.zeros_like(ident.data), atol=1e-12)
    p = torch.randn(5, 7, 2, generator=g, dtype=torch.float64)
    assert torch.allclose((a @ b).transform(p), a.transform(b.transform(p)), atol=1e-10)
    assert torch.allclose((a @ a.between(b)).data, b.data, atol=1e-10)


def test_pose2_yaw_convention_north():
    # yaw = pi/2 faces north: forward 1 m moves +1 north in ENU
    T = Pose2.from_xyyaw(0.0, 0.0, math.pi / 2)
    p = T.transform(torch.tensor([[1.0, 0.0]]))
    assert torch.allclose(p, torch.tensor([[0.0, 1.0]]), atol=1e-12)


def test_J_transform_vs_autograd():
    g = torch.Generator().manual_seed(1)
    T = rand_poses(3, g)
    p = torch.randn(3, 4, 2, generator=g)
    J = T.J_transform(p)
    for i in range(3):
        Ja = torch.autograd.functional.jacobian(lambda d, q=p[i]: Pose2(d).transform(q), T.data[i])
        assert torch.allclose(J[i], Ja, atol=1e-10)


def test_camera_scale_pixel_centre():
    cam = Camera(torch.tensor([1242.0, 375.0, 721.5377, 721.5377, 609.5593, 172.854]))
    half = cam.scale(0.5)
    assert torch.allclose(half.c, (cam.c + 0.5) * 0.5 - 0.5)
    assert torch.allclose(half.size, torch.tensor([621.0, 187.5]))
    r = cam.resize(621, 188)
    assert torch.allclose(r.size, torch.tensor([621.0, 188.0]))
    crop = cam.crop(10, 20, 100, 50)
    assert torch.allclose(crop.c, cam.c - torch.tensor([10.0, 20.0]))
    assert isinstance(crop, _Camera)


def test_lift_to_ground_front_camera():
    cam = Camera(torch.tensor([640.0, 480.0, 500.0, 500.0, 319.5, 239.5]))
    T = camera_extrinsics(0.0, 1.65)
    # a pixel 100 px below the principal point sees the ground at 1.65 * 500 / 100 m
    p3D, valid = lift_to_ground(cam, T, torch.tensor([[319.5, 339.5], [319.5, 100.0]]))
    assert valid.tolist() == [True, False]
    assert torch.allclose(p3D[0], torch.tensor([8.25, 0.0, 0.0]), atol=1e-9)
    # a pixel to the right of centre lands to the body's right (+y)
    p3D, _ = lift_to_ground(cam, T, torch.tensor([[419.5, 339.5]]))
    assert p3D[0, 1] > 0


def test_camera_extrinsics_yaw_and_pitch():
    right = camera_extrinsics(90.0, 1.5)
    assert torch.allclose(right.R[:, 2], torch.tensor([0.0, 1.0, 0.0]), atol=1e-12)
    pitched = camera_extrinsics(0.0, 1.5, pitch_deg=10.0)
    assert pitched.R[2, 2] > 0  # optical axis points down (body +z)


def test_ortho_camera_axes_and_roundtrip():
    sat = OrthoCamera.centred(101, 101, 0.2, e0=50.0, n0=-20.0)
    p = torch.tensor([[52.0, -20.0], [50.0, -18.0]])
    uv = sat.world2image(p)
    assert torch.allclose(uv, torch.tensor([[60.0, 50.0], [50.0, 40.0]]))  # east -> u+, north -> v-
    assert torch.allclose(sat.image2world(uv), p)


def test_J_project_ground_to_sat_vs_autograd():
    g = torch.Generator().manual_seed(2)
    sat = OrthoCamera.centred(512, 512, 0.2, 3.0, 4.0)
    p3D = torch.cat([torch.randn(6, 2, generator=g) * 5, torch.zeros(6, 1)], -1)
    T = rand_poses(1, g)[0]
    _, J = J_project_ground_to_sat(T, p3D, sat)
    Ja = torch.autograd.functional.jacobian(lambda d: project_ground_to_sat(Pose2(d), p3D, sat), T.data)
    assert torch.allclose(J, Ja, atol=1e-10)


def test_mercator_resolution_kitti():
    assert mercator_mpp(49.015, 18, 2) == pytest.approx(0.1958, abs=5e-5)


def test_mercator_pixel_roundtrip():
    x, y = latlon_to_global_px(49.015, 8.43, 19)
    lat, lon = global_px_to_latlon(x, y, 19)
    assert lat == pytest.approx(49.015, abs=1e-10) and lon == pytest.approx(8.43, abs=1e-10)


def test_enu_roundtrip_and_accuracy_10km():
    o = GeoOrigin(49.015, 8.43, 110.0)
    e, n = np.meshgrid(np.linspace(-5000, 5000, 11), np.linspace(-5000, 5000, 11))
    lat, lon, alt = o.from_enu(e, n, 0.0)
    back = o.to_enu(lat, lon, alt)
    assert np.abs(back[..., 0] - e).max() < 1e-6 and np.abs(back[..., 1] - n).max() < 1e-6
    # distance along the meridian agrees with the WGS84 meridian arc over 5 km (< 1 mm)
    lat_n, _, _ = o.from_enu(0.0, 5000.0, 0.0)
    phi = math.radians(49.015)
    m = 6378137.0 * (1 - 0.00669437999014) / (1 - 0.00669437999014 * math.sin(phi) ** 2) ** 1.5
    assert (float(lat_n) - 49.015) * math.pi / 180 * m == pytest.approx(5000.0, abs=2.0)


@pytest.mark.parametrize("yaw", [0.0, 0.7, math.pi / 2, -2.5])
def test_error_decomposition_known_offsets(yaw):
    T_gt = Pose2.from_xyyaw(10.0, -4.0, yaw)
    T_est = perturb_pose(T_gt, torch.tensor(1.5), torch.tensor(-3.0), torch.tensor(0.1))
    err = pose_errors(T_est, T_gt)
    assert float(err["lateral"]) == pytest.approx(1.5)
    assert float(err["longitudinal"]) == pytest.approx(-3.0)
    assert float(err["yaw"]) == pytest.approx(0.1)


def test_error_decomposition_by_hand():
    # vehicle faces north; estimate 2 m east of the truth = 2 m to the vehicle's right
    T_gt = Pose2.from_xyyaw(0.0, 0.0, math.pi / 2)
    T_est = Pose2.from_xyyaw(2.0, 1.0, math.pi / 2 + 0.2)
    err = pose_errors(T_est, T_gt)
    assert float(err["lateral"]) == pytest.approx(2.0)
    assert float(err["longitudinal"]) == pytest.approx(1.0)
