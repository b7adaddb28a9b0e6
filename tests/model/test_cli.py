"""`pureacl localize` on a one-frame KITTI-layout dataset written with the data package's writer."""

import json

import numpy as np
import torch

from pureacl.cli import main
from pureacl.model import PureACL, save_checkpoint


def test_localize_cli_writes_png_and_json(tmp_path, capsys, one_frame_kitti):
    one_frame_kitti(tmp_path / "kitti", 640, 192, seed=0)
    torch.manual_seed(0)  # an untrained model: one LM iteration per level keeps the estimate near the patch
    model = PureACL({"backbone": {"encoder_channels": [8, 8, 16, 16]}, "optimizer": {"iterations": 1}})
    data_conf = {"image_size": [320, 96], "sat_mpp": 0.32}
    ckpt = save_checkpoint(tmp_path / "m.pt", model, extra={"train_conf": {"data": {"conf": data_conf}}})
    out = tmp_path / "out"
    rc = main(["localize", "--dataset", str(tmp_path / "kitti"), "--layout", "kitti", "--index", "0",
               "--out", str(out), "--checkpoint", str(ckpt)])
    assert rc == 0
    text = capsys.readouterr().out
    assert "estimated" in text and "true" in text and "1-sigma" in text
    png = out / "localize_kitti_000000.png"
    assert png.exists() and png.stat().st_size > 10_000
    summary = json.loads((out / "localize_kitti_000000.json").read_text())
    assert torch.tensor(summary["cov_map"]).shape == (3, 3) and summary["quality"]["num_points"] > 0
    assert summary["quality"]["iterations"] <= 3 and summary["initial"][:2] == [0.0, 0.0]


def test_localize_goes_through_the_frame_localizer_with_the_samples_patch(tmp_path, one_frame_kitti):
    """`pureacl localize`'s path (the one frame localizer on a dataset sample) gives the direct model call's pose,
    to the uint8 quantisation of the satellite patch."""
    from pureacl.data.kitti import KittiCrossView
    from pureacl.data.sample import collate
    from pureacl.model import FrameLocalizer, localize
    from pureacl.model.frame import FixedPatch, images_from_sample, rig_from_sample

    W, H = 320, 96
    K = one_frame_kitti(tmp_path / "kitti", W, H, seed=1)
    sample = KittiCrossView(tmp_path / "kitti", "test", {"seed": 0})[0]
    rig = rig_from_sample(sample)
    assert rig.names == sample["camera_names"] and rig.size[rig.names[0]] == (W, H)
    assert np.allclose(rig.K[rig.names[0]], K)
    ims = images_from_sample(sample)
    assert ims[rig.names[0]].dtype == np.uint8 and ims[rig.names[0]].shape == (H, W, 3)
    torch.manual_seed(0)
    model = PureACL({"backbone": {"encoder_channels": [8, 8, 16, 16]}, "optimizer": {"iterations": 2}}).eval()
    fix = FrameLocalizer(model, rig, FixedPatch(sample["sat_image"], sample["sat_camera"])).localize(
        ims, sample["T_init"].data.double().numpy())
    b = collate([sample])
    with torch.inference_mode():
        ref = localize(model, b["images"], b["cameras"], b["T_cam2body"], b["sat_image"], b["sat_camera"],
                       b["T_init"])
    assert np.allclose(fix.pose, ref.pose.data[0].double().numpy(), atol=5e-3)
    assert np.allclose(fix.cov_map, ref.cov_map[0].double().numpy(), rtol=0.05, atol=1e-6)
