"""Trajectory metrics, unaligned (GPS and PureACL are absolute): ATE, RPE per distance, NEES.

All poses are ``[K, 3]`` arrays (x, y, yaw) of ``T_body2map`` matched row by row.
"""

from __future__ import annotations

import numpy as np
from scipy.stats import chi2

__all__ = ["ate", "rpe", "nees", "summary", "path_length"]


def _wrap(a: np.ndarray) -> np.ndarray:
    return (a + np.pi) % (2 * np.pi) - np.pi


def path_length(gt: np.ndarray) -> np.ndarray:
    """[K] cumulative ground-truth path length, metres."""
    return np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(gt[:, :2], axis=0), axis=1))])


def ate(gt: np.ndarray, est: np.ndarray) -> dict[str, float]:
    """Absolute trajectory error without alignment: position-error RMSE, mean, median, max (m), yaw RMSE (rad)."""
    e = np.linalg.norm(est[:, :2] - gt[:, :2], axis=1)
    de = _wrap(est[:, 2] - gt[:, 2])
    return {"rmse": float(np.sqrt(np.mean(e**2))), "mean": float(e.mean()), "median": float(np.median(e)),
            "max": float(e.max()), "yaw_rmse": float(np.sqrt(np.mean(de**2)))}


def _relative(p: np.ndarray, i: np.ndarray, j: np.ndarray) -> np.ndarray:
    """Translation of ``T_i^-1 T_j`` [M, 2] in frame i."""
    d = p[j, :2] - p[i, :2]
    c, s = np.cos(p[i, 2]), np.sin(p[i, 2])
    return np.stack([c * d[:, 0] + s * d[:, 1], -s * d[:, 0] + c * d[:, 1]], -1)


def rpe(gt: np.ndarray, est: np.ndarray, delta_m: float = 100.0) -> dict[str, float]:
    """Relative pose error over segments of ``delta_m`` ground-truth path length.

    For every start frame i, j is the first frame at least ``delta_m`` further along the
    path; the error is ``|| t(gt_i^-1 gt_j) - t(est_i^-1 est_j) ||``. Returns RMSE and max (m)
    and ``count`` (segments); NaN when the drive is shorter than ``delta_m``.
    """
    s = path_length(gt)
    i = np.arange(len(gt))
    j = np.searchsorted(s, s + delta_m)
    ok = j < len(gt)
    if not ok.any():
        return {"rmse": float("nan"), "max": float("nan"), "count": 0}
    i, j = i[ok], j[ok]
    e = np.linalg.norm(_relative(gt, i, j) - _relative(est, i, j), axis=1)
    return {"rmse": float(np.sqrt(np.mean(e**2))), "max": float(e.max()), "count": int(len(e))}


def nees(gt: np.ndarray, est: np.ndarray, cov_map: np.ndarray, prob: float = 0.95) -> dict[str, float]:
    """Normalised estimation error squared of (x, y, yaw) in map axes against ``cov_map`` [K, 3, 3].

    Returns the mean NEES, the two-sided ``prob`` bounds of the mean for K independent
    samples (``chi2(3K)/K``), and the share of frames inside the per-frame two-sided bounds
    (ideal: ``prob``). Errors of neighbouring frames are correlated, so the per-frame share is
    the robust consistency check; the mean bound assumes independence and is strict.
    """
    e = np.concatenate([est[:, :2] - gt[:, :2], _wrap(est[:, 2] - gt[:, 2])[:, None]], 1)
    q = np.einsum("ki,kij,kj->k", e, np.linalg.inv(cov_map), e)
    k, a = len(q), (1 - prob) / 2
    lo1, hi1 = chi2.ppf(a, 3), chi2.ppf(1 - a, 3)
    return {"mean": float(q.mean()), "mean_lo": float(chi2.ppf(a, 3 * k) / k),
            "mean_hi": float(chi2.ppf(1 - a, 3 * k) / k),
            "frame_lo": float(lo1), "frame_hi": float(hi1),
            "share_inside": float(np.mean((q >= lo1) & (q <= hi1))), "share_below_hi": float(np.mean(q <= hi1))}


def summary(gt: np.ndarray, est: np.ndarray, delta_m: float = 100.0) -> dict[str, float]:
    """The drift-table triple ``{"ate_rmse", "rpe_100m", "max"}`` (m)."""
    a = ate(gt, est)
    return {"ate_rmse": a["rmse"], "rpe_100m": rpe(gt, est, delta_m)["rmse"], "max": a["max"]}
