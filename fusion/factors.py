"""Factors, noise models, odometry integration and Mahalanobis gating (all built-in GTSAM factors).

GPS is a :class:`gtsam.PoseTranslationPrior2D`: its residual is ``t - t_gps`` in **world**
(ENU) axes, so the ENU covariance of the receiver enters unchanged. A Python
``CustomFactor`` would do the same maths but takes the GIL on every linearisation and
measured about 5x slower per update, so the built-in is used.
"""

from __future__ import annotations

import bisect
from dataclasses import dataclass

import gtsam
import numpy as np

from .adapter import cov_map_to_body, frame_key

__all__ = [
    "robust_noise", "visual_factor", "gps_factor", "between_factor", "prior_factor", "OdomSample",
    "integrate_odometry", "visual_innovation", "gps_innovation", "Ad_inv",
]


def robust_noise(cov: np.ndarray, kernel: str | None, k: float) -> gtsam.noiseModel.Base:
    """Gaussian noise of covariance ``cov`` [n, n], wrapped in a Huber/Cauchy kernel (k in sigmas)."""
    base = gtsam.noiseModel.Gaussian.Covariance(np.asarray(cov, float))
    if kernel in (None, "none"):
        return base
    est = {"huber": gtsam.noiseModel.mEstimator.Huber, "cauchy": gtsam.noiseModel.mEstimator.Cauchy}[kernel]
    return gtsam.noiseModel.Robust.Create(est.Create(k), base)


def visual_factor(index: int, z: gtsam.Pose2, cov_map: np.ndarray, kernel: str | None, k: float
                  ) -> gtsam.PriorFactorPose2:
    """PureACL prior on frame ``index``: map-axes ``cov_map`` [3, 3] rotated into the tangent at ``z``."""
    cov_body = cov_map_to_body(cov_map, z.theta())
    return gtsam.PriorFactorPose2(frame_key(index), z, robust_noise(cov_body, kernel, k))


def gps_factor(index: int, p_enu: np.ndarray, cov_enu: np.ndarray, kernel: str | None, k: float
               ) -> gtsam.PoseTranslationPrior2D:
    """Position-only prior, residual in ENU metres, covariance ``cov_enu`` [2, 2] m²."""
    return gtsam.PoseTranslationPrior2D(frame_key(index), np.asarray(p_enu, float).reshape(2),
                                        robust_noise(cov_enu, kernel, k))


def between_factor(i: int, j: int, delta: gtsam.Pose2, cov: np.ndarray) -> gtsam.BetweenFactorPose2:
    """Odometry ``T_i^-1 T_j = delta`` with tangent covariance ``cov`` [3, 3] (at ``delta``)."""
    return gtsam.BetweenFactorPose2(frame_key(i), frame_key(j), delta,
                                    gtsam.noiseModel.Gaussian.Covariance(np.asarray(cov, float)))


def prior_factor(index: int, pose: gtsam.Pose2, cov_body: np.ndarray) -> gtsam.PriorFactorPose2:
    """Plain Gaussian prior with a tangent-space covariance [3, 3] (start-up / re-initialisation)."""
    return gtsam.PriorFactorPose2(frame_key(index), pose, gtsam.noiseModel.Gaussian.Covariance(cov_body))


@dataclass(frozen=True)
class OdomSample:
    """One odometry reading, held constant from ``stamp`` until the next one (zero-order hold)."""

    stamp: float
    v: float
    w: float
    var_v: float
    var_w: float


def Ad_inv(delta: gtsam.Pose2) -> np.ndarray:
    """[3, 3] adjoint of ``delta^-1``: moves a right perturbation of ``T`` to one of ``T ∘ delta``."""
    return delta.inverse().AdjointMap()


def integrate_odometry(samples: list[OdomSample], t0: float, t1: float, conf: dict
                       ) -> tuple[gtsam.Pose2, np.ndarray, float]:
    """Integrate the zero-order-held unicycle between ``t0`` and ``t1``.

    Each piece of constant (v, w) over dt is the twist ``xi = (v dt, 0, w dt)``; the pose
    composes ``delta <- delta ∘ Exp(xi)`` and the right-tangent covariance propagates as
    ``P <- Ad(Exp(xi))^-1 P Ad^-T + Jr Q Jr^T``. ``Q`` holds the readings' own white noise
    (``var dt^2``) plus slowly varying errors (scale ``rel_sigma_v``, gyro bias ``sigma_w_bias``)
    as white noise of density ``sigma^2 corr_time`` (variance ``sigma^2 corr_time dt``), a
    lateral slip ``lateral_sigma^2 |v| dt`` and a path-length yaw term.

    Args:
        samples: time-sorted readings; the last one at or before ``t0`` is held into the interval.
        t0, t1: interval in seconds (t1 >= t0).
        conf: the engine's ``odometry`` config.
    Returns:
        (delta ``T_i^-1 T_j`` as gtsam.Pose2, covariance [3, 3] in delta's tangent, distance m).
    """
    delta, P, dist = gtsam.Pose2(), np.zeros((3, 3)), 0.0
    pieces = _pieces(samples, t0, t1)
    if not pieces:
        sig = conf["no_odom_sigma"]
        return delta, np.diag([sig[0] ** 2, sig[0] ** 2, sig[1] ** 2]) * max(t1 - t0, 1e-3), 0.0
    for s, dt in pieces:
        xi = np.array([s.v * dt, 0.0, s.w * dt])
        step = gtsam.Pose2.Expmap(xi)
        Jr = gtsam.Pose2.ExpmapDerivative(xi)
        tau = conf["corr_time"]
        var_fwd = s.var_v * conf["var_scale"] * dt**2 + (conf["rel_sigma_v"] * s.v) ** 2 * tau * dt
        var_lat = conf["lateral_sigma"] ** 2 * abs(s.v) * dt
        var_yaw = s.var_w * conf["var_scale"] * dt**2 + conf["sigma_w_bias"] ** 2 * tau * dt \
            + conf["yaw_sigma_per_m"] ** 2 * abs(s.v) * dt
        Q = np.diag([var_fwd + conf["min_var"], var_lat + conf["min_var"], var_yaw + conf["min_var"]])
        A = Ad_inv(step)
        P = A @ P @ A.T + Jr @ Q @ Jr.T
        delta = delta.compose(step)
        dist += abs(s.v) * dt
    return delta, 0.5 * (P + P.T), dist


def _pieces(samples: list[OdomSample], t0: float, t1: float) -> list[tuple[OdomSample, float]]:
    """Constant pieces (sample, dt) covering [t0, t1]; before the first sample nothing is known."""
    out = []
    first = max(0, bisect.bisect_right([s.stamp for s in samples], t0) - 1)
    for i in range(first, len(samples)):
        s = samples[i]
        if s.stamp >= t1:
            break
        start = max(s.stamp, t0)
        end = min(samples[i + 1].stamp if i + 1 < len(samples) else np.inf, t1)
        if end > start:
            out.append((s, end - start))
    return out


def visual_innovation(x_hat: gtsam.Pose2, P_body: np.ndarray, z: gtsam.Pose2, cov_map: np.ndarray
                      ) -> tuple[np.ndarray, np.ndarray]:
    """Innovation ``e = Log(x_hat^-1 z)`` of a pose measurement and its covariance.

    With ``d = x_hat^-1 z``, a state error ``x_hat = x Exp(delta)`` (cov P, x_hat's tangent) and
    a measurement error ``z = z_true Exp(n)`` (cov R, z's tangent) move e by
    ``J_e_n = Jr^-1(e)`` and ``J_e_delta = -Jr^-1(e) Ad(d^-1)``, so
    ``S = Jr^-1 (Ad(d^-1) P Ad(d^-1)^T + R) Jr^-T``.
    Returns:
        (e [3], S [3, 3]).
    """
    d = x_hat.between(z)
    e = gtsam.Pose2.Logmap(d)
    Jr_inv = np.linalg.inv(gtsam.Pose2.ExpmapDerivative(e))
    A = Ad_inv(d)
    R = cov_map_to_body(cov_map, z.theta())
    return e, Jr_inv @ (A @ P_body @ A.T + R) @ Jr_inv.T


def gps_innovation(x_hat: gtsam.Pose2, P_body: np.ndarray, p_enu: np.ndarray, cov_enu: np.ndarray
                   ) -> tuple[np.ndarray, np.ndarray]:
    """Position innovation ``p_gps - t_hat`` [2] and its covariance [2, 2] in ENU axes."""
    c, s = np.cos(x_hat.theta()), np.sin(x_hat.theta())
    Rm = np.array([[c, -s], [s, c]])
    e = np.asarray(p_enu, float).reshape(2) - np.array([x_hat.x(), x_hat.y()])
    return e, Rm @ P_body[:2, :2] @ Rm.T + np.asarray(cov_enu, float)


def mahalanobis2(e: np.ndarray, S: np.ndarray) -> float:
    """Squared Mahalanobis distance ``e^T S^-1 e``."""
    return float(e @ np.linalg.solve(S, e))
