"""The one place where our types meet GTSAM's.

Conventions (see :mod:`pureacl.geometry.conventions`): our ``Pose2`` is ``T_body2map`` with
(x, y) in ENU metres and yaw CCW from east, exactly ``gtsam.Pose2``'s convention, so poses
convert without sign changes.

Poses cross the fusion API as numpy ``[3]`` arrays (x, y, yaw); fusion imports no torch. Covariances
change frame through the one helper, :mod:`pureacl.geometry.covariance` (GTSAM's tangent is the body
frame, the API's covariances are in map axes); its names are re-exported here for GTSAM-side code.
"""

from __future__ import annotations

import gtsam
import numpy as np
from gtsam.symbol_shorthand import X

from pureacl.geometry.covariance import G_body2map, cov_body_to_map, cov_map_to_body
from pureacl.geometry.geodesy import GeoOrigin

__all__ = [
    "frame_key", "pose_vector", "to_gtsam", "from_gtsam", "G_body2map", "cov_map_to_body", "cov_body_to_map",
    "enu_from_geodetic", "geodetic_from_enu", "cov_enu_xy",
]


def frame_key(index: int) -> int:
    """GTSAM key of camera frame ``index`` (``symbol_shorthand.X``), never a timestamp."""
    return X(int(index))


def pose_vector(pose) -> np.ndarray:
    """[3] float64 (x, y, yaw) of ``T_body2map``: an array-like [3], or our torch ``Pose2 []`` (duck-typed,
    converted through its ``numpy()`` without importing torch)."""
    if hasattr(pose, "detach"):           # Pose2 or a tensor
        pose = pose.detach()
        pose = pose.numpy() if not hasattr(pose, "cpu") else pose.cpu().numpy()
    return np.asarray(pose, dtype=np.float64).reshape(3)


def to_gtsam(T_body2map) -> gtsam.Pose2:
    """(x, y, yaw) [3] (or a ``Pose2 []``) -> ``gtsam.Pose2`` (same convention, float64)."""
    x, y, yaw = (float(v) for v in pose_vector(T_body2map))
    return gtsam.Pose2(x, y, yaw)


def from_gtsam(pose: gtsam.Pose2) -> np.ndarray:
    """``gtsam.Pose2`` -> [3] float64 (x, y, yaw)."""
    return np.array([pose.x(), pose.y(), pose.theta()])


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
