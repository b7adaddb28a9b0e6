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


# ---------------------------------------------------------------------------------------------
# the uncertainty model: covariance from the LM and the basin landscape, and an inlier probability

BASIN_WEIGHTS = (0.0, 0.1, 0.25, 0.5, 1.0, 2.0, 4.0)
OUTLIER_WEIGHTS = (0.0, 0.25, 0.5, 1.0, 2.0, 4.0, 8.0)


def fit_covariance_mix(errors: torch.Tensor, cov_lm: torch.Tensor, cov_basin: torch.Tensor,
                       cov_outlier: torch.Tensor | None = None, target_mean: float = DOF,
                       target_inside: float = 0.95) -> tuple[float, float, float, dict]:
    """``Σ = k (Σ_LM + b Σ_basin + c Σ_out)`` honest in both senses at once.

    Over a grid of ``b`` (:data:`BASIN_WEIGHTS`) and ``c`` (:data:`OUTLIER_WEIGHTS`; only 0
    without ``cov_outlier``), and for each pair over ``k`` on a log grid around the 95 %-quantile
    fit (:func:`fit_scale`), the triple that minimises
    ``log(mean NEES / 3)^2 + ((inside_95 - 0.95) / 0.02)^2`` wins (NEES capped at 1000 per frame, so
    gross failures count but cannot dominate; ties: the smaller weights).

    Args:
        errors: [F, 3]; cov_lm, cov_basin, cov_outlier: [F, 3, 3] (the last one e.g. the outlier
            covariance times the frame's outlier probability).
    Returns:
        ``(k, b, c, {"b,c": {"k", "mean_nees", "inside_95"}})`` (the table holds each pair's best k).
    """
    table, best, best_key = {}, None, None
    outs = OUTLIER_WEIGHTS if cov_outlier is not None else (0.0,)
    for b in BASIN_WEIGHTS:
        for c in outs:
            cov = cov_lm.double() + b * cov_basin.double()
            if c:
                cov = cov + c * cov_outlier.double()
            v = nees(errors, cov)
            k0 = fit_scale(v, target_inside)
            row = None
            for k in k0 * np.exp(np.linspace(np.log(1 / 30), np.log(30), 121)):
                w = np.minimum(v / k, 1e3)
                mean, inside = float(w.mean()), float((w <= CHI2_95).mean())
                score = np.log(mean / target_mean) ** 2 + ((inside - target_inside) / 0.02) ** 2
                if row is None or score < row["score"] - 1e-9:
                    row = {"k": float(k), "mean_nees": mean, "inside_95": inside, "score": float(score)}
            table[f"{b},{c}"] = row
            if best is None or row["score"] < best - 1e-6:
                best, best_key = row["score"], (b, c)
    b, c = best_key
    return table[f"{b},{c}"]["k"], b, c, table


HETERO_BASIN_WEIGHTS = (0.0, 0.25, 1.0, 2.0, 4.0, 8.0)


def fit_covariance_hetero(errors: torch.Tensor, cov_lm: torch.Tensor, cov_basin: torch.Tensor, X: np.ndarray,
                          cov_outlier: torch.Tensor | None = None, l2: float = 1e-2) -> dict:
    """``Σ_i = exp(coef . x_i + bias) (Σ_LM,i + b Σ_basin,i) + c Σ_out,i``, fitted by Gaussian maximum likelihood.

    A per-frame scale from the quality features ``x_i`` (the heteroscedastic part: tight where the features say
    the fix is good, wide where they say it is not) and an outlier term (``cov_outlier``: e.g. the outlier
    covariance times the frame's outlier probability). For each ``b`` of :data:`HETERO_BASIN_WEIGHTS` the
    coefficients, bias and ``c`` minimise the mean negative log-likelihood ``(NEES_i + log det Σ_i) / 2`` (plus
    ``l2`` on the standardised coefficients); the ``b`` of the lowest likelihood wins. At the optimum the mean
    NEES of the fitted frames is 3 (the bias's stationarity condition without the outlier term).

    Args:
        errors: [F, 3]; cov_lm, cov_basin, cov_outlier: [F, 3, 3]; X: [F, D] features (raw units).
    Returns:
        ``{"b", "coef" [D] (raw units), "bias", "c", "nll", "table": {b: {"nll", "mean_nees", "inside_95"}}}``.
    """
    X = np.asarray(X, np.float64)
    mu, sd = X.mean(0), X.std(0)
    sd = np.where(sd > 1e-9, sd, 1.0)
    Z = torch.as_tensor((X - mu) / sd)
    E = torch.as_tensor(errors, dtype=torch.float64)
    out = torch.zeros_like(cov_lm, dtype=torch.float64) if cov_outlier is None else cov_outlier.double()
    table, best = {}, None
    for b in HETERO_BASIN_WEIGHTS:
        base = cov_lm.double() + b * cov_basin.double()
        w = _max_likelihood_scale(Z, E, base, out, l2)
        with torch.no_grad():
            C = _hetero_cov(w, Z, base, out)
            v = nees(E, C)
            nll = float(_hetero_nll(w, Z, E, base, out, l2))
        table[f"{b}"] = {"nll": nll, "mean_nees": float(np.minimum(v, 1e3).mean()),
                         "inside_95": float((v <= CHI2_95).mean())}
        if best is None or nll < best["nll"] - 1e-9:
            coef = w[1:-1].numpy() / sd
            best = {"b": float(b), "coef": [float(x) for x in coef], "bias": float(w[0] - (mu * coef).sum()),
                    "c": float(torch.exp(w[-1])) if cov_outlier is not None else 0.0, "nll": nll}
    return {**best, "table": table}


def _hetero_cov(w: torch.Tensor, Z: torch.Tensor, base: torch.Tensor, out: torch.Tensor) -> torch.Tensor:
    """``[F, 3, 3]`` exp(w[1:-1] . z + w[0]) base + exp(w[-1]) out."""
    s = torch.exp((Z @ w[1:-1] + w[0]).clamp(-40, 40))
    return s[:, None, None] * base + torch.exp(w[-1]) * out


def _hetero_nll(w: torch.Tensor, Z: torch.Tensor, E: torch.Tensor, base: torch.Tensor, out: torch.Tensor,
                l2: float) -> torch.Tensor:
    C = _hetero_cov(w, Z, base, out)
    q = torch.einsum("fi,fij,fj->f", E, torch.linalg.inv(C), E)
    return (0.5 * q + 0.5 * torch.logdet(C)).mean() + l2 * (w[1:-1] ** 2).sum()


def _max_likelihood_scale(Z: torch.Tensor, E: torch.Tensor, base: torch.Tensor, out: torch.Tensor,
                          l2: float) -> torch.Tensor:
    """``[D + 2]`` (bias, coef over the standardised features Z [F, D], log outlier weight) by L-BFGS (an
    all-zero ``out`` leaves the last one at its start: zero gradient)."""
    w = torch.zeros(Z.shape[1] + 2, dtype=torch.float64)
    w[-1] = -2.0
    w.requires_grad_(True)
    opt = torch.optim.LBFGS([w], max_iter=300, line_search_fn="strong_wolfe")

    def closure() -> torch.Tensor:
        opt.zero_grad()
        loss = _hetero_nll(w, Z, E, base, out, l2)
        loss.backward()
        return loss

    opt.step(closure)
    return w.detach()


def outlier_covariance(errors: torch.Tensor, floor: tuple[float, float, float] = (1.0, 1.0, 0.035**2)
                       ) -> np.ndarray:
    """[3] mean squared (x, y, yaw) error of the outlier frames' errors ``[F_out, 3]``, at least
    ``floor`` (1 m, 1 m, 2 deg), and the floor alone when there are none."""
    e = np.asarray(errors, np.float64).reshape(-1, 3)
    ms = (e**2).mean(0) if len(e) else np.zeros(3)
    return np.maximum(ms, np.asarray(floor))


def fit_logistic(X: np.ndarray, y: np.ndarray, l2: float = 1e-2, iterations: int = 50) -> tuple[np.ndarray, float]:
    """L2-regularised logistic regression by Newton's method on standardised features.

    Args:
        X: [F, D] features; y: [F] labels in {0, 1}.
    Returns:
        ``(coef [D], bias)`` in the original feature units: ``p = sigmoid(X @ coef + bias)``.
    """
    X, y = np.asarray(X, np.float64), np.asarray(y, np.float64)
    mu, sd = X.mean(0), X.std(0)
    sd = np.where(sd > 1e-9, sd, 1.0)
    Z = np.hstack([(X - mu) / sd, np.ones((len(X), 1))])
    w = np.zeros(Z.shape[1])
    R = l2 * np.eye(Z.shape[1])
    R[-1, -1] = 0.0
    for _ in range(iterations):
        p = 1 / (1 + np.exp(-np.clip(Z @ w, -30, 30)))
        g = Z.T @ (p - y) + R @ w
        H = (Z * (p * (1 - p))[:, None]).T @ Z + R + 1e-9 * np.eye(len(w))
        step = np.linalg.solve(H, g)
        w -= step
        if np.abs(step).max() < 1e-8:
            break
    coef = w[:-1] / sd
    return coef, float(w[-1] - (mu * coef).sum())


def auroc(score: np.ndarray, positive: np.ndarray) -> float:
    """Area under the ROC curve of ``score`` for the ``positive`` class (ties count one half)."""
    s, pos = np.asarray(score, np.float64), np.asarray(positive, bool)
    n_pos, n_neg = int(pos.sum()), int((~pos).sum())
    if n_pos == 0 or n_neg == 0:
        return float("nan")
    order = np.argsort(s, kind="mergesort")
    ranks = np.empty(len(s))
    sorted_s = s[order]
    i = 0
    while i < len(s):  # average ranks over ties
        j = i
        while j + 1 < len(s) and sorted_s[j + 1] == sorted_s[i]:
            j += 1
        ranks[order[i:j + 1]] = (i + j) / 2 + 1
        i = j + 1
    return float((ranks[pos].sum() - n_pos * (n_pos + 1) / 2) / (n_pos * n_neg))


def reliability(sigma_m: np.ndarray, error_m: np.ndarray, bins: int = 10) -> list[dict]:
    """Per decile of the predicted position sigma: its median and the actual RMS and median errors."""
    sigma_m, error_m = np.asarray(sigma_m, np.float64), np.asarray(error_m, np.float64)
    edges = np.quantile(sigma_m, np.linspace(0, 1, bins + 1))
    idx = np.clip(np.searchsorted(edges, sigma_m, side="right") - 1, 0, bins - 1)
    out = []
    for b in range(bins):
        m = idx == b
        if m.any():
            out.append({"sigma_median_m": float(np.median(sigma_m[m])), "error_rms_m": float(np.sqrt(np.mean(
                error_m[m] ** 2))), "error_median_m": float(np.median(error_m[m])), "frames": int(m.sum())})
    return out
