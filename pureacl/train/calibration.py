"""Covariance calibration: one scale factor on the model's (x, y, yaw) covariance.

The error vector is ``e = (x_est - x_gt, y_est - y_gt, wrap(yaw_est - yaw_gt))`` in map axes
(metres, metres, radians), the axes of ``LocalizationResult.cov_map``. Its normalised estimation
error squared is ``NEES = e^T Σ^-1 e``; for an honest Gaussian estimate it is χ²(3) distributed.
The scale ``k`` (``Σ' = k Σ``) is fitted on a validation split so that the fraction of errors
inside the 95 % ellipse (``NEES' <= χ²₃(0.95)``) is 0.95: ``k = quantile_0.95(NEES) / χ²₃(0.95)``.
A quantile fit, unlike matching the mean NEES to 3, is not dominated by the few gross failures.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch
from matplotlib.figure import Figure
from scipy.stats import chi2

from ..geometry import Pose2
from ..geometry.conventions import wrap_angle

DOF = 3
CHI2_95 = float(chi2.ppf(0.95, DOF))


def map_errors(T_est: Pose2, T_gt: Pose2) -> torch.Tensor:
    """[F, 3] errors (dx, dy, dyaw) in map axes."""
    d = T_est.data.double() - T_gt.data.double()
    return torch.stack([d[..., 0], d[..., 1], wrap_angle(d[..., 2])], -1)


def nees(errors: torch.Tensor, cov: torch.Tensor) -> np.ndarray:
    """[F] NEES of errors [F, 3] under covariances [F, 3, 3]; non-finite/singular -> inf."""
    cov = cov.double()
    L, info = torch.linalg.cholesky_ex(cov)
    ok = (info == 0) & torch.isfinite(cov).flatten(1).all(1)
    L = torch.where(ok[:, None, None], L, torch.eye(3, dtype=cov.dtype).expand_as(L))
    z = torch.linalg.solve_triangular(L, errors.double().unsqueeze(-1), upper=False).squeeze(-1)
    out = z.square().sum(-1)
    return torch.where(ok, out, torch.full_like(out, float("inf"))).numpy()


def fit_scale(nees_values: np.ndarray, coverage: float = 0.95) -> float:
    """Scale ``k`` such that a fraction ``coverage`` of ``NEES / k`` lies inside the χ²₃ ellipse."""
    finite = np.asarray(nees_values, dtype=np.float64)
    if finite.size == 0:
        raise ValueError("no frames to calibrate on")
    q = float(np.quantile(finite, coverage))  # inf entries count as outside
    if not np.isfinite(q) or q <= 0:
        raise ValueError(f"cannot calibrate: the {coverage:.2f} quantile of NEES is {q}")
    return q / float(chi2.ppf(coverage, DOF))


def calibration_report(nees_values: np.ndarray) -> dict[str, float]:
    """Mean and median NEES, and the fraction inside the 68/95/99 % ellipses."""
    v = np.asarray(nees_values, dtype=np.float64)
    finite = v[np.isfinite(v)]
    return {
        "frames": int(v.size),
        "mean_nees": float(finite.mean()) if finite.size else float("nan"),
        "mean_nees_expected": float(DOF),
        "median_nees": float(np.median(v)),
        "median_nees_expected": float(chi2.ppf(0.5, DOF)),
        "inside_68": float((v <= chi2.ppf(0.68, DOF)).mean()),
        "inside_95": float((v <= CHI2_95).mean()),
        "inside_99": float((v <= chi2.ppf(0.99, DOF)).mean()),
        "non_finite": int((~np.isfinite(v)).sum()),
    }


def plot_calibration(nees_test: np.ndarray, nees_raw: np.ndarray | None = None, path: str | Path | None = None,
                     title: str = "") -> Figure:
    """Reliability diagram (observed vs expected coverage of the χ²₃ ellipses) and NEES histogram."""
    fig = Figure(figsize=(9, 3.6), dpi=90)
    ax, ax2 = fig.subplots(1, 2)
    p = np.linspace(0.01, 0.99, 99)
    q = chi2.ppf(p, DOF)
    ax.plot(p, p, "k--", lw=1, label="ideal")
    if nees_raw is not None:
        ax.plot(p, (np.asarray(nees_raw)[:, None] <= q[None]).mean(0), label="uncalibrated")
    ax.plot(p, (np.asarray(nees_test)[:, None] <= q[None]).mean(0), label="calibrated")
    ax.axvline(0.95, color="grey", lw=0.5)
    ax.set_xlabel("expected fraction inside ellipse")
    ax.set_ylabel("observed fraction")
    ax.legend(fontsize=8)
    ax.set_title(title or "covariance calibration (test)", fontsize=9)
    v = np.asarray(nees_test, dtype=np.float64)
    v = np.clip(v[np.isfinite(v)], 0, 30)
    ax2.hist(v, bins=60, range=(0, 30), density=True, alpha=0.6, label="NEES (calibrated)")
    x = np.linspace(0.01, 30, 300)
    ax2.plot(x, chi2.pdf(x, DOF), "k", lw=1, label="χ²(3)")
    ax2.set_xlabel("NEES (clipped at 30)")
    ax2.legend(fontsize=8)
    fig.tight_layout()
    if path is not None:
        fig.savefig(path)
    return fig
