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
