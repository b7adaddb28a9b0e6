"""Batch smoothing over a whole factor graph: the part shared by :meth:`FusionEngine.smooth` and ``pureacl smooth``.

Plain functions of (graph, values): Levenberg-Marquardt to tight tolerances (a loop of its own, see
:func:`batch_optimize`), the marginals (Cholesky, QR where Cholesky fails), a segment's factors on its
own frames, and the odometry-link test that decides whether two segments of a drive belong to one
graph. Nothing here holds engine state.
"""

from __future__ import annotations

import gtsam
import numpy as np

from pureacl.geometry.covariance import cov_body_to_map

from . import factors as F
from .adapter import frame_key

__all__ = ["batch_optimize", "marginals", "frame_marginals_map", "segment_factors", "link_consistent"]


def batch_optimize(graph: gtsam.NonlinearFactorGraph, initial: gtsam.Values, max_iterations: int = 100,
                   rel_tol: float = 1e-14, abs_tol: float = 1e-14) -> gtsam.Values:
    """Levenberg-Marquardt to tight tolerances (``rel_tol`` / ``abs_tol`` on the error decrease), GTSAM's
    defaults otherwise: damping ``lambda I`` on every variable, from 1e-5, times 10 on a rejected step and
    divided by 10 on an accepted one, up to 1e5.

    The loop runs here rather than in ``gtsam.LevenbergMarquardtOptimizer`` because of the Python
    ``CustomFactor``s (GPS bias, odometry state, PureACL with map offset): pybind11 hands each callback a
    *copy* of any ``Values`` that Python does not own, so inside GTSAM's optimizer every custom factor's
    linearisation copied the whole trajectory's values, a cost quadratic in the drive's length (0.8 s per
    iteration on the demo's 451 frames; 78 s for the batch of a 2000-frame log). Linearised from here, the
    values are Python's and are passed by reference: the same steps, 7-20x faster (docs/BENCHMARKS.md
    "Offline smoothing", ``benchmarks/bench_smooth.py``).
    """
    values = gtsam.Values(initial)
    error = graph.error(values)
    zeros = values.zeroVectors()
    dims = [(k, zeros.at(k).shape[0]) for k in values.keys()]
    lam = _LAMBDA_INITIAL
    for _ in range(max_iterations):
        lin = graph.linearize(values)
        while True:
            step = _damped_step(lin, dims, lam)
            if step is not None:
                new = values.retract(step)
                new_error = graph.error(new)
                if new_error <= error:
                    break
            lam *= _LAMBDA_FACTOR
            if lam > _LAMBDA_MAX:
                return values       # no step lowers the error: converged as far as LM can tell
        decrease = error - new_error
        values, error = new, new_error
        lam = max(lam / _LAMBDA_FACTOR, _LAMBDA_MIN)
        if error <= 0.0 or decrease <= abs_tol or decrease <= rel_tol * (error + decrease):
            break
    return values


_LAMBDA_INITIAL, _LAMBDA_FACTOR, _LAMBDA_MAX, _LAMBDA_MIN = 1e-5, 10.0, 1e5, 1e-12


def _damped_step(lin: gtsam.GaussianFactorGraph, dims: list[tuple[int, int]], lam: float) -> gtsam.VectorValues | None:
    """The LM step of ``lin`` with damping ``lam I`` (None: the damped system could not be factored)."""
    damped = lin.clone()
    r = float(np.sqrt(lam))
    for key, d in dims:
        damped.push_back(gtsam.JacobianFactor(key, r * np.eye(d), np.zeros(d), gtsam.noiseModel.Unit.Create(d)))
    try:
        return damped.optimize()
    except RuntimeError:    # indeterminate at this damping: more damping
        return None


def marginals(graph: gtsam.NonlinearFactorGraph, values: gtsam.Values) -> gtsam.Marginals:
    """``gtsam.Marginals`` by Cholesky, by QR where Cholesky finds the system indeterminate."""
    try:
        return gtsam.Marginals(graph, values)
    except RuntimeError:
        return gtsam.Marginals(graph, values, gtsam.Marginals.Factorization.QR)


def frame_marginals_map(marg: gtsam.Marginals, values: gtsam.Values, keys: list[int]) -> np.ndarray:
    """[K, 3, 3] marginal covariances of frames ``keys`` in map axes (GTSAM's body-frame marginals rotated by
    each frame's yaw, as in docs/PROTOCOL.md)."""
    return np.array([cov_body_to_map(marg.marginalCovariance(frame_key(k)), values.atPose2(frame_key(k)).theta())
                     for k in keys]).reshape(-1, 3, 3)


def segment_factors(graph: gtsam.NonlinearFactorGraph, kinds: list[str], start: int, end: int, min_fixes: int
                    ) -> gtsam.NonlinearFactorGraph:
    """Factors of one segment on its frames ``start <= k < end`` (a later segment owns the rest); its start-up
    prior only when no absolute measurement pins it down (a PureACL result or ``min_fixes`` GPS fixes)."""
    keep = [i for i in range(len(kinds))
            if all(start <= gtsam.Symbol(key).index() < end for key in graph.at(i).keys())]
    n_gps = sum(kinds[i] == "gps" for i in keep)
    absolute = any(kinds[i] == "visual" for i in keep) or n_gps >= min_fixes
    out = gtsam.NonlinearFactorGraph()
    for i in keep:
        if kinds[i] != "startup" or not absolute:
            out.add(graph.at(i))
    return out


def link_consistent(marg: gtsam.Marginals, values: gtsam.Values, k: int, delta: gtsam.Pose2, Q: np.ndarray,
                    threshold: float) -> bool:
    """Whether odometry ``delta`` (tangent covariance ``Q``) from frame k-1 to k agrees with the two frames'
    separately smoothed estimates: chi-square statistic of the predicted frame k against its marginal."""
    x0, x1 = values.atPose2(frame_key(k - 1)), values.atPose2(frame_key(k))
    A = F.Ad_inv(delta)
    P_pred = A @ marg.marginalCovariance(frame_key(k - 1)) @ A.T + Q
    e, S = F.visual_innovation(x0.compose(delta), P_pred, x1,
                               cov_body_to_map(marg.marginalCovariance(frame_key(k)), x1.theta()))
    return F.mahalanobis2(e, S) <= threshold
