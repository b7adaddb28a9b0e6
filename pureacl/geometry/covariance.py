"""Planar pose covariances between map axes and the body (tangent) frame: the one helper (numpy, no torch).

A pose ``T_body2map`` is (x, y, yaw) in ENU metres, yaw CCW from east
(:mod:`pureacl.geometry.conventions`). GTSAM perturbs it on the right, ``T ∘ Exp(δ)`` with
``δ = (δx, δy, δyaw)`` in the **body** frame; that is the frame of a ``PriorFactorPose2``'s noise
and of ``marginalCovariance``. PureACL, the service and ROS publish covariances in **map** axes.
To first order a body perturbation moves the position by ``R(yaw) @ δxy`` in the map, so with
``G = blockdiag(R(yaw), 1)``::

    cov_map = G @ cov_body @ G.T        cov_body = G.T @ cov_map @ G

Every function broadcasts: ``yaw [...]`` and ``cov [..., 3, 3]``. A covariance with a non-finite
entry (PureACL marks a failed fix with ``inf``) is returned unchanged rather than turned into NaN.
"""

from __future__ import annotations

import numpy as np

__all__ = ["G_body2map", "cov_map_to_body", "cov_body_to_map"]


def G_body2map(yaw) -> np.ndarray:
    """[..., 3, 3] ``blockdiag(R(yaw), 1)``: maps a body tangent perturbation to map axes."""
    yaw = np.asarray(yaw, float)
    c, s = np.cos(yaw), np.sin(yaw)
    z, o = np.zeros_like(c), np.ones_like(c)
    return np.stack([np.stack([c, -s, z], -1), np.stack([s, c, z], -1), np.stack([z, z, o], -1)], -2)


def cov_map_to_body(cov_map, yaw) -> np.ndarray:
    """[..., 3, 3] map-axes covariance of (x, y, yaw) -> GTSAM tangent (body) covariance at ``yaw [...]``."""
    G = G_body2map(yaw)
    return _rotate(np.swapaxes(G, -1, -2), cov_map)


def cov_body_to_map(cov_body, yaw) -> np.ndarray:
    """[..., 3, 3] GTSAM tangent (body) covariance at ``yaw [...]`` -> map-axes covariance of (x, y, yaw)."""
    return _rotate(G_body2map(yaw), cov_body)


def _rotate(A: np.ndarray, cov) -> np.ndarray:
    """``A @ cov @ A.T``, symmetrised; non-finite covariances pass through."""
    cov = np.asarray(cov, float)
    finite = np.isfinite(cov).all((-1, -2))
    safe = np.where(finite[..., None, None], cov, 0.0)
    out = A @ safe @ np.swapaxes(A, -1, -2)
    out = 0.5 * (out + np.swapaxes(out, -1, -2))
    return np.where(finite[..., None, None], out, cov)
