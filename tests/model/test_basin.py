"""The coarsest-level basin search: the dense cost agrees with the LM's cost, finds the true basin
from a prior metres away, and its landscape statistics tell a unique minimum from an ambiguous one."""

import math

import pytest
import torch

from pureacl.geometry import OrthoCamera
from pureacl.model import PureACL
from pureacl.model.optimizer import LMSettings, basin_search, evaluate_cost, grid_costs, pose_grid
from pureacl.model.pureacl import INLIER_FEATURES, inlier_features

ST = LMSettings("cauchy", 0.25, 4, True, 1e-4, 1e-5)


def sat_cam(B: int, dtype=torch.float64) -> OrthoCamera:
    """A coarsest level: 32 px at 2.56 m/px (256 px at 0.32 m/px, stride 8)."""
    return OrthoCamera(OrthoCamera.centred(32, 32, 2.56, 0.0, 0.0, dtype=dtype).data.expand(B, 7).clone())


@pytest.mark.parametrize("grad_mode", ["central", "bilinear"])
def test_grid_costs_equal_the_lm_cost(build, grad_mode):
    T_gt = torch.tensor([[1.0, -2.0, 0.2], [0.5, 0.5, -0.1]], dtype=torch.float64)
    prob = build.known_problem(T_gt, sat_cam(2), 20.0, P=60, grad_mode=grad_mode)
    poses = pose_grid(T_gt, 3.0, 1.5, 0.1, 0.05)
    assert poses.shape == (2, 5 * 5 * 5, 3)
    costs, n = grid_costs(prob, poses, ST)
    for g in (0, 31, 62, 124):
        c, m = evaluate_cost(prob, poses[:, g], ST)
        torch.testing.assert_close(costs[:, g], c)
        assert torch.equal(n[:, g], m)


def test_basin_search_finds_the_true_basin_from_metres_away(build):
    T_gt = torch.tensor([[2.0, -1.0, 0.1]], dtype=torch.float64)
    prob = build.known_problem(T_gt, sat_cam(1), 25.0, D=16, P=200)
    T_init = T_gt + torch.tensor([[4.6, -3.8, 0.2]], dtype=torch.float64)
    b = basin_search(prob, T_init, ST, xy_m=6.0, xy_step_m=1.0, yaw_rad=math.radians(15),
                     yaw_step_rad=math.radians(2.5))
    err = b.T_best - T_gt
    assert float(err[0, :2].norm()) < 1.0 and abs(float(err[0, 2])) < math.radians(2.5)
    assert float(b.margin[0]) > 0.5                   # a unique minimum: a clear gap to any other basin
    assert float(b.cov[0, 0, 0] + b.cov[0, 1, 1]) < 1.0  # and a tight landscape around it


def test_an_ambiguous_landscape_gives_a_long_ellipse(build):
    # features that vary only east-west: along north every pose costs the same
    T_gt = torch.tensor([[0.0, 0.0, 0.0]], dtype=torch.float64)
    prob = build.known_problem(T_gt, sat_cam(1), 20.0, D=1, P=200)
    cam = prob.sat.camera
    h, w = 32, 32
    v, u = torch.meshgrid(torch.arange(h, dtype=torch.float64), torch.arange(w, dtype=torch.float64), indexing="ij")
    EN = cam.image2world(torch.stack([u.reshape(-1), v.reshape(-1)], -1)[None])
    feat = torch.sin(EN[..., 0] * 2 * math.pi / 20.0).reshape(1, 1, h, w)
    from pureacl.geometry import Pose2, project_ground_to_sat
    from pureacl.model.keypoints import sample_maps
    from pureacl.model.optimizer import make_sat_level

    ones = torch.ones(1, h, w, dtype=torch.float64)
    prob.sat = make_sat_level(feat, ones, ones, cam)
    prob.f_grd = sample_maps(feat, project_ground_to_sat(Pose2(T_gt), prob.p3D_body, cam))
    b = basin_search(prob, T_gt, ST, xy_m=5.0, xy_step_m=1.0, yaw_rad=0.0, yaw_step_rad=0.0)
    assert float(b.margin[0]) < 0.05                  # another basin as good as the best
    assert float(b.cov[0, 1, 1]) > 4 * float(b.cov[0, 0, 0])  # elongated along north


def test_model_basin_option_and_inlier_features(build):
    conf = {"backbone": {"encoder_channels": [8, 8, 16, 16]}, "keypoints": {"num_per_camera": 64},
            "optimizer": {"basin": {"enabled": True, "xy_m": 3.0, "xy_step_m": 1.5, "yaw_deg": 5.0,
                                    "yaw_step_deg": 5.0}},
            "uncertainty": {"basin_weight": 2.0, "inlier_coef": [0.1] * len(INLIER_FEATURES), "inlier_bias": -0.2}}
    model = PureACL(conf).eval()
    b = build.make_batch(seed=4)
    with torch.no_grad():
        pred = model(b)
    q = pred["quality"]
    assert {"basin_margin", "basin_sigma_m", "lm_sigma_m", "inlier_prob"} <= set(q)
    x = inlier_features(q)
    assert x.shape == (1, len(INLIER_FEATURES)) and bool(torch.isfinite(x).all())
    torch.testing.assert_close(q["inlier_prob"], torch.sigmoid(x.sum(-1) * 0.1 - 0.2))
    no_basin = PureACL({**conf, "optimizer": {"basin": {"enabled": False}}}).eval()
    no_basin.load_state_dict(model.state_dict())
    with torch.no_grad():
        plain = no_basin(b)
    assert "inlier_prob" not in plain["quality"] and plain["basin"] is None
    # the basin's spread is added to the LM's covariance with the calibrated weight
    extra = pred["cov_map"] - 2.0 * pred["basin"].cov.to(pred["cov_map"])
    assert bool(torch.isfinite(extra).all())
    # the heteroscedastic form scales (Σ_LM + b Σ_basin) by exp(coef . features + bias) per frame
    coef = [0.05 * (i + 1) for i in range(len(INLIER_FEATURES))]
    scaled = PureACL({**conf, "uncertainty": {**conf["uncertainty"], "scale_coef": coef, "scale_bias": 0.3}}).eval()
    scaled.load_state_dict(model.state_dict())
    with torch.no_grad():
        sp = scaled(b)
    s = torch.exp(x @ torch.tensor(coef, dtype=x.dtype) + 0.3)
    s = s.to(sp["cov_map"].dtype)
    torch.testing.assert_close(sp["quality"]["cov_inflation"], s)
    torch.testing.assert_close(sp["cov_map"], pred["cov_map"] * s[:, None, None])
    assert "cov_inflation" not in q


def test_basin_start_prior_runs_the_lm_from_the_prior_and_keeps_the_basin_features(build):
    conf = {"backbone": {"encoder_channels": [8, 8, 16, 16]}, "keypoints": {"num_per_camera": 64},
            "optimizer": {"basin": {"enabled": True, "xy_m": 3.0, "xy_step_m": 1.5, "yaw_deg": 5.0,
                                    "yaw_step_deg": 5.0}}}
    b = build.make_batch(seed=5)
    torch.manual_seed(0)
    best = PureACL(conf).eval()
    prior = PureACL({**conf, "optimizer": {"basin": {**conf["optimizer"]["basin"], "start": "prior"}}}).eval()
    plain = PureACL({**conf, "optimizer": {"basin": {"enabled": False}}}).eval()
    prior.load_state_dict(best.state_dict())
    plain.load_state_dict(best.state_dict())
    with torch.no_grad():
        p_best, p_prior, p_plain = best(b), prior(b), plain(b)
    # from the prior the LM ends where it ends without any search; the search still informs the quality
    torch.testing.assert_close(p_prior["pose"].data, p_plain["pose"].data)
    torch.testing.assert_close(p_prior["basin"].T_best, p_best["basin"].T_best)
    assert {"basin_margin", "basin_shift_m"} <= set(p_prior["quality"])
    shift = (p_prior["pose"].data[:, :2] - p_prior["basin"].T_best[:, :2]).norm(dim=-1)
    torch.testing.assert_close(p_prior["quality"]["basin_shift_m"], shift)


def test_basin_level_option_searches_the_chosen_level(build, monkeypatch):
    import pureacl.model.pureacl as mp

    seen = []
    real = mp.basin_search

    def spy(problem, *a, **k):
        seen.append(problem.sat.maps.shape[-1])
        return real(problem, *a, **k)

    monkeypatch.setattr(mp, "basin_search", spy)
    conf = {"backbone": {"encoder_channels": [8, 8, 16, 16]}, "keypoints": {"num_per_camera": 64},
            "optimizer": {"basin": {"enabled": True, "xy_m": 1.5, "xy_step_m": 1.5, "yaw_deg": 3.0,
                                    "yaw_step_deg": 3.0}}}
    b = build.make_batch(seed=5)
    for level in (0, 1):
        conf["optimizer"]["basin"]["level"] = level
        with torch.no_grad():
            PureACL(conf).eval()(b)
    assert seen[0] < seen[1]  # level 1 is finer than level 0 (the coarsest)


def test_named_inlier_features_and_shift_quality(build):
    from pureacl.model.pureacl import INLIER_FEATURE_FNS

    q = {"cost": torch.tensor([0.5, 2.0]), "basin_margin": torch.tensor([0.3, 0.01]),
         "basin_sigma_m": torch.tensor([0.2, 3.0]), "lm_sigma_m": torch.tensor([0.1, 0.4]),
         "num_points": torch.tensor([200, 20]), "converged": torch.tensor([True, False]),
         "init_shift_m": torch.tensor([1.0, 4.0]), "basin_shift_m": torch.tensor([0.1, 2.0]),
         "lm_cov": torch.eye(3).repeat(2, 1, 1) * 0.01,
         "basin_cov": torch.diag(torch.tensor([4.0, 1.0, 0.01]))[None].repeat(2, 1, 1)}
    x = inlier_features(q, list(INLIER_FEATURE_FNS))
    assert x.shape == (2, len(INLIER_FEATURE_FNS)) and bool(torch.isfinite(x).all())
    assert torch.equal(inlier_features(q), inlier_features(q, INLIER_FEATURES))       # default: the first model's
    assert x[0, list(INLIER_FEATURE_FNS).index("log_basin_aniso")].item() == pytest.approx(math.log(4.0))
    with pytest.raises(ValueError, match="unknown inlier features"):
        inlier_features(q, ["log_cost", "no_such_feature"])
