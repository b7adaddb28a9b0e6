"""benchmarks.feature_quality: overrides are model.* or data.*, anywhere on the command line; others are refused."""

import pytest

from benchmarks import feature_quality


def test_an_override_outside_model_and_data_is_refused_before_anything_loads(capsys):
    with pytest.raises(SystemExit):
        feature_quality.main(["no_such.pt", "no_such_dataset", "--layout", "kitti", "optimizer.iterations=3"])
    assert "must start with model. or data." in capsys.readouterr().err


def test_data_overrides_reach_the_dataset(monkeypatch):
    seen = {}

    def fake_dataset(root, layout, split, extra, conf, overrides=None):
        seen["data"] = overrides
        raise RuntimeError("stop")

    monkeypatch.setattr(feature_quality, "load_for_eval", lambda path, model_over: (seen.update(model=model_over), {}))
    monkeypatch.setattr(feature_quality, "eval_dataset", fake_dataset)
    with pytest.raises(RuntimeError, match="stop"):   # options before and after the overrides both parse
        feature_quality.main(["ck.pt", "ds", "model.keypoints.num_per_camera=512", "--layout", "kitti",
                              "data.truth=map", "--max-frames", "5"])
    assert seen["model"] == {"keypoints": {"num_per_camera": 512}}
    assert seen["data"] == {"masks": True, "truth": "map"}
