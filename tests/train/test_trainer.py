import copy

import pytest
import torch

from pureacl.config import merge_strict
from pureacl.train.sampling import ResumableBatchSampler
from pureacl.train.trainer import DEFAULT_TRAIN_CONF, latest_checkpoint, lr_factor, train


def _conf(out_dir, **train):
    t = {"batch_size": 4, "max_steps": 8, "checkpoint_every": 2, "log_every": 1, "progress": False,
         "keep_checkpoints": 10}
    t.update(train)
    return merge_strict(DEFAULT_TRAIN_CONF, {"train": t, "output": {"dir": str(out_dir)},
                                             "optim": {"lr": 0.01, "warmup_steps": 2}})


def test_sampler_order_resumes_and_partitions():
    full = list(ResumableBatchSampler(10, 2, seed=3, start_step=0, num_steps=12))
    tail = list(ResumableBatchSampler(10, 2, seed=3, start_step=7, num_steps=5))
    assert tail == full[7:]
    assert {i for _, i in sum(full[:5], [])} == set(range(10))  # one epoch = a permutation
    assert full[5][0][0] == 1 and full[0][0][0] == 0  # epoch tags
    r0 = list(ResumableBatchSampler(10, 2, seed=3, start_step=0, num_steps=2, rank=0, world_size=2))
    r1 = list(ResumableBatchSampler(10, 2, seed=3, start_step=0, num_steps=2, rank=1, world_size=2))
    assert not ({i for b in r0 for _, i in b} & {i for b in r1 for _, i in b})


def test_lr_schedule_pure():
    conf = {"warmup_steps": 2, "schedule": "cosine", "final_lr_factor": 0.1}
    assert lr_factor(0, conf, 10) == pytest.approx(0.5)
    assert lr_factor(2, conf, 10) == pytest.approx(1.0)
    assert lr_factor(10, conf, 10) == pytest.approx(0.1)


class Interrupt(Exception):
    pass


def test_resume_matches_uninterrupted(tmp_path, fakes):
    ref_hooks = fakes.fake_hooks()
    ref = train(_conf(tmp_path / "ref"), ref_hooks)
    ref_state = torch.load(ref, weights_only=False)["model"]

    # interrupted run: the dataset fails while loading the batch of step 6 (after the step-4 checkpoint)
    hooks = fakes.fake_hooks()
    base_build = hooks.build_dataset
    calls = {"n": 0}

    def failing(conf, split):
        ds = base_build(conf, split)
        get = ds.__getitem__

        class Wrapped(type(ds)):
            def __getitem__(self, i):
                calls["n"] += 1
                if calls["n"] > 5 * 4:
                    raise Interrupt
                return get(i)

        w = copy.copy(ds)
        w.__class__ = Wrapped
        return w

    hooks.build_dataset = failing
    with pytest.raises(Interrupt):
        train(_conf(tmp_path / "run"), hooks)
    assert latest_checkpoint(tmp_path / "run").name == "checkpoint_0000004.pt"
    final = train(_conf(tmp_path / "run"), fakes.fake_hooks())
    state = torch.load(final, weights_only=False)["model"]
    for k in ref_state:
        assert torch.equal(ref_state[k], state[k]), k
    # the CSV log holds every step exactly once: rows after the resumed checkpoint were dropped
    steps = [int(line.split(",")[0]) for line in (tmp_path / "run" / "log.csv").read_text().splitlines()[1:]]
    assert steps == list(range(1, 9))


def test_resume_differs_without_rng_restore(tmp_path, fakes):
    """Sanity check that the comparison above can fail: another seed gives other parameters."""
    a = torch.load(train(_conf(tmp_path / "a", max_steps=4), fakes.fake_hooks()), weights_only=False)["model"]
    b = torch.load(train(_conf(tmp_path / "b", max_steps=4, seed=1), fakes.fake_hooks()), weights_only=False)["model"]
    assert not torch.equal(a["lin.weight"], b["lin.weight"])


def test_stop_at_step_keeps_schedule(tmp_path, fakes):
    """Stopping at step k of an n-step run, then resuming, equals the uninterrupted n-step run."""
    ref = torch.load(train(_conf(tmp_path / "ref", max_steps=6), fakes.fake_hooks()), weights_only=False)
    stopped = train(_conf(tmp_path / "run", max_steps=6, stop_at_step=3), fakes.fake_hooks())
    assert stopped.name == "checkpoint_0000003.pt"
    state = torch.load(stopped, weights_only=False)
    assert state["extra"]["scheduler"]["last_epoch"] == 3
    final = torch.load(train(_conf(tmp_path / "run", max_steps=6), fakes.fake_hooks()), weights_only=False)
    for k in ref["model"]:
        assert torch.equal(ref["model"][k], final["model"][k])
