"""KITTI writer -> reader round trip, the satellite re-cut, and the no-leak guarantees."""

import math

import numpy as np
import pytest
import torch

from pureacl.data.kitti import (
    KittiCrossView,
    KittiLayoutWriter,
    freeze_offsets,
    load_calib,
    read_split,
    write_split,
)
from pureacl.data.sample import SatelliteCoverageError, collate
from pureacl.geometry import Camera, GeoOrigin, camera_extrinsics, mercator_mpp, pose_errors

DATE, DRIVE = "2011_09_26", "2011_09_26_drive_0001_sync"
W, H, TILE = 96, 40, 512
LAT0, LON0 = 49.011, 8.42
K = np.array([[70.0, 0, 47.3], [0, 71.0, 18.9], [0, 0, 1]])


def _oxts(lat, lon, yaw):
    o = np.zeros(30)
    o[[0, 1, 2, 5, 8]] = lat, lon, 112.0, yaw, 8.0
    o[25:] = [4, 9, 5, 5, 6]
    return o


@pytest.fixture(scope="module")
def layout(tmp_path_factory, pattern_tile):
    root = tmp_path_factory.mktemp("kitti")
    T = camera_extrinsics(yaw_deg=2.0, height=1.65, x=1.1, y=0.3, pitch_deg=3.0)
    rng = np.random.default_rng(0)
    origin = GeoOrigin(LAT0, LON0)
    frames = []
    with KittiLayoutWriter(root, DATE, DRIVE, K, (W, H), T, camera_height=1.65) as w:
        for i in range(4):
            lat, lon, _ = origin.from_enu(8.0 * i, 3.0 * i)
            yaw = 0.4 - 0.9 * i
            img = rng.integers(0, 256, (H, W, 3), dtype=np.uint8)
            tile = pattern_tile(TILE, mercator_mpp(float(lat), 18, 2))
            w.add_frame(i, img, _oxts(float(lat), float(lon), yaw), 1317042504.5 + 0.1 * i, tile)
            frames.append((img, float(lat), float(lon), yaw))
    write_split(root, "test", [f"{DATE}/{DRIVE}/{i:010d}.png" for i in range(4)])
    return root, T, frames


def _patch_matches_pattern(sample, pattern, centre_map):
    S = sample["sat_image"].shape[-1]
    uv = torch.stack(torch.meshgrid(torch.arange(S), torch.arange(S), indexing="xy"), -1).reshape(-1, 2).double()
    p_map = sample["sat_camera"].to(torch.float64).image2world(uv).numpy() - np.asarray(centre_map)
    expect = pattern(p_map[:, 0], p_map[:, 1]).reshape(S, S, 3)
    got = sample["sat_image"].permute(1, 2, 0).double().numpy() * 255
    return np.abs(got - expect)


def test_round_trip_ground_side(layout):
    root, T, frames = layout
    calib = load_calib(root / "raw_data" / DATE)
    np.testing.assert_allclose(calib.K, K, rtol=1e-6)
    ds = KittiCrossView(root, "test", {"seed": 1})
    assert len(ds) == 4
    for i in (0, 3):
        s = ds[i]
        img, lat, lon, yaw = frames[i]
        np.testing.assert_array_equal((s["images"][0].permute(1, 2, 0) * 255).round().byte().numpy(), img)
        np.testing.assert_allclose(s["cameras"].data[0].numpy(), [W, H, 70, 71, 47.3, 18.9], rtol=1e-6)
        torch.testing.assert_close(s["T_cam2body"].R[0], T.R.float(), atol=1e-5, rtol=0)
        torch.testing.assert_close(s["T_cam2body"].t[0], T.t.float(), atol=1e-5, rtol=0)
        assert float(s["T_gt"].yaw) == pytest.approx(math.remainder(yaw, 2 * math.pi), abs=1e-6)
        assert s["meta"]["stamp"] == pytest.approx(1317042504.5 + 0.1 * i, abs=1e-6)
        # the sample frame is anchored at the initial position; meta lat/lon are that position
        e, n, _ = GeoOrigin(s["meta"]["lat"], s["meta"]["lon"]).to_enu(lat, lon)
        torch.testing.assert_close(s["T_gt"].t.double(), torch.tensor([e, n]), atol=1e-3, rtol=0)


def test_satellite_patch_geometry(layout, pattern):
    root, _, _ = layout
    s = KittiCrossView(root, "test", {"seed": 5})[2]
    assert s["sat_image"].shape == (3, 256, 256)
    # the tile is centred on the truth: the patch shows the pattern around T_gt, pixel for pixel
    err = _patch_matches_pattern(s, pattern, s["T_gt"].t.double().numpy())
    assert err.mean() < 1.0 and err.max() < 4
    # a shift of the assumed true position by one patch pixel would be clearly visible
    shifted = _patch_matches_pattern(s, pattern, s["T_gt"].t.double().numpy() + [0.32, 0.0])
    assert shifted.mean() > 5 * err.mean()


def test_initial_pose_never_from_truth_beyond_noise(layout):
    root, _, _ = layout
    cams = []
    for seed in (0, 1, 2):
        ds = KittiCrossView(root, "test", {"seed": seed})
        for i in range(len(ds)):
            s = ds[i]
            off = np.array(s["meta"]["offsets"])
            assert np.all(np.abs(off) <= 1)
            assert s["T_init"].t.abs().max() == 0  # frame anchored at the initial position
            centre = s["sat_camera"].world2image(s["T_init"].t[None])[0]
            torch.testing.assert_close(centre, torch.tensor([127.5, 127.5]))
            err = pose_errors(s["T_init"].to(torch.float64), s["T_gt"].to(torch.float64))
            assert float(err["lateral"]) == pytest.approx(off[0] * 5, abs=2e-3)
            assert float(err["longitudinal"]) == pytest.approx(off[1] * 5, abs=2e-3)
            assert float(err["yaw"]) == pytest.approx(math.radians(off[2] * 15), abs=1e-5)
            cams.append(s["sat_camera"].data)
    # the satellite camera is the same for every sample: it carries nothing about the truth
    assert all(torch.equal(c, cams[0]) for c in cams)


def test_offsets_seeded_and_frozen(layout):
    root, _, _ = layout
    a = [KittiCrossView(root, "test", {"seed": 3}).offsets(i) for i in range(4)]
    b = [KittiCrossView(root, "test", {"seed": 3}).offsets(i) for i in range(4)]
    c = [KittiCrossView(root, "test", {"seed": 4}).offsets(i) for i in range(4)]
    np.testing.assert_array_equal(a, b)
    assert not np.allclose(a, c)
    name = freeze_offsets(root, "test", seed=11)
    assert name == "test_frozen" and (root / "test_frozen_files.txt").exists()
    entries = read_split(root, name)
    assert all(e.offsets is not None and max(map(abs, e.offsets)) <= 1 for e in entries)
    ds1, ds2 = KittiCrossView(root, name), KittiCrossView(root, name, {"seed": 99})
    for i in range(4):  # frozen offsets win over any seed, and the initial pose follows them
        np.testing.assert_allclose(ds1.offsets(i), entries[i].offsets)
        torch.testing.assert_close(ds1[i]["T_init"].data, ds2[i]["T_init"].data)
    assert freeze_offsets(root, name, seed=12, out_split=name) == name  # already frozen: unchanged
    assert [e.offsets for e in read_split(root, name)] == [e.offsets for e in entries]


def test_collate_batches_value_types(layout):
    root, _, _ = layout
    ds = KittiCrossView(root, "test", {"seed": 0})
    b = collate([ds[0], ds[1], ds[2]])
    assert b["images"].shape == (3, 1, 3, H, W) and b["sat_image"].shape == (3, 3, 256, 256)
    assert isinstance(b["cameras"], Camera) and b["cameras"].data.shape == (3, 1, 6)
    assert b["sat_camera"].data.shape == (3, 7) and b["T_init"].data.shape == (3, 3)
    assert b["T_cam2body"].t.shape == (3, 1, 3) and b["camera_names"] == [["front"]] * 3
    assert [m["frame"] for m in b["meta"]] == [0, 1, 2]


def test_patch_must_fit_inside_tile(layout):
    root, _, _ = layout
    with pytest.raises(SatelliteCoverageError, match="largest initial offset"):
        KittiCrossView(root, "test", {"sat_size": 300, "seed": 0})[0]
    with pytest.raises(SatelliteCoverageError):
        KittiCrossView(root, "test", {"offset_ranges": {"lateral": 20.0}, "seed": 0})[0]
