"""Training PureACL itself (tiny model, tiny flat-world data): CLI, checkpoints, exact resume."""

import sys
from pathlib import Path

import pytest
import torch

from pureacl.cli import main
from pureacl.model import load_model, read_checkpoint
from pureacl.train import components

sys.path.insert(0, str(Path(__file__).parent))
from tiny_data import make_tiny_kitti  # noqa: E402

MODEL = ["model.backbone.encoder_channels=[8,16,16,16]", "model.backbone.feature_dims=[8,8,8]",
         "model.keypoints.num_per_camera=32"]


def _args(root, out, steps=4):
    return ["train", "--config", "train_cpu", f"data.root={root}", f"output.dir={out}", f"train.max_steps={steps}",
            "train.batch_size=2", "train.checkpoint_every=2", "train.log_every=1", "train.progress=false",
            "train.threads=1", "optim.warmup_steps=1", "data.conf.sat_size=192", *MODEL]


@pytest.fixture(scope="module")
def root(tmp_path_factory):
    return make_tiny_kitti(tmp_path_factory.mktemp("tiny_train"), frames=4)


class Stop(Exception):
    pass


def test_train_resume_exact(root, tmp_path, monkeypatch):
    assert main(_args(root, tmp_path / "ref")) == 0
    ref = read_checkpoint(tmp_path / "ref" / "checkpoint_0000004.pt")

    real = components.build_dataset
    count = {"n": 0}

    def failing(data_conf, split, overrides=None):
        ds = real(data_conf, split, overrides)
        get = ds.__getitem__

        class Failing(type(ds)):
            def __getitem__(self, i):
                count["n"] += 1
                if count["n"] > 3 * 2:  # dies loading step 4, after the step-2 checkpoint and step 3
                    raise Stop
                return get(i)

        ds.__class__ = Failing
        return ds

    monkeypatch.setattr(components, "build_dataset", failing)
    with pytest.raises(Stop):
        main(_args(root, tmp_path / "run"))
    monkeypatch.setattr(components, "build_dataset", real)
    assert sorted(p.name for p in (tmp_path / "run").glob("checkpoint_*.pt")) == ["checkpoint_0000002.pt"]
    assert main(_args(root, tmp_path / "run")) == 0
    got = read_checkpoint(tmp_path / "run" / "checkpoint_0000004.pt")
    for k, v in ref["state_dict"].items():
        assert torch.equal(v, got["state_dict"][k]), k
    assert got["extra"]["step"] == 4 and got["extra"]["train_conf"]["train"]["max_steps"] == 4
    # the checkpoint alone rebuilds the model, and training changed it
    model = load_model(tmp_path / "run" / "checkpoint_0000004.pt")
    assert model.conf["keypoints"]["num_per_camera"] == 32
    log = (tmp_path / "run" / "log.csv").read_text().splitlines()
    assert log[0].startswith("step,epoch,lr") and "loss/reproj" in log[0] and len(log) == 5
