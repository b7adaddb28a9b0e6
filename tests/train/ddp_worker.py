"""Run by ``torchrun --nproc_per_node=2`` from test_ddp.py: trains the fake model with DDP (gloo)."""

import os
import sys
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).parent))
from conftest import load_fakes  # noqa: E402

from pureacl.config import merge_strict  # noqa: E402
from pureacl.train.trainer import DEFAULT_TRAIN_CONF, train  # noqa: E402

out = Path(sys.argv[1])
conf = merge_strict(DEFAULT_TRAIN_CONF, {
    "train": {"batch_size": 2, "max_steps": 6, "checkpoint_every": 3, "log_every": 1, "progress": False,
              "device": "cpu"},
    "optim": {"lr": 0.01}, "output": {"dir": str(out / "run")}})
fakes = load_fakes()
hooks = fakes.fake_hooks()
seen = []
build = hooks.build_dataset


def recording(conf, split):
    ds = build(conf, split)
    get = ds.__getitem__

    class Rec(type(ds)):
        def __getitem__(self, i):
            seen.append(i)
            return get(i)

    ds.__class__ = Rec
    return ds


hooks.build_dataset = recording
model_holder = {}
orig_build_model = hooks.build_model


def keep_model(conf):
    m = orig_build_model(conf)
    model_holder["m"] = m
    return m


hooks.build_model = keep_model
train(conf, hooks)
rank = int(os.environ["RANK"])
torch.save({"params": model_holder["m"].state_dict(), "seen": seen}, out / f"rank{rank}.pt")
