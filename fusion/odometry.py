"""The engine's motion source: odometry readings in velocity form (speed, yaw rate) and in pose form (SLAM,
wheel odometry), buffered between camera frames and integrated into frame-to-frame motion.

Readings arrive in time order, before the frames they cover; a reading older than the newest one of its
form, or than the newest frame, is late and is not used (the caller counts it). See docs/CONTRACTS.md
"Sensor errors as states" for the error-state Jacobian and "Gaps" for the hold and gap model.
"""

from __future__ import annotations

import bisect
from collections.abc import Mapping
from typing import Any

import gtsam
import numpy as np

from . import factors as F

__all__ = ["OdometryBuffer"]


class OdometryBuffer:
    """Velocity-form and pose-form readings and the motion between two stamps.

    Args:
        conf: the engine's ``odometry`` section.
        error_states: the speed-scale error and gyro bias are graph states (``states.odometry``): their
            white-noise terms are left out of the motion's covariance, and :meth:`motion` returns the
            Jacobian of the motion with respect to them.
    """

    def __init__(self, conf: Mapping[str, Any], error_states: bool):
        slow = {"rel_sigma_v": 0.0, "sigma_w_bias": 0.0} if error_states else {}   # now states
        self.conf = dict(conf, **slow)
        self.error_states = error_states
        self.twist: list[F.OdomSample] = []
        self.poses: list[F.PoseOdomSample] = []

    def add_twist(self, stamp: float, v: float, yaw_rate: float, var_v: float, var_w: float,
                  newest_frame: float | None) -> bool:
        """Buffer a (speed m/s, yaw rate rad/s) reading with its variances; False if it is late."""
        if (self.twist and stamp < self.twist[-1].stamp) or (newest_frame is not None and stamp < newest_frame):
            return False
        self.twist.append(F.OdomSample(stamp, v, yaw_rate, var_v, var_w))
        return True

    def add_pose(self, stamp: float, pose: np.ndarray, cov: np.ndarray | None, newest_frame: float | None) -> bool:
        """Buffer a pose-form reading (x, y, yaw) [3] with the optional [3, 3] motion covariance since the
        previous one; False if it is late."""
        if (self.poses and stamp <= self.poses[-1].stamp) or (newest_frame is not None and stamp < newest_frame):
            return False
        self.poses.append(F.PoseOdomSample(stamp, (float(pose[0]), float(pose[1]), float(pose[2])), cov))
        return True

    def motion(self, t0: float, t1: float) -> tuple[gtsam.Pose2, np.ndarray, np.ndarray | None]:
        """(delta, tangent cov [3, 3], J [3, 2] d delta / d error state or None) over [t0, t1]."""
        delta, cov, _ = F.integrate_odometry(self.twist, t0, t1, self.conf, self.poses)
        pose_form = bool(self.poses) and self.poses[0].stamp <= t0
        J = None
        if self.error_states and self.twist and not pose_form:
            J = F.state_jacobian(self.twist, t0, t1, self.conf, delta)
        return delta, cov, J

    def held_speed(self, stamp: float) -> float:
        """Speed (m/s) the odometry reports at ``stamp`` (last reading or last pose increment)."""
        pose = self.poses[-2:] if len(self.poses) >= 2 else []
        if pose and pose[0].stamp <= stamp:
            a, b = pose
            return float(np.hypot(b.pose[0] - a.pose[0], b.pose[1] - a.pose[1]) / max(b.stamp - a.stamp, 1e-9))
        held = next((o for o in reversed(self.twist) if o.stamp <= stamp), None)
        return abs(held.v) if held else 0.0

    def prune(self, before: float) -> None:
        """Drop readings older than the last one at or before ``before`` (that one stays: it is held)."""
        for buf in (self.twist, self.poses):
            i = bisect.bisect_right([s.stamp for s in buf], before) - 1
            if i > 0:
                del buf[:i]
