"""Initial-pose noise, the satellite re-cut, and batching of samples."""

import math

import numpy as np
import pytest
import torch

from pureacl.data.sample import (
    OffsetRanges,
    SatelliteCoverageError,
    check_patch_fits,
    collate,
    cut_patch,
    initial_pose,
    local_frame,
    sample_offsets,
)
from pureacl.geometry import Camera, GeoOrigin, OrthoCamera, Pose2, Pose3, pose_errors


def test_offsets_uniform_seeded_and_bounded():
    a = sample_offsets(20000, seed=1)
    assert a.shape == (20000, 3) and np.abs(a).max() <= 1
    np.testing.assert_allclose(a.mean(0), 0, atol=0.02)
    np.testing.assert_allclose(a.var(0), 1 / 3, atol=0.01)  # uniform on [-1, 1]
    np.testing.assert_array_equal(sample_offsets(3, 5, index=7), sample_offsets(3, 5, index=7))
    assert not np.allclose(sample_offsets(3, 5, index=7), sample_offsets(3, 5, index=8))
    assert not np.allclose(sample_offsets(3), sample_offsets(3))  # no seed: fresh draws


def test_initial_pose_in_vehicle_frame():
    T_gt = Pose2.from_xyyaw(10.0, -3.0, math.pi / 2)  # facing north: forward = +N, right = +E
    T = initial_pose(T_gt, [1.0, 0.0, 0.0])  # full lateral offset: 5 m to the right
    torch.testing.assert_close(T.data, torch.tensor([15.0, -3.0, math.pi / 2], dtype=torch.float64))
    T = initial_pose(T_gt, [0.0, -0.5, 1.0], OffsetRanges(2.0, 4.0, 10.0))
    torch.testing.assert_close(T.data, torch.tensor([10.0, -5.0, math.pi / 2 + math.radians(10)],
                                                    dtype=torch.float64))
    offs = torch.from_numpy(sample_offsets(100, seed=0))
    T_gt = Pose2.from_xyyaw(torch.zeros(100), torch.zeros(100), torch.linspace(-3, 3, 100))
    err = pose_errors(initial_pose(T_gt, offs), T_gt)
    torch.testing.assert_close(err["lateral"], 5 * offs[:, 0])
    torch.testing.assert_close(err["longitudinal"], 5 * offs[:, 1])
    torch.testing.assert_close(err["yaw"], math.radians(15) * offs[:, 2])
    with pytest.raises(ValueError):
        initial_pose(T_gt[0], [1.5, 0, 0])


def test_local_frame_anchored_at_initial_position():
    origin, T_init, T_gt = local_frame(49.0, 8.4, 110.0, 0.3, [0.5, -0.2, 0.1], OffsetRanges())
    assert T_init.t.abs().max() == 0
    e, n, _ = origin.to_enu(49.0, 8.4, 110.0)
    torch.testing.assert_close(T_gt.t, torch.tensor([e, n], dtype=torch.float64))
    err = pose_errors(T_init, T_gt)
    assert float(err["lateral"]) == pytest.approx(2.5, abs=1e-4)
    assert float(err["longitudinal"]) == pytest.approx(-1.0, abs=1e-4)
    assert float(T_gt.t.norm()) == pytest.approx(math.hypot(2.5, 1.0), abs=1e-4)
    assert isinstance(origin, GeoOrigin) and origin.alt == 110.0


def test_cut_patch_known_point():
    # a 201 px tile at 0.5 m/px whose centre images map point (3, -4); a bright block at (23, 6)
    tile = np.zeros((201, 201, 3), np.uint8)
    tile_cam = OrthoCamera.centred(201, 201, 0.5, 3.0, -4.0, dtype=torch.float64)
    u, v = tile_cam.world2image(torch.tensor([[23.0, 6.0]], dtype=torch.float64))[0].round().long().tolist()
    tile[v - 1:v + 2, u - 1:u + 2] = [255, 128, 0]
    img, cam = cut_patch(tile, tile_cam, 101, 0.5)
    assert img.shape == (3, 101, 101) and img.dtype == torch.float32
    pu, pv = cam.world2image(torch.tensor([[23.0, 6.0]]))[0].round().long().tolist()
    torch.testing.assert_close(img[:, pv, pu], torch.tensor([1.0, 128 / 255, 0.0]))
    assert img.sum() == pytest.approx(9 * (1 + 128 / 255), abs=1e-3)  # nothing else lit up
    torch.testing.assert_close(cam.world2image(torch.zeros(1, 2))[0], torch.tensor([50.0, 50.0]))


def test_check_patch_fits():
    tile_cam = OrthoCamera.centred(512, 512, 0.2, 1.0, 2.0, dtype=torch.float64)  # 102.4 m
    check_patch_fits(tile_cam, torch.tensor([1.0, 2.0]), 256, 0.32, OffsetRanges())  # 81.9 + 2 * 7.07 m
    with pytest.raises(SatelliteCoverageError):
        check_patch_fits(tile_cam, torch.tensor([5.0, 2.0]), 256, 0.32, OffsetRanges())
    with pytest.raises(SatelliteCoverageError):
        check_patch_fits(tile_cam, torch.tensor([1.0, 2.0]), 256, 0.32, OffsetRanges(10, 10, 15))


def test_collate_types_and_errors():
    def one(k):
        return {"images": torch.full((2, 3, 4, 5), float(k)), "cameras": Camera(torch.rand(2, 6)),
                "T_cam2body": Pose3(torch.eye(3).expand(2, 3, 3), torch.rand(2, 3)),
                "sat_camera": OrthoCamera.centred(8, 8, 0.5, 0, 0), "T_init": Pose2.identity(),
                "camera_names": ["a", "b"], "meta": {"k": k}}
    b = collate([one(0), one(1), one(2)])
    assert b["images"].shape == (3, 2, 3, 4, 5) and b["images"][2].unique().item() == 2
    assert b["cameras"].data.shape == (3, 2, 6) and b["T_cam2body"].R.shape == (3, 2, 3, 3)
    assert b["sat_camera"].data.shape == (3, 7) and b["T_init"].data.shape == (3, 3)
    assert b["camera_names"] == [["a", "b"]] * 3 and b["meta"] == [{"k": 0}, {"k": 1}, {"k": 2}]
    bad = one(3)
    del bad["meta"]
    with pytest.raises(ValueError):
        collate([one(0), bad])
    with pytest.raises(ValueError):
        collate([])


def test_read_ground_mask_maps_simulator_codes_and_resizes(tmp_path):
    import cv2
    import numpy as np

    from pureacl.data.kitti import read_ground_mask

    m = np.zeros((4, 8), np.uint8)     # 0 ground
    m[0] = 1                           # sky
    m[1, :4] = 2                       # a static object
    m[2, 6:] = 3                       # a moving car
    cv2.imwrite(str(tmp_path / "m.png"), m)
    g = read_ground_mask(tmp_path / "m.png", (4, 8))
    assert g.dtype == torch.int8 and g.tolist()[0] == [0] * 8 and g[3].tolist() == [1] * 8
    assert g[1].tolist() == [0] * 4 + [1] * 4 and g[2].tolist() == [1] * 6 + [0] * 2
    assert read_ground_mask(tmp_path / "m.png", (8, 16)).shape == (8, 16)
    assert bool((read_ground_mask(tmp_path / "missing.png", (4, 8)) == -1).all())
