import numpy as np
import pytest
import torch

from pureacl.geometry import Pose2
from pureacl.train.calibration import calibration_report, fit_scale, map_errors, nees


def test_nees_hand_computed():
    e = torch.tensor([[1.0, 2.0, 0.1], [0.0, 0.0, 0.0]])
    cov = torch.diag_embed(torch.tensor([[1.0, 4.0, 0.01], [1.0, 1.0, 1.0]]))
    assert nees(e, cov) == pytest.approx([1 + 1 + 1, 0.0])
    bad = torch.zeros(1, 3, 3)
    assert np.isinf(nees(e[:1], bad)[0])


def test_map_errors_wrap_yaw():
    T_est = Pose2(torch.tensor([[1.0, 2.0, 3.1]]))
    T_gt = Pose2(torch.tensor([[0.5, 2.5, -3.1]]))
    e = map_errors(T_est, T_gt)[0]
    assert e[:2].tolist() == pytest.approx([0.5, -0.5])
    assert float(e[2]) == pytest.approx(6.2 - 2 * np.pi, abs=1e-6)


def test_fit_scale_recovers_known_inflation():
    g = torch.Generator().manual_seed(0)
    F = 20000
    A = torch.randn(F, 3, 3, generator=g, dtype=torch.float64)
    cov_model = A @ A.transpose(-1, -2) + 0.1 * torch.eye(3, dtype=torch.float64)
    L = torch.linalg.cholesky(4.0 * cov_model)  # the truth is 4x the model's covariance
    e = (L @ torch.randn(F, 3, 1, generator=g, dtype=torch.float64)).squeeze(-1)
    raw = nees(e, cov_model)
    k = fit_scale(raw)
    assert k == pytest.approx(4.0, rel=0.05)
    rep = calibration_report(nees(e, k * cov_model))
    assert rep["inside_95"] == pytest.approx(0.95, abs=0.01)
    assert rep["mean_nees"] == pytest.approx(3.0, rel=0.05)
    assert rep["inside_68"] == pytest.approx(0.68, abs=0.02)


def test_fit_covariance_mix_picks_the_basin_weight_that_covers_failures():
    from pureacl.train.calibration import CHI2_95, fit_covariance_mix

    rng = np.random.default_rng(0)
    F = 4000
    cov_lm = torch.diag_embed(torch.full((F, 3), 0.04, dtype=torch.float64))   # 0.2 m, "0.2 rad"
    fail = rng.random(F) < 0.15
    # failures sit in a wrong basin: the basin spread is large there (and says so), tiny elsewhere
    basin_sd = np.where(fail, 3.0, 0.05)
    cov_basin = torch.diag_embed(torch.tensor(np.stack([basin_sd**2] * 3, 1)))
    e = rng.normal(0, 0.2, (F, 3)) + np.where(fail[:, None], rng.normal(0, 3.0, (F, 3)), 0.0)
    k, b, c, table = fit_covariance_mix(torch.tensor(e), cov_lm, cov_basin)
    # the LM alone can only cover the failures by inflating every fix ~100-fold (and then the good
    # ones are far too wide: mean NEES ~1); the basin's spread covers them where they happen
    assert b >= 0.5 and c == 0.0 and table["0.0,0.0"]["k"] > 20 * k and table["0.0,0.0"]["mean_nees"] < 1.5
    v = nees(torch.tensor(e), k * (cov_lm + b * cov_basin))
    assert 0.93 <= (v <= CHI2_95).mean() <= 0.97 and 2.0 <= v.mean() <= 4.5


def test_fit_logistic_and_auroc():
    from pureacl.train.calibration import auroc, fit_logistic

    rng = np.random.default_rng(1)
    X = rng.normal(0, 1, (3000, 2)) * [2.0, 1.0] + [5.0, -1.0]
    logit = 1.5 * (X[:, 0] - 5.0) - 0.5 * (X[:, 1] + 1.0)
    y = rng.random(3000) < 1 / (1 + np.exp(-logit))
    coef, bias = fit_logistic(X, y, l2=0.0)
    np.testing.assert_allclose(coef, [1.5, -0.5], atol=0.2)
    assert bias == pytest.approx(-1.5 * 5.0 - 0.5, abs=1.0)
    assert auroc(np.array([0.1, 0.4, 0.35, 0.8]), np.array([False, False, True, True])) == pytest.approx(0.75)
    assert auroc(np.ones(4), np.array([True, False, True, False])) == pytest.approx(0.5)  # ties
    assert np.isnan(auroc(np.ones(3), np.zeros(3, bool)))


def test_reliability_deciles_rise_with_sigma():
    from pureacl.train.calibration import reliability

    rng = np.random.default_rng(2)
    sigma = np.exp(rng.uniform(-3, 1, 5000))
    err = np.abs(rng.normal(0, 1, 5000)) * sigma
    rows = reliability(sigma, err)
    assert len(rows) == 10 and sum(r["frames"] for r in rows) == 5000
    rms = [r["error_rms_m"] for r in rows]
    assert all(a < b for a, b in zip(rms, rms[1:]))


def test_fit_covariance_mix_uses_the_outlier_probability():
    from pureacl.train.calibration import CHI2_95, fit_covariance_mix, outlier_covariance

    rng = np.random.default_rng(3)
    F = 4000
    cov_lm = torch.diag_embed(torch.full((F, 3), 0.04, dtype=torch.float64))
    fail = rng.random(F) < 0.2
    e = rng.normal(0, 0.2, (F, 3)) + np.where(fail[:, None], rng.normal(0, 4.0, (F, 3)), 0.0)
    p_out = np.where(fail, 0.99, 0.002)  # a sharp outlier detector; the basin says nothing
    out = outlier_covariance(torch.tensor(e[fail]))
    assert np.allclose(out, (e[fail] ** 2).mean(0), rtol=1e-9) and out.min() >= 0.035**2
    cov_out = torch.tensor(p_out[:, None, None] * np.diag(out)[None])
    flat = torch.diag_embed(torch.full((F, 3), 0.01, dtype=torch.float64))
    k, b, c, _ = fit_covariance_mix(torch.tensor(e), cov_lm, flat, cov_out)
    assert c > 0
    v = nees(torch.tensor(e), k * (cov_lm + b * flat + c * cov_out))
    assert 0.93 <= (v <= CHI2_95).mean() <= 0.97 and 2.5 <= np.minimum(v, 1e3).mean() <= 3.5
    np.testing.assert_allclose(outlier_covariance(torch.zeros(0, 3)), [1.0, 1.0, 0.035**2])


def test_fit_covariance_hetero_recovers_a_feature_driven_scale():
    """Errors drawn with cov_i = exp(1.5 x_i - 0.5) Σ_LM,i: the maximum-likelihood fit recovers the coefficient
    and the bias, needs no basin weight, and its mean NEES is 3 (where one global scale cannot be honest)."""
    from pureacl.train.calibration import CHI2_95, fit_covariance_hetero

    rng = np.random.default_rng(7)
    F = 3000
    x = rng.normal(0, 1, (F, 1))
    noise = rng.normal(0, 1, (F, 2))                 # a feature that says nothing
    X = np.hstack([x, noise])
    s = np.exp(1.5 * x[:, 0] - 0.5)
    sig = np.array([0.3, 0.5, 0.02])
    e = rng.normal(0, 1, (F, 3)) * sig * np.sqrt(s)[:, None]
    cov_lm = torch.diag_embed(torch.tensor(np.tile(sig**2, (F, 1))))
    basin = torch.diag_embed(torch.tensor(np.tile([4.0, 4.0, 0.01], (F, 1))))  # wide and uninformative
    fit = fit_covariance_hetero(torch.tensor(e), cov_lm, basin, X)
    assert fit["coef"][0] == pytest.approx(1.5, abs=0.1) and fit["bias"] == pytest.approx(-0.5, abs=0.1)
    assert max(abs(c) for c in fit["coef"][1:]) < 0.1 and fit["b"] == 0.0 and fit["c"] == 0.0
    cov = torch.exp(torch.tensor(X @ np.array(fit["coef"]) + fit["bias"]))[:, None, None] * cov_lm
    v = nees(torch.tensor(e), cov)
    assert 2.8 <= v.mean() <= 3.2 and 0.93 <= (v <= CHI2_95).mean() <= 0.97
    one = nees(torch.tensor(e), cov_lm * fit_scale(nees(torch.tensor(e), cov_lm)))
    assert np.median(one) < 0.8 * np.median(v) or one.mean() > 1.2 * v.mean()  # a single scale is worse
    assert set(fit["table"]) == {"0.0", "0.25", "1.0", "2.0", "4.0", "8.0"}
