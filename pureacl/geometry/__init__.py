"""Geometry core. Conventions: :mod:`pureacl.geometry.conventions` (the only place they live)."""

from .camera import Camera, OrthoCamera
from .conventions import body_to_plane, plane_to_body, wrap_angle
from .errors import perturb_pose, pose_errors
from .geodesy import GeoOrigin, global_px_to_latlon, latlon_to_global_px, mercator_mpp
from .ops import J_project_ground_to_sat, lift_to_ground, pixel_rays_body, project_ground_to_sat
from .pose2 import Pose2
from .se3 import Pose3, camera_extrinsics

__all__ = [
    "Camera", "OrthoCamera", "Pose2", "Pose3", "GeoOrigin", "body_to_plane", "plane_to_body",
    "wrap_angle", "pose_errors", "perturb_pose", "mercator_mpp", "latlon_to_global_px",
    "global_px_to_latlon", "lift_to_ground", "pixel_rays_body", "project_ground_to_sat",
    "J_project_ground_to_sat", "camera_extrinsics",
]
