"""The optional training terms: on-ground supervision of O, the pose-contrast (sharpness) term and the
descriptor InfoNCE."""

import math

import pytest
import torch

from pureacl.geometry import OrthoCamera
from pureacl.model import PureACL
from pureacl.model.backbone import LevelOutput
from pureacl.model.optimizer import LevelProblem
from pureacl.model.pureacl import descriptor_nce, ground_loss, wrong_poses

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


def _nce_problem(build, shuffle: bool, P: int = 120):
    """Keypoints whose ground features equal the satellite features at their true position (or, with
    ``shuffle``, at another keypoint's position)."""
    cam = OrthoCamera.centred(128, 128, 0.64, 0.0, 0.0, dtype=torch.float64)
    cam = OrthoCamera(cam.data[None])
    T_gt = torch.tensor([[0.7, -0.4, 0.1]], dtype=torch.float64)
    prob = build.known_problem(T_gt, cam, wavelength=3.0, D=16, P=P)
    if shuffle:
        prob = LevelProblem(prob.p3D_body, prob.valid, prob.f_grd[:, torch.randperm(P)], prob.w_grd, prob.sat)
    return prob, T_gt


def test_descriptor_nce_rewards_features_that_match_at_the_true_position(build):
    torch.manual_seed(0)
    good, T_gt = _nce_problem(build, shuffle=False)
    bad, _ = _nce_problem(build, shuffle=True)
    l_good = descriptor_nce(good, T_gt, 64, 0.1, 0.5)
    l_bad = descriptor_nce(bad, T_gt, 64, 0.1, 0.5)
    assert l_good.shape == (1,)
    assert float(l_good) < 1.0 < math.log(64) * 0.8 < float(l_bad)
    # under a wrong pose the same features no longer pick their own positions
    l_off = descriptor_nce(good, T_gt + torch.tensor([[2.0, 1.0, 0.2]], dtype=torch.float64), 64, 0.1, 0.5)
    assert float(l_off) > float(l_good) + 1.0


def test_descriptor_nce_drops_near_negatives_and_empty_samples(build):
    torch.manual_seed(0)
    prob, T_gt = _nce_problem(build, shuffle=False, P=40)
    # every pair is "near": no negatives remain, so each row's softmax is its positive alone
    assert float(descriptor_nce(prob, T_gt, 40, 0.1, 1e6)) == pytest.approx(0.0, abs=1e-9)
    none = LevelProblem(prob.p3D_body, torch.zeros_like(prob.valid), prob.f_grd, prob.w_grd, prob.sat)
    assert float(descriptor_nce(none, T_gt, 40, 0.1, 0.5)) == 0.0


def test_nce_term_enters_the_total_with_gradients(build):
    model = PureACL({**SMALL, "loss": {"nce_weight": 0.5}}).train()
    b = build.make_batch(seed=3)
    out = model.loss(model(b), b)
    assert {"nce", "nce/0", "nce/1", "nce/2"} <= set(out)
    assert float(out["nce"].detach()) > 0
    (out["nce"]).sum().backward()
    assert model.backbone.parameters().__next__().grad.abs().sum() > 0
