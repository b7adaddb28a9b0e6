"""The one place where our types meet GTSAM's.

Conventions (see :mod:`pureacl.geometry.conventions`): our ``Pose2`` is ``T_body2map`` with
(x, y) in ENU metres and yaw CCW from east, exactly ``gtsam.Pose2``'s convention, so poses
convert without sign changes.

Covariances are the subtle part. GTSAM perturbs a pose on the right, ``T ∘ Exp(δ)`` with
``δ = (δx, δy, δyaw)`` in the **body** (tangent) frame; that is the frame of a
``PriorFactorPose2``'s noise and of ``marginalCovariance``. PureACL and ROS publish
covariances in **map** axes: to first order a body perturbation moves the position by
``R(yaw) @ δxy`` in the map, so with ``G = blockdiag(R(yaw), 1)``::

    cov_map = G @ cov_body @ G.T        cov_body = G.T @ cov_map @ G
"""

from __future__ import annotations

import gtsam
import numpy as np
import torch
from gtsam.symbol_shorthand import X

from pureacl.geometry import GeoOrigin, Pose2

__all__ = [
    "frame_key", "to_gtsam", "from_gtsam", "G_body2map", "cov_map_to_body", "cov_body_to_map",
    "enu_from_geodetic", "geodetic_from_enu", "cov_enu_xy",
]


def frame_key(index: int) -> int:
    """GTSAM key of camera frame ``index`` (``symbol_shorthand.X``), never a timestamp."""
    return X(int(index))


def to_gtsam(T_body2map: Pose2) -> gtsam.Pose2:
    """Our scalar ``Pose2 []`` -> ``gtsam.Pose2`` (same convention, float64)."""
    x, y, yaw = (float(v) for v in T_body2map.data.detach().double().cpu().reshape(3))
    return gtsam.Pose2(x, y, yaw)


def from_gtsam(pose: gtsam.Pose2) -> Pose2:
    """``gtsam.Pose2`` -> our ``Pose2 []`` (float64)."""
    return Pose2(torch.tensor([pose.x(), pose.y(), pose.theta()], dtype=torch.float64))


def G_body2map(yaw: float) -> np.ndarray:
    """[3, 3] ``blockdiag(R(yaw), 1)``: maps a body tangent perturbation to map axes."""
    c, s = np.cos(yaw), np.sin(yaw)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def cov_map_to_body(cov_map: np.ndarray, yaw: float) -> np.ndarray:
    """[3, 3] map-axes covariance (x, y, yaw) -> GTSAM tangent (body) covariance at ``yaw``."""
    G = G_body2map(yaw)
    return _sym(G.T @ np.asarray(cov_map, float) @ G)


def cov_body_to_map(cov_body: np.ndarray, yaw: float) -> np.ndarray:
    """[3, 3] GTSAM tangent (body) covariance at ``yaw`` -> map-axes covariance."""
    G = G_body2map(yaw)
    return _sym(G @ np.asarray(cov_body, float) @ G.T)


def _sym(a: np.ndarray) -> np.ndarray:
    return 0.5 * (a + a.T)


def enu_from_geodetic(origin: GeoOrigin, lat: float, lon: float) -> np.ndarray:
    """Geodetic degrees -> [2] (east, north) metres of the map anchored at ``origin``."""
    return np.asarray(origin.to_enu(lat, lon), float)[..., :2]


def geodetic_from_enu(origin: GeoOrigin, east: float, north: float) -> tuple[float, float]:
    """Map (east, north) metres -> (lat, lon) degrees on the origin's tangent plane (u = 0)."""
    lat, lon, _ = origin.from_enu(east, north, 0.0)
    return float(lat), float(lon)


def cov_enu_xy(cov_ee: float, cov_en: float, cov_nn: float) -> np.ndarray:
    """[2, 2] ENU position covariance (m²) from the drive-log columns."""
    return np.array([[cov_ee, cov_en], [cov_en, cov_nn]], float)
