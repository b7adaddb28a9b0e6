"""One input contract: the checkpoint records the input it was trained at; every path resizes to it.

The real-frame tests use the KITTI raw sample (``$PUREACL_KITTI_SAMPLE``, default
../shared/data/kitti_raw_sample) and skip cleanly without it.
"""

import numpy as np
import pytest
import torch

from pureacl.data.kitti import KittiDrive, load_calib, raw_root
from pureacl.data.sample import read_rgb_uint8, resize_images, rgb_to_tensor
from pureacl.geometry import Camera, GeoOrigin, OrthoCamera, Pose2
from pureacl.model import (
    CameraRig,
    FrameLocalizer,
    PureACL,
    SatellitePatches,
    load_model,
    localize,
    native_patch,
    save_checkpoint,
)
from pureacl.paths import kitti_sample_dir

SMALL = {"backbone": {"encoder_channels": [8, 8, 16, 16]}, "keypoints": {"num_per_camera": 64}}
KITTI = kitti_sample_dir()
DATE, DRIVE = "2011_09_26", "2011_09_26_drive_0009_sync"
needs_kitti = pytest.mark.skipif(not (KITTI / DATE).is_dir(), reason=f"KITTI raw sample not found at {KITTI}")


def test_training_records_the_input_and_the_checkpoint_keeps_it(build, tmp_path):
    model = PureACL(SMALL).train()
    b = build.make_batch(W=160, H=48, S=128)
    model(b)
    # recorded from a float32 camera, yet exactly the configured 0.32 (patch sizes are compared exactly)
    assert model.conf["input"] == {"image_size": [160, 48], "sat_size": 128, "sat_mpp": 0.32}
    path = save_checkpoint(tmp_path / "m.pt", model)
    assert load_model(path).image_size == (160, 48)
    assert native_patch(path) == (128, 0.32)
    model(build.make_batch(W=320, H=96, S=256))  # later batches never overwrite the record
    assert model.conf["input"]["image_size"] == [160, 48]


def test_model_resizes_other_sizes_and_scales_K(build):
    model = PureACL({**SMALL, "input": {"image_size": [160, 48]}}).eval()
    big = build.make_batch(W=320, H=96, seed=3)
    args = (big["T_cam2body"], big["sat_image"], big["sat_camera"], big["T_init"])
    small_images = resize_images(big["images"].flatten(0, 1), (160, 48)).reshape(1, 1, 3, 48, 160)
    small_cams = big["cameras"].resize(160, 48)
    r_big = localize(model, big["images"], big["cameras"], *args, diagnostics=True)
    r_small = localize(model, small_images, small_cams, *args, diagnostics=True)
    assert r_big.diagnostics["C"].shape[-2:] == (24, 80)  # finest level at stride 2 of 160x48
    torch.testing.assert_close(r_big.pose.data, r_small.pose.data)
    torch.testing.assert_close(r_big.cov_map, r_small.cov_map)
    # without a recorded size nothing is resized
    free = PureACL(SMALL).eval()
    free.load_state_dict(model.state_dict())
    assert localize(free, big["images"], big["cameras"], *args, diagnostics=True).diagnostics["C"].shape[-2:] \
        == (48, 160)


def test_loader_and_model_share_one_resize():
    rgb = np.random.default_rng(0).integers(0, 256, (375, 1242, 3), dtype=np.uint8)
    via_loader = rgb_to_tensor(rgb, (320, 96))
    via_model = resize_images(rgb_to_tensor(rgb)[None], (320, 96))[0]
    torch.testing.assert_close(via_loader, via_model)
    with pytest.raises(ValueError, match="positive"):
        resize_images(via_model[None], (0, 96))


class TextureTiles:
    """A north-up map with a smooth random texture: pixel (u, v) of a patch shows ENU (E, N)."""

    def patch(self, lat, lon, size_px, mpp, origin=None):
        e0, n0, _ = origin.to_enu(lat, lon)
        cam = OrthoCamera.centred(size_px, size_px, mpp, float(e0), float(n0), dtype=torch.float64)
        v, u = np.mgrid[0:size_px, 0:size_px].astype(np.float64)
        E, N = e0 + (u - (size_px - 1) / 2) * mpp, n0 - (v - (size_px - 1) / 2) * mpp
        img = np.stack([np.sin(E / 3.0 + c) * np.cos(N / 5.0 - c) for c in range(3)], -1)
        return ((img + 1) * 127.5).astype(np.uint8), cam


def _kitti_rig(calib) -> CameraRig:
    T = calib.T_cam2body(1.65)
    T44 = np.eye(4)
    T44[:3, :3], T44[:3, 3] = T.R.double().numpy(), T.t.double().numpy()
    return CameraRig(["front"], {"front": calib.K}, {"front": calib.image_size}, {"front": T44})


@needs_kitti
def test_frame_localizer_takes_a_real_full_size_kitti_frame():
    calib = load_calib(KITTI / DATE)
    rgb = read_rgb_uint8(KittiDrive(raw_root(KITTI), DATE, DRIVE).image_path(10))
    assert rgb.shape == (375, 1242, 3)
    model = load_model(rig="front")
    assert model.image_size == (320, 96)
    origin = GeoOrigin(48.98, 8.39)
    frame = FrameLocalizer(model, _kitti_rig(calib), SatellitePatches(TextureTiles(), origin, 256, 0.32))
    T0 = np.array([1.0, -2.0, 0.3])
    fix = frame.localize({"front": rgb}, T0, diagnostics=True)
    assert fix.pose.shape == (3,) and fix.cov_map.shape == (3, 3) and isinstance(fix.converged, bool)
    assert np.all(np.isfinite(fix.pose)) and np.allclose(fix.cov_map, fix.cov_map.T)
    assert fix.result.diagnostics["C"].shape[-2:] == (48, 160)  # the model ran at its own 320x96
    # the same frame pre-resized by the loaders' function, with K scaled alike: the same answer
    cam = Camera.from_K(calib.K, 1242, 375, dtype=torch.float32).resize(320, 96)
    sat, sat_cam = frame.patches.patch(1.0, -2.0)
    res = localize(model, rgb_to_tensor(rgb, (320, 96))[None], cam[None], frame.T_cam2body,
                   rgb_to_tensor(sat), sat_cam.to("cpu", torch.float32), Pose2(torch.tensor(T0, dtype=torch.float32)))
    np.testing.assert_allclose(fix.pose, res.pose.data[0].double().numpy(), atol=1e-4)
    with pytest.raises(ValueError, match="calibration"):
        frame.localize({"front": rgb[:, :1000]}, T0)
    with pytest.raises(KeyError, match="front"):
        frame.localize({"left": rgb}, T0)


@pytest.fixture(scope="module")
def real_kitti_layout(tmp_path_factory):
    """Two real 1242x375 KITTI frames with their real calibration and OXTS, and a textured satmap."""
    from pureacl.data.kitti import KittiLayoutWriter, write_split
    from pureacl.geometry import mercator_mpp

    if not (KITTI / DATE).is_dir():
        pytest.skip(f"KITTI raw sample not found at {KITTI}")
    root = tmp_path_factory.mktemp("real_kitti")
    calib = load_calib(KITTI / DATE)
    drv = KittiDrive(raw_root(KITTI), DATE, DRIVE)
    stamps = drv.image_stamps()
    with KittiLayoutWriter(root, DATE, DRIVE, calib.K, calib.image_size, calib.T_cam2body(1.65), 1.65) as w:
        for i, frame in enumerate((10, 30)):
            oxts = drv.oxts(frame)
            origin = GeoOrigin(float(oxts[0]), float(oxts[1]))
            sat, _ = TextureTiles().patch(float(oxts[0]), float(oxts[1]), 512, mercator_mpp(float(oxts[0]), 18, 2),
                                          origin)
            w.add_frame(i, read_rgb_uint8(drv.image_path(frame)), oxts, float(stamps[frame]), sat)
    write_split(root, "test", [f"{DATE}/{DRIVE}/{i:010d}.png 0.4 -0.6 0.5" for i in range(2)])
    return root


def test_eval_feeds_full_size_frames_through_the_model_size(real_kitti_layout):
    from pureacl.model.api import checkpoint_path
    from pureacl.train.evaluate import run_model
    from pureacl.train.studies import DEFAULT_EVAL_CONF, eval_dataset, load_for_eval

    model, extra = load_for_eval(checkpoint_path(None, "front"))
    conf = {**DEFAULT_EVAL_CONF, "progress": False}
    native = eval_dataset(real_kitti_layout, "kitti", "test", extra, conf)
    assert native[0]["images"].shape[-2:] == (375, 1242)  # the loader keeps the full frame...
    pre = eval_dataset(real_kitti_layout, "kitti", "test", extra, conf, overrides={"image_size": [320, 96]})
    r_native, r_pre = run_model(model, native, 2, False), run_model(model, pre, 2, False)
    # ... and the model sees exactly what a loader resized to its training size would give it
    torch.testing.assert_close(r_native.T_est.data, r_pre.T_est.data, atol=1e-4, rtol=0)


def test_localize_cli_on_a_real_full_size_frame(real_kitti_layout, tmp_path, capsys):
    import json

    from pureacl.cli import main

    out = tmp_path / "out"
    assert main(["localize", "--dataset", str(real_kitti_layout), "--layout", "kitti", "--index", "1",
                 "--out", str(out)]) == 0
    summary = json.loads((out / "localize_kitti_000001.json").read_text())
    est = np.asarray(summary["estimate"])
    assert np.all(np.isfinite(est)) and summary["quality"]["num_points"] > 16
