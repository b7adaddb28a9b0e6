"""The optional training terms: on-ground supervision of O and the pose-contrast (sharpness) term."""

import math

import pytest
import torch

from pureacl.model import PureACL
from pureacl.model.backbone import LevelOutput
from pureacl.model.pureacl import ground_loss, wrong_poses

SMALL = {"backbone": {"encoder_channels": [8, 8, 16, 16]}, "keypoints": {"num_per_camera": 64}}


def test_wrong_poses_lie_in_the_band():
    T = torch.tensor([[3.0, -2.0, 0.4], [0.0, 0.0, -1.0]])
    for Tk in wrong_poses(T, 50, 1.0, 5.0, math.radians(10)):
        d = (Tk[:, :2] - T[:, :2]).norm(dim=-1)
        assert bool(((d >= 1.0 - 1e-6) & (d <= 5.0 + 1e-6)).all())
        assert bool(((Tk[:, 2] - T[:, 2]).abs() <= math.radians(10) + 1e-6).all())


def _levels(O_values):
    return [LevelOutput(torch.zeros(2, 4, *o.shape[-2:]), torch.ones_like(o), o) for o in O_values]


def test_ground_loss_rewards_O_that_matches_the_mask_and_ignores_unknown():
    mask = torch.zeros(2, 1, 8, 16, dtype=torch.int8)
    mask[:, :, 4:] = 1                       # lower half is ground
    mask[1] = -1                             # sample 1: no mask at all
    good = torch.where(torch.arange(8)[:, None] >= 4, 0.9, 0.1).expand(2, 8, 16).clone()
    bad = 1 - good
    l_good, l_bad = ground_loss(_levels([good]), mask), ground_loss(_levels([bad]), mask)
    assert l_good.shape == (2,) and float(l_good[0]) < 0.2 < float(l_bad[0])
    assert float(l_good[1]) == 0.0 and float(l_bad[1]) == 0.0  # unknown pixels carry no loss
    coarse = good[:, ::2, ::2].contiguous()  # a coarser level: the mask is resampled to it
    assert float(ground_loss(_levels([coarse]), mask)[0]) == pytest.approx(float(l_good[0]), rel=1e-5)


def test_contrast_and_ground_terms_enter_the_total_with_gradients(build):
    conf = {**SMALL, "loss": {"contrast_weight": 1.0, "ground_weight": 0.5}}
    model = PureACL(conf).train()
    b = build.make_batch(seed=2)
    b["ground_mask"] = (torch.rand(1, 1, 96, 320) > 0.5).to(torch.int8)
    pred = model(b)
    out = model.loss(pred, b)
    assert {"contrast", "contrast/0", "contrast/2", "ground"} <= set(out)
    base = PureACL(SMALL).train()
    base.load_state_dict(model.state_dict())
    torch.manual_seed(0)
    ref = base.loss(base(b), b)
    expected = ref["total"] + out["contrast"] + 0.5 * out["ground"]
    torch.testing.assert_close(out["total"], expected, rtol=1e-4, atol=1e-5)
    out["total"].sum().backward()
    assert model.backbone.parameters().__next__().grad.abs().sum() > 0
