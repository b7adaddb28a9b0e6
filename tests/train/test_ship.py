import json

import torch

from pureacl.model import PureACL, load_model, save_checkpoint
from pureacl.train.ship import ship


def test_ship_slim_checkpoint_and_sidecar(tmp_path):
    model = PureACL({"backbone": {"encoder_channels": [8, 8, 8, 8], "feature_dims": [8, 8, 8]}})
    model.cov_scale.fill_(2.5)
    src = save_checkpoint(tmp_path / "c.pt", model, extra={"step": 7, "optimizer": {"big": torch.zeros(10000)},
                                                           "rng": {}, "train_conf": {"data": {"root": "x"}}})
    out = ship(src, "front", tmp_path / "w", {"commands": ["pureacl train --config train_cpu"]})
    assert out.name == "pureacl_front.pt"
    assert out.stat().st_size < src.stat().st_size
    ck = torch.load(out, weights_only=False)
    assert "optimizer" not in ck["extra"] and ck["extra"]["step"] == 7
    side = json.loads(out.with_suffix(".json").read_text())
    assert side["cov_scale"] == 2.5 and side["steps"] == 7 and side["commands"] == ["pureacl train --config train_cpu"]
    assert {"hardware", "git", "train_conf", "model_conf"} <= set(side)
    assert float(load_model(out).cov_scale) == 2.5


def test_add_tracking_copies_only_the_tracking_model_into_shipped_weights(tmp_path):
    import pytest

    from pureacl.train.ship import add_tracking

    tiny = {"backbone": {"encoder_channels": [8, 8, 8, 8], "feature_dims": [8, 8, 8]}}
    torch.manual_seed(0)
    model = PureACL(tiny)
    model.cov_scale.fill_(2.5)
    out = ship(save_checkpoint(tmp_path / "c.pt", model), "front", tmp_path / "w",
               {"commands": ["train"], "licence": {"weights": "CC BY-SA 4.0"}})
    model.conf["uncertainty_tracking"] = {**dict(model.conf["uncertainty_tracking"]), "enabled": True,
                                          "cov_scale": 0.5, "prior_ranges": [1.0, 1.0, 2.0]}
    cal = save_checkpoint(tmp_path / "cal.pt", model, extra={"calibration_tracking": {"test": {"mean_nees": 3.0}}})
    assert add_tracking(cal, "front", tmp_path / "w", "calibrate --as tracking") == out
    shipped = load_model(out)
    assert float(shipped.cov_scale) == 2.5 and shipped.conf["uncertainty_tracking"]["cov_scale"] == 0.5
    side = json.loads(out.with_suffix(".json").read_text())
    assert side["commands"] == ["train", "calibrate --as tracking"] and side["licence"] == {"weights": "CC BY-SA 4.0"}
    assert side["calibration_tracking"] == {"test": {"mean_nees": 3.0}}
    other = PureACL(tiny)                       # another network: refused
    other.conf["uncertainty_tracking"] = model.conf["uncertainty_tracking"]
    with pytest.raises(ValueError, match="not the network"):
        add_tracking(save_checkpoint(tmp_path / "other.pt", other), "front", tmp_path / "w")
    with pytest.raises(ValueError, match="no enabled uncertainty_tracking"):
        add_tracking(tmp_path / "c.pt", "front", tmp_path / "w")


def test_tracking_yaw_var_scale_is_set_in_the_shipped_weights(tmp_path):
    import pytest

    from pureacl.train.ship import main, set_tracking_yaw_var_scale

    tiny = {"backbone": {"encoder_channels": [8, 8, 8, 8], "feature_dims": [8, 8, 8]}}
    model = PureACL(tiny)
    out = ship(save_checkpoint(tmp_path / "c.pt", model), "front", tmp_path / "w", {"commands": ["train"]})
    with pytest.raises(ValueError, match="no enabled tracking"):
        set_tracking_yaw_var_scale("front", 0.1, tmp_path / "w")
    model.conf["uncertainty_tracking"] = {**dict(model.conf["uncertainty_tracking"]), "enabled": True}
    cal = save_checkpoint(tmp_path / "cal.pt", model)
    before = {k: v.clone() for k, v in load_model(out).state_dict().items()}
    from pureacl.train.ship import add_tracking

    add_tracking(cal, "front", tmp_path / "w")
    assert main(["--rig", "front", "--out-dir", str(tmp_path / "w"), "--tracking-yaw-var-scale", "0.1",
                 "--command", "loop_fixes"]) == 0
    shipped = load_model(out)
    assert shipped.conf["uncertainty_tracking"]["yaw_var_scale"] == 0.1
    assert all(torch.equal(before[k], v) for k, v in shipped.state_dict().items())
    side = json.loads(out.with_suffix(".json").read_text())
    assert side["commands"][-1] == "loop_fixes" and side["model_conf"]["uncertainty_tracking"]["yaw_var_scale"] == 0.1
    with pytest.raises(ValueError, match="> 0"):
        set_tracking_yaw_var_scale("front", 0.0, tmp_path / "w")
