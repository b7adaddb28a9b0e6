"""Geometry core. Conventions: :mod:`pureacl.geometry.conventions` (the only place they live).

The names load lazily (PEP 562), so the numpy-only parts (``GeoOrigin`` and the tile maths in
:mod:`.geodesy`, the covariance frames in :mod:`.covariance`) import without torch; the tensor
types (``Pose2``, ``Camera``, ...) import torch when first used.
"""

from __future__ import annotations

import importlib

# name -> submodule that defines it
_SOURCE = {
    "Camera": "camera", "OrthoCamera": "camera",
    "body_to_plane": "conventions", "plane_to_body": "conventions", "wrap_angle": "conventions",
    "perturb_pose": "errors", "pose_errors": "errors",
    "GeoOrigin": "geodesy", "global_px_to_latlon": "geodesy", "latlon_to_global_px": "geodesy",
    "mercator_mpp": "geodesy",
    "G_body2map": "covariance", "cov_body_to_map": "covariance", "cov_map_to_body": "covariance",
    "J_project_ground_to_sat": "ops", "lift_to_ground": "ops", "pixel_rays_body": "ops",
    "project_ground_to_sat": "ops",
    "Pose2": "pose2",
    "Pose3": "se3", "camera_extrinsics": "se3",
}

__all__ = list(_SOURCE)


def __getattr__(name: str):
    if name in _SOURCE:
        value = getattr(importlib.import_module(f".{_SOURCE[name]}", __name__), name)
        globals()[name] = value      # later look-ups skip this hook
        return value
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(__all__))
