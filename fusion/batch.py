"""Batch smoothing over a whole factor graph: the part shared by :meth:`FusionEngine.smooth` and ``pureacl smooth``.

Plain functions of (graph, values): Levenberg-Marquardt to tight tolerances, the marginals (one
Cholesky-then-QR fallback for both), a segment's factors on its own frames, and the odometry-link test
that decides whether two segments of a drive belong to one graph. Nothing here holds engine state.
"""

from __future__ import annotations

import gtsam
import numpy as np

from pureacl.geometry.covariance import cov_body_to_map

from . import factors as F
from .adapter import frame_key

__all__ = ["batch_optimize", "marginals", "frame_marginals_map", "segment_factors", "link_consistent"]


def batch_optimize(graph: gtsam.NonlinearFactorGraph, initial: gtsam.Values, max_iterations: int = 100
                   ) -> gtsam.Values:
    """LM to tight tolerances (QR fallback when Cholesky finds the system indeterminate)."""
    params = gtsam.LevenbergMarquardtParams()
    params.setMaxIterations(max_iterations)
    params.setRelativeErrorTol(1e-14)
    params.setAbsoluteErrorTol(1e-14)
    try:
        return gtsam.LevenbergMarquardtOptimizer(graph, initial, params).optimize()
    except RuntimeError:
        params.setLinearSolverType("MULTIFRONTAL_QR")
        return gtsam.LevenbergMarquardtOptimizer(graph, initial, params).optimize()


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
