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
    "integrate_odometry", "visual_innovation", "gps_innovation", "Ad_inv", "PoseOdomSample", "pose_increment_cov",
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
    """One odometry reading, held from ``stamp`` until the next one, for at most ``odometry.max_hold_s``."""

    stamp: float
    v: float
    w: float
    var_v: float
    var_w: float


@dataclass(frozen=True)
class PoseOdomSample:
    """One odometry pose ``[x, y, yaw]`` in the source's own fixed frame; ``cov`` [3, 3] (or None) is the
    covariance of the motion since the previous sample, in GTSAM's Pose2 tangent of that relative pose."""

    stamp: float
    pose: tuple[float, float, float]
    cov: np.ndarray | None = None


@dataclass(frozen=True)
class _Piece:
    """Constant twist rate over ``dt``: ``xi = rate * dt``; ``Q`` is the twist covariance (velocity form,
    ``tangent=False``: mapped through Jr) or the increment's own tangent covariance (``tangent=True``)."""

    rate: np.ndarray
    dt: float
    Q: np.ndarray
    tangent: bool


def Ad_inv(delta: gtsam.Pose2) -> np.ndarray:
    """[3, 3] adjoint of ``delta^-1``: moves a right perturbation of ``T`` to one of ``T ∘ delta``."""
    return delta.inverse().AdjointMap()


def integrate_odometry(samples: list[OdomSample], t0: float, t1: float, conf: dict,
                       pose_samples: list[PoseOdomSample] | None = None
                       ) -> tuple[gtsam.Pose2, np.ndarray, float]:
    """Integrate odometry between ``t0`` and ``t1`` (velocity form, or pose form where it covers ``t0``).

    Each piece of constant twist rate over dt composes ``delta <- delta ∘ Exp(xi)`` and the
    right-tangent covariance propagates as ``P <- Ad(Exp(xi))^-1 P Ad^-T + Jr Q Jr^T``.

    Velocity form: a reading (v, w) is held until the next one, for at most ``max_hold_s``. ``Q``
    holds the readings' own white noise (``var dt^2``) plus slowly varying errors (scale
    ``rel_sigma_v``, gyro bias ``sigma_w_bias``) as white noise of density ``sigma^2 corr_time``, a
    lateral slip ``lateral_sigma^2 |v| dt`` and a path-length yaw term. Pose form: consecutive poses
    give the increments, interpolated to ``t0``/``t1`` (``Exp(f Log(increment))``, covariance ``f C``).

    Beyond the last reading (plus ``max_hold_s``) the motion model of ``conf["gap"]`` carries the
    pose: the last twist rate continues, with speed and yaw-rate errors that grow with the time since
    the reading (``sigma_acc``, ``sigma_yaw_acc``), so the covariance grows with the gap. With no
    reading before ``t0`` at all the engine has no motion information: zero motion, random-walk
    covariance ``no_odom_sigma``.

    Args:
        samples: time-sorted velocity readings. pose_samples: time-sorted pose readings (or None).
        t0, t1: interval in seconds (t1 >= t0). conf: the engine's ``odometry`` config.
    Returns:
        (delta ``T_i^-1 T_j`` as gtsam.Pose2, covariance [3, 3] in delta's tangent, distance m).
    """
    if pose_samples and pose_samples[0].stamp <= t0:
        pieces, last, t_end = _pose_pieces(pose_samples, t0, t1, conf)
    else:
        pieces, last, t_end = _velocity_pieces(samples, t0, t1, conf)
    delta, P, dist = gtsam.Pose2(), np.zeros((3, 3)), 0.0
    if last is None:
        sig = conf["no_odom_sigma"]
        return delta, np.diag([sig[0] ** 2, sig[0] ** 2, sig[1] ** 2]) * max(t1 - t0, 1e-3), 0.0
    if t_end < t1:
        pieces.append(_gap_piece(last, t_end, t1, conf))
    for p in pieces:
        xi = p.rate * p.dt
        step = gtsam.Pose2.Expmap(xi)
        A = Ad_inv(step)
        if p.tangent:
            Q = p.Q
        else:
            Jr = gtsam.Pose2.ExpmapDerivative(xi)
            Q = Jr @ p.Q @ Jr.T
        P = A @ P @ A.T + Q
        delta = delta.compose(step)
        dist += float(np.hypot(xi[0], xi[1]))
    return delta, 0.5 * (P + P.T), dist


def _velocity_pieces(samples: list[OdomSample], t0: float, t1: float, conf: dict
                     ) -> tuple[list[_Piece], tuple | None, float]:
    """Held readings over [t0, t1] -> (pieces, (rate [3], reading stamp) of the last reading or None,
    time up to which the pieces reach). A gap between readings longer than ``max_hold_s`` is bridged by
    the motion model; time before the first reading gets the no-information random walk."""
    out, last, cursor = [], None, t0
    first = max(0, bisect.bisect_right([s.stamp for s in samples], t0) - 1)
    for i in range(first, len(samples)):
        s = samples[i]
        if s.stamp >= t1:
            break
        start = max(s.stamp, t0)
        if start > cursor + 1e-9:
            out.append(_gap_piece(last, cursor, start, conf) if last is not None
                       else _no_info_piece(start - cursor, conf))
            cursor = start
        nxt = samples[i + 1].stamp if i + 1 < len(samples) else np.inf
        end = min(nxt, t1, s.stamp + conf["max_hold_s"])
        last = (np.array([s.v, 0.0, s.w]), s.stamp)
        if end > start:
            out.append(_Piece(last[0], end - start, _velocity_Q(s, end - start, conf), False))
            cursor = end
    return out, last, cursor


def _no_info_piece(dt: float, conf: dict) -> _Piece:
    sig = conf["no_odom_sigma"]
    return _Piece(np.zeros(3), dt, np.diag([sig[0] ** 2, sig[0] ** 2, sig[1] ** 2]) * dt, True)


def _velocity_Q(s: OdomSample, dt: float, conf: dict) -> np.ndarray:
    tau, mv = conf["corr_time"], conf["min_var"]
    var_fwd = s.var_v * conf["var_scale"] * dt**2 + (conf["rel_sigma_v"] * s.v) ** 2 * tau * dt
    var_lat = conf["lateral_sigma"] ** 2 * abs(s.v) * dt
    var_yaw = s.var_w * conf["var_scale"] * dt**2 + conf["sigma_w_bias"] ** 2 * tau * dt \
        + conf["yaw_sigma_per_m"] ** 2 * abs(s.v) * dt
    return np.diag([var_fwd + mv, var_lat + mv, var_yaw + mv])


def _pose_pieces(samples: list[PoseOdomSample], t0: float, t1: float, conf: dict
                 ) -> tuple[list[_Piece], tuple | None, float]:
    """Pose increments over [t0, t1] (the first sample at or before t0), interpolated at both ends;
    after the last sample its increment's twist rate is held for ``max_hold_s``."""
    out, last, t_end = [], None, t0
    first = max(0, bisect.bisect_right([s.stamp for s in samples], t0) - 1)
    for i in range(max(first, 1), len(samples)):
        a, b = samples[i - 1], samples[i]
        if a.stamp >= t1:
            break
        span = b.stamp - a.stamp
        xi = gtsam.Pose2.Logmap(gtsam.Pose2(*a.pose).between(gtsam.Pose2(*b.pose)))
        C = pose_increment_cov(xi, conf) if b.cov is None else np.asarray(b.cov, float).reshape(3, 3)
        last = (xi / span, b.stamp, C / span)
        start, end = max(a.stamp, t0), min(b.stamp, t1)
        if end > start:
            out.append(_Piece(last[0], end - start, last[2] * (end - start), True))
            t_end = end
    if last is None:        # a single sample at or before t0: it anchors the frame, no motion known yet
        return out, None, t0
    if t_end < t1:
        hold_end = min(t1, last[1] + conf["max_hold_s"])
        if hold_end > t_end:
            out.append(_Piece(last[0], hold_end - t_end, last[2] * (hold_end - t_end), True))
            t_end = hold_end
    return out, (last[0], last[1]), t_end


def pose_increment_cov(xi: np.ndarray, conf: dict) -> np.ndarray:
    """[3, 3] tangent covariance of one pose increment ``xi`` [3] from the configured noise per metre
    travelled and per radian turned (``odometry.pose``)."""
    pc = conf["pose"]
    d, a = float(np.hypot(xi[0], xi[1])), abs(float(xi[2]))
    var_t = pc["sigma_xy_per_m"] ** 2 * d + pc["min_sigma_xy"] ** 2
    var_r = pc["sigma_yaw_per_rad"] ** 2 * a + pc["sigma_yaw_per_m"] ** 2 * d + pc["min_sigma_yaw"] ** 2
    return np.diag([var_t, var_t, var_r])


def _gap_piece(last: tuple, t_start: float, t_stop: float, conf: dict) -> _Piece:
    """Motion model over a gap [t_start, t_stop] with no odometry: the last twist rate continues; its
    speed and yaw-rate errors grow linearly with the time since the reading (``sigma_acc`` m/s²,
    ``sigma_yaw_acc`` rad/s²), taken at the middle of the gap as constant errors over it."""
    rate, stamp = last[0], last[1]
    gc = conf["gap"]
    dt = t_stop - t_start
    age = (t_start - stamp) + 0.5 * dt
    s_v, s_w = gc["sigma_acc"] * age + gc["sigma_v"], gc["sigma_yaw_acc"] * age + gc["sigma_w"]
    Q = np.diag([(s_v * dt) ** 2, gc["sigma_lat"] ** 2 * dt + conf["min_var"], (s_w * dt) ** 2])
    return _Piece(np.asarray(rate, float), dt, Q, False)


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
