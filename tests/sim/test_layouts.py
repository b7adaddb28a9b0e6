"""Generated datasets load through the project's KITTI and Ford readers; generation is deterministic
and resumable."""

import copy
import csv
import filecmp
import json
import shutil

import numpy as np
import pytest
import torch

from pureacl.config import merge_strict
from pureacl.data.ford import FordCrossView
from pureacl.data.kitti import KittiCrossView, read_split
from pureacl.data.tiles import TileSource
from pureacl.geometry import GeoOrigin
from pureacl.sim.generate import backfill_map_shifts, generate, make_assets

TINY = {"splits": {"train_towns": 1, "test_towns": 1, "drives_per_town": 1, "frames_per_drive": 3,
                   "val_frames": 2, "same_area_frames": 2}}


def tiny_conf(small_conf, rig, size):
    return merge_strict(copy.deepcopy(small_conf), {**TINY, "rig": rig, "size": size})


@pytest.fixture(scope="module")
def front_root(tmp_path_factory, small_conf):
    return generate(tiny_conf(small_conf, "front", "64x24"), tmp_path_factory.mktemp("front"), progress=False)


def test_kitti_layout_loads(front_root):
    for split, n in (("train", 3), ("val", 2), ("test1", 2), ("test2", 3)):
        ds = KittiCrossView(front_root, split, {"sat_size": 128})
        assert len(ds) == n
        s = ds[0]
        assert s["images"].shape == (1, 3, 24, 64)
        assert s["sat_image"].shape == (3, 128, 128)
        assert float(s["cameras"].data[0, 2]) == pytest.approx(721.5377 * 64 / 1242, rel=1e-5)
        assert float(-s["T_cam2body"].t[0, 2]) == pytest.approx(1.65)
    assert all(e.offsets is not None for e in read_split(front_root, "test2"))
    assert all(e.offsets is None for e in read_split(front_root, "train"))
    assert (front_root / "DATA_READY").exists()


def test_logs_follow_contract(front_root):
    d = front_root / "logs" / "2030_01_01_drive_0000_sync"
    meta = json.loads((d / "meta.json").read_text())
    assert {"origin", "rig", "cameras", "tiles", "noise", "rate_hz"} <= set(meta)
    heads = {f: next(csv.reader(open(d / f))) for f in ("gt.csv", "gps.csv", "odom.csv", "frames.csv")}
    assert heads["gt.csv"] == ["stamp", "frame", "x", "y", "yaw", "lat", "lon"]
    assert heads["gps.csv"] == ["stamp", "lat", "lon", "alt", "cov_ee", "cov_en", "cov_nn"]
    assert heads["odom.csv"] == ["stamp", "v", "yaw_rate", "var_v", "var_yaw_rate"]
    assert heads["frames.csv"] == ["stamp", "frame", "front"]
    gt = np.loadtxt(d / "gt.csv", delimiter=",", skiprows=1)
    odom = np.loadtxt(d / "odom.csv", delimiter=",", skiprows=1)
    assert len(odom) == 5 * (len(gt) - 1) + 1  # 50 Hz odometry over the 10 Hz frames
    frames = list(csv.DictReader(open(d / "frames.csv")))
    assert all((front_root / r["front"]).exists() for r in frames)
    origin = GeoOrigin(**meta["origin"])
    enu = origin.to_enu(gt[:, 5], gt[:, 6])
    assert np.allclose(enu[:, :2], gt[:, 2:4], atol=1e-3)
    first = json.loads(open(d / "measurements.jsonl").readline())
    assert first["type"] == "header"


def test_xyz_tiles_match_frame_tiles(front_root):
    """The town's XYZ tiles and the per-frame KITTI tile show the same place."""
    from pureacl.data.sample import read_rgb_uint8

    d = front_root / "logs" / "2030_01_01_drive_0000_sync"
    meta = json.loads((d / "meta.json").read_text())
    gt = np.loadtxt(d / "gt.csv", delimiter=",", skiprows=1)
    src = TileSource(front_root / "tiles", meta["tiles"]["zoom"])
    from pureacl.geometry import mercator_mpp

    lat, lon = gt[0, 5], gt[0, 6]
    patch, _ = src.patch(lat, lon, 256, mercator_mpp(lat, 18, 2))
    tile = read_rgb_uint8(front_root / "satmap" / "2030_01_01" / "2030_01_01_drive_0000_sync" / "0000000000.png")
    centre = tile[128:384, 128:384].astype(float)
    assert np.abs(patch.astype(float) - centre).mean() < 6.0


def test_deterministic_and_resumable(front_root, tmp_path, small_conf):
    other = generate(tiny_conf(small_conf, "front", "64x24"), tmp_path / "again", progress=False)
    cmp = filecmp.dircmp(front_root, other)

    def same(c):
        assert not c.left_only and not c.right_only and not c.diff_files, (c.left, c.diff_files)
        for sub in c.subdirs.values():
            same(sub)

    same(cmp)
    # resume: drop one frame and one completion marker, regenerate, get identical bytes
    drive = "2030_01_01_drive_0000_sync"
    img = other / "raw_data" / "2030_01_01" / drive / "image_02" / "data" / "0000000001.png"
    img.unlink()
    (other / "logs" / drive / "DONE").unlink()
    generate(tiny_conf(small_conf, "front", "64x24"), other, progress=False)
    same(filecmp.dircmp(front_root, other))


def test_ford_layout_loads(tmp_path, small_conf):
    root = generate(tiny_conf(small_conf, "surround", "48x32"), tmp_path / "ford", progress=False)
    import yaml

    splits = yaml.safe_load((root / "splits.yaml").read_text())
    ds = FordCrossView(root, splits["test2"], {"sat_size": 128})
    assert len(ds) == 3
    s = ds[0]
    assert s["images"].shape == (4, 3, 32, 48)
    assert s["camera_names"] == ["FL", "RR", "SL", "SR"]
    heights = -s["T_cam2body"].t[:, 2]
    assert np.allclose(heights.numpy(), [1.55, 1.60, 1.52, 1.52], atol=1e-4)
    assert s["sat_image"].shape == (3, 128, 128)


def test_preview_montage(front_root):
    from pureacl.data.sample import read_rgb_uint8
    from pureacl.sim.preview import make_preview

    png = make_preview(front_root, n_frames=2)
    img = read_rgb_uint8(png)
    assert img.shape[0] > 400 and img.shape[1] > 800 and img.std() > 10


def test_cli_flags_map_to_config():
    import argparse

    from pureacl.sim.cli import build_conf, configure

    p = argparse.ArgumentParser()
    configure(p)
    conf = build_conf(p.parse_args(["--out", "x", "--towns", "3", "--frames-per-drive", "7", "--rig", "surround",
                                    "--seed", "5", "--size", "96x64", "gps.white_sigma_m=1.5"]))
    assert conf["splits"]["train_towns"] == 3 and conf["splits"]["frames_per_drive"] == 7
    assert conf["rig"] == "surround" and conf["seed"] == 5 and conf["size"] == "96x64"
    assert conf["gps"]["white_sigma_m"] == 1.5
    with pytest.raises(ValueError):
        build_conf(p.parse_args(["--out", "x", "gps.whit_sigma=1"]))
    shipped = build_conf(p.parse_args(["--config", "sim_default"]))
    assert shipped["splits"]["train_towns"] == 8 and shipped["rig"] == "front"


def test_map_truth_is_the_world_pose_shifted_by_the_recorded_misregistration(front_root, small_conf, tmp_path):
    d = front_root / "logs" / "2030_01_01_drive_0000_sync"
    meta = json.loads((d / "meta.json").read_text())
    shift = meta["map_shift_m"]
    assets = make_assets(tiny_conf(small_conf, "front", "64x24"), meta["town"])
    assert shift == pytest.approx(list(assets.map_shift_m()))
    assert 0 < float(np.hypot(*shift)) < 5 * small_conf["satellite"]["misregistration_m"]
    world = KittiCrossView(front_root, "train", {"sat_size": 128, "seed": 3})
    mapped = KittiCrossView(front_root, "train", {"sat_size": 128, "seed": 3, "truth": "map"})
    a, b = world[0], mapped[0]
    step = torch.tensor([shift[0], shift[1], 0.0])
    torch.testing.assert_close(b["T_gt"].data, a["T_gt"].data + step)
    torch.testing.assert_close(b["T_init"].data, a["T_init"].data + step)   # the same offset from the label
    torch.testing.assert_close(b["sat_image"], a["sat_image"])              # the same patch
    # an older world without the record: a clear error, then the backfill restores the very same values
    old = tmp_path / "old"
    shutil.copytree(front_root, old)
    for p in (old / "logs").glob("*/meta.json"):
        m = json.loads(p.read_text())
        m.pop("map_shift_m")
        p.write_text(json.dumps(m))
    with pytest.raises(FileNotFoundError, match="map_shift_m"):
        KittiCrossView(old, "train", {"sat_size": 128, "truth": "map"})[0]
    filled = backfill_map_shifts(old, progress=False)
    assert filled["2030_01_01_drive_0000_sync"] == pytest.approx(shift)
