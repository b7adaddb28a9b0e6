"""The KITTI loader on the real raw sample (``$PUREACL_KITTI_SAMPLE``, default ../shared/data/kitti_raw_sample)."""

import numpy as np
import pytest
import torch

from pureacl.data.kitti import (
    KittiCrossView,
    KittiDrive,
    format_oxts,
    format_timestamp,
    load_calib,
    oxts_poses,
    parse_timestamp,
    raw_root,
    read_oxts,
)
from pureacl.data.sample import collate
from pureacl.geometry import GeoOrigin, pose_errors
from pureacl.paths import kitti_sample_dir

ROOT = kitti_sample_dir()
DATE, DRIVE = "2011_09_26", "2011_09_26_drive_0009_sync"
pytestmark = pytest.mark.skipif(not (ROOT / DATE).is_dir(), reason=f"KITTI raw sample not found at {ROOT}")


@pytest.fixture(scope="module")
def drive():
    return KittiDrive(raw_root(ROOT), DATE, DRIVE)


def test_calibration_published_values():
    calib = load_calib(ROOT / DATE)
    np.testing.assert_allclose(calib.K, [[721.5377, 0, 609.5593], [0, 721.5377, 172.854], [0, 0, 1]], atol=1e-4)
    assert calib.image_size == (1242, 375)
    T = calib.T_cam2body(1.65)
    R, t = T.R.double(), T.t.double()
    torch.testing.assert_close(R @ R.T, torch.eye(3, dtype=torch.float64), atol=1e-5, rtol=0)
    assert R[:, 2] @ torch.tensor([1.0, 0, 0], dtype=torch.float64) > 0.9999  # optical axis = body forward
    assert R[:, 0] @ torch.tensor([0, 1.0, 0], dtype=torch.float64) > 0.9999  # image right = body right
    assert R[:, 1] @ torch.tensor([0, 0, 1.0], dtype=torch.float64) > 0.9999  # image down = body down
    # KITTI rig: camera 02 about 1.08 m ahead of the IMU and 0.25 m to its right; height from the config
    assert abs(t[0] - 1.08) < 0.05 and abs(t[1] - 0.25) < 0.05 and t[2] == pytest.approx(-1.65)


def test_oxts_steps_match_speed(drive):
    oxts, stamps = drive.all_oxts(), drive.oxts_stamps()
    assert oxts.shape == (447, 30) and stamps.shape == (447,)
    poses = oxts_poses(oxts, GeoOrigin(*oxts[0, :3]))
    step = (poses.t[1:] - poses.t[:-1]).norm(dim=-1).numpy()
    speed = np.hypot(oxts[:, 6], oxts[:, 7])  # vn, ve
    v = 0.5 * (speed[1:] + speed[:-1])
    pred = v * np.diff(stamps)
    moving = v > 2.0
    assert moving.sum() > 300
    rel = np.abs(step[moving] / pred[moving] - 1)
    assert np.median(rel) < 0.01 and np.percentile(rel, 95) < 0.05
    # over 1 s windows the ~10 ms jitter of the OXTS timestamps averages out: every window within 5 %
    cs, cp, cm = (np.cumsum(np.r_[0, a]) for a in (step, pred, moving.astype(float)))
    full = (cm[10:] - cm[:-10]) == 10
    assert np.abs((cs[10:] - cs[:-10])[full] / (cp[10:] - cp[:-10])[full] - 1).max() < 0.05
    # forward speed tells the same story, and yaw follows the direction of travel while moving
    vf = 0.5 * (oxts[1:, 8] + oxts[:-1, 8])
    assert np.median(np.abs(step[moving] / (vf * np.diff(stamps))[moving] - 1)) < 0.01
    d = (poses.t[1:] - poses.t[:-1]).numpy()
    heading = np.arctan2(d[:, 1], d[:, 0])
    dyaw = np.angle(np.exp(1j * (heading - oxts[:-1, 5])))
    assert np.median(np.abs(dyaw[moving])) < np.radians(3)


def test_text_formats_round_trip(drive):
    lines = (drive.path / "image_02" / "timestamps.txt").read_text().splitlines()
    for s in lines[:5]:
        assert format_timestamp(parse_timestamp(s)) == s
    assert np.diff(drive.image_stamps()).mean() == pytest.approx(0.1036, abs=0.002)
    o = read_oxts(drive.path / "oxts" / "data" / "0000000000.txt")
    assert o[0] == pytest.approx(49.009347760599) and o[5] == pytest.approx(-0.2697266732051)
    np.testing.assert_array_equal(np.array(format_oxts(o).split(), float), o)


def test_dataset_loads_real_images():
    names = [f"{DATE}/{DRIVE}/{i:010d}.png" for i in (0, 25, 50)]
    ds = KittiCrossView(ROOT, names, {"require_satellite": False, "seed": 7})
    s = ds[1]
    assert s["images"].shape == (1, 3, 375, 1242) and s["images"].dtype == torch.float32
    assert 0.0 <= s["images"].min() and s["images"].max() <= 1.0 and s["images"].std() > 0.05
    assert s["cameras"].size.tolist() == [[1242.0, 375.0]]
    assert "sat_image" not in s and s["camera_names"] == ["front"]
    assert s["meta"]["stamp"] == pytest.approx(parse_timestamp("2011-09-26 13:08:27.554471936"), abs=1e-5)
    err = pose_errors(s["T_init"], s["T_gt"])
    off = np.array(s["meta"]["offsets"])
    assert float(err["lateral"]) == pytest.approx(off[0] * 5, abs=1e-3)
    assert float(err["longitudinal"]) == pytest.approx(off[1] * 5, abs=1e-3)
    assert float(err["yaw"]) == pytest.approx(np.radians(off[2] * 15), abs=1e-5)
    b = collate([ds[0], ds[2]])
    assert b["images"].shape == (2, 1, 3, 375, 1242) and b["cameras"].data.shape == (2, 1, 6)
    assert b["T_cam2body"].R.shape == (2, 1, 3, 3) and b["T_gt"].shape == (2,)


def test_resize_scales_intrinsics_pixel_centre_correct():
    ds = KittiCrossView(ROOT, [f"{DATE}/{DRIVE}/0000000003.png"], {"require_satellite": False,
                                                                  "image_size": [621, 188]})
    s = ds[0]
    assert s["images"].shape == (1, 3, 188, 621)
    sx, sy = 621 / 1242, 188 / 375
    expect = [621, 188, 721.5377 * sx, 721.5377 * sy, (609.5593 + 0.5) * sx - 0.5, (172.854 + 0.5) * sy - 0.5]
    np.testing.assert_allclose(s["cameras"].data[0].numpy(), expect, rtol=1e-5)
