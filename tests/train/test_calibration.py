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
