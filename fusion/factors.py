"""Factors, noise models, odometry integration and Mahalanobis gating.

Built-in GTSAM factors wherever one exists; two small ``CustomFactor`` s for the sensor-error
states (odometry with its error state, biased GPS), each checked against numerical derivatives in
tests/fusion (the Gauss-Markov bias steps are built-in ``BetweenFactorPoint2`` + ``PriorFactorPoint2``).

Without a bias state GPS is a :class:`gtsam.PoseTranslationPrior2D`: its residual is ``t - t_gps``
in **world** (ENU) axes, so the ENU covariance of the receiver enters unchanged (a Python
``CustomFactor`` doing the same maths takes the GIL on every linearisation and measured about 5x
slower per update). With the Gauss-Markov bias state (the default) no built-in factor exists for
``t + b - t_gps``, hence :func:`gps_bias_factor`.
"""

from __future__ import annotations

import bisect
import math
from dataclasses import dataclass
from functools import partial

import gtsam
import numpy as np

from .adapter import cov_map_to_body, frame_key

__all__ = [
    "robust_noise", "visual_factor", "gps_factor", "between_factor", "prior_factor", "OdomSample",
    "integrate_odometry", "visual_innovation", "gps_innovation", "Ad_inv", "PoseOdomSample", "pose_increment_cov",
    "odom_state_key", "gps_bias_key", "state_jacobian", "corrected", "odom_state_factor", "gauss_markov_factors",
    "gps_bias_factor", "gauss_markov_start_sigma", "point_prior", "random_walk_factor", "map_offset_key",
    "visual_offset_factor", "shift_fix", "GM_STEPS", "gps_multipath_key", "two_gauss_markov_factors",
    "two_gauss_markov_priors", "shot_noise_gauss_markov", "visual_mixture_factor", "mixture_component",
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


# sensor-error states -------------------------------------------------------------------------
# Odometry errors: C(k) = (s, b), the speed-scale error (measured v = (1 + s) v_true) and the gyro bias
# (measured w = w_true + b) in force from frame k on; a random walk from frame to frame. GPS bias of
# receiver r: a first-order Gauss-Markov Point2 B_r(k) per frame (ENU metres); with a multipath state,
# B_r(k) is the receiver's whole error (slow bias + multipath) and P_r(k) its multipath part.
STATE_CHARS = {"odom": "c", "gps": "bdefgh", "multipath": "pqrstu", "map": "m"}


def odom_state_key(index: int) -> int:
    """GTSAM key of frame ``index``'s odometry-error state (speed scale, gyro bias)."""
    return gtsam.symbol(STATE_CHARS["odom"], int(index))


def gps_bias_key(index: int, receiver: int = 0) -> int:
    """GTSAM key of receiver ``receiver``'s GPS bias at frame ``index``."""
    return gtsam.symbol(STATE_CHARS["gps"][receiver], int(index))


def gps_multipath_key(index: int, receiver: int = 0) -> int:
    """GTSAM key of receiver ``receiver``'s multipath error P_r(k) at frame ``index`` (ENU metres)."""
    return gtsam.symbol(STATE_CHARS["multipath"][receiver], int(index))


def map_offset_key(index: int) -> int:
    """GTSAM key of frame ``index``'s map-offset state M(k) (Point2, ENU metres)."""
    return gtsam.symbol(STATE_CHARS["map"], int(index))


def state_jacobian(samples: list[OdomSample], t0: float, t1: float, conf: dict, delta0: gtsam.Pose2,
                   eps: tuple[float, float] = (1e-4, 1e-5)) -> np.ndarray:
    """[3, 2] ``d Log(delta0^-1 delta(c)) / dc`` at c = 0 for the velocity odometry over [t0, t1], where
    ``delta(c)`` integrates the corrected readings ``v / (1 + s)``, ``w - b`` (central differences)."""
    stamps = [o.stamp for o in samples]
    samples = samples[max(0, bisect.bisect_right(stamps, t0) - 1):bisect.bisect_left(stamps, t1)]
    J = np.zeros((3, 2))
    for i, h in enumerate(eps):
        cols = []
        for sign in (1.0, -1.0):
            c = np.zeros(2)
            c[i] = sign * h
            d, _, _ = integrate_odometry(corrected(samples, c), t0, t1, conf)
            cols.append(gtsam.Pose2.Logmap(delta0.between(d)))
        J[:, i] = (cols[0] - cols[1]) / (2 * h)
    return J


def corrected(samples: list[OdomSample], c: np.ndarray) -> list[OdomSample]:
    """Readings with the odometry errors ``c = (s, b)`` removed: ``v / (1 + s)``, ``w - b``."""
    return [OdomSample(o.stamp, o.v / (1.0 + c[0]), o.w - c[1], o.var_v, o.var_w) for o in samples]


def odom_state_factor(i: int, j: int, delta0: gtsam.Pose2, J: np.ndarray, cov: np.ndarray) -> gtsam.CustomFactor:
    """Odometry between frames i and j with the error state C(i): ``e = Log(delta0^-1 T_i^-1 T_j) - J c``
    (the built-in ``BetweenFactorPose2`` residual, less the first-order effect ``J c`` of the odometry
    errors, ``J`` [3, 2] from :func:`state_jacobian`), noise ``cov`` [3, 3] in the tangent. The pose
    Jacobians are the built-in factor's own (evaluated in C++); ``de/dc = -J``."""
    noise = gtsam.noiseModel.Gaussian.Covariance(np.asarray(cov, float))
    unit = gtsam.BetweenFactorPose2(frame_key(i), frame_key(j), delta0, gtsam.noiseModel.Unit.Create(3))
    keys = [frame_key(i), frame_key(j), odom_state_key(i)]
    return gtsam.CustomFactor(noise, keys, partial(_odom_state_error, unit, np.asarray(J, float)))


def _odom_state_error(unit: gtsam.BetweenFactorPose2, J: np.ndarray, this: gtsam.CustomFactor,
                      values: gtsam.Values, H: list[np.ndarray] | None) -> np.ndarray:
    c = values.atPoint2(this.keys()[2])
    if H is None:
        return unit.unwhitenedError(values) - J @ c
    A, b = unit.linearize(values).jacobian()       # unit noise: A = [de/dT_i, de/dT_j], b = -e
    H[0] = A[:, :3]
    H[1] = A[:, 3:]
    H[2] = -J
    return -b - J @ c


GM_STEPS = ("builtin", "exact")


def gauss_markov_factors(key_i: int, key_j: int, dt: float, sigma: float, tau: float, step: str = "exact"
                         ) -> tuple[gtsam.NonlinearFactor, ...]:
    """A first-order Gauss-Markov bias (std ``sigma``, correlation time ``tau``) over one step ``dt``.

    ``exact`` (default since round 8): the discrete step ``b_j = a b_i + w``, ``a = exp(-dt / tau)``,
    ``w ~ N(0, sigma² (1 - a²))``, GTSAM's built-in ``JacobianFactor`` (``-a I``, ``I``) in a
    ``LinearContainerFactor`` (exact: Point2 is a vector space). Every bias, the newest included, has the
    process's variance ``sigma²`` and correlation ``exp(-|t| / tau)``.

    ``builtin`` (the default until round 8): a random walk ``b_j - b_i`` of diffusion ``D = 2 sigma² / tau``
    and a weak zero prior on ``b_j`` of information rate ``r = 1 / (2 tau sigma²)``: the continuous limit
    of the exact step's interior terms, ``(b' + b / tau)² / (2 D)`` with the cross term integrated away.
    So every bias inside a chain has the process's variance ``sigma²`` and correlation
    ``exp(-|t| / tau)``; the newest one, missing the boundary term, has ``2 sigma²`` until later frames
    come (a conservative filter: on the KITTI OXTS case, GPS + odometry's mean NEES 1.92 online against
    2.71 with the exact step, 20 seeds; docs/RESULTS.md "Round 8"). Start a chain with
    :func:`gauss_markov_start_sigma`. (Until round 7 the pull was ``r = 2 / (tau sigma²)``, which gives
    the newest bias ``sigma²`` but every earlier one ``sigma² / 2`` and correlation time ``tau / 2``: a
    100-s mean of the bias 2.9x too certain, which made GPS + odometry over-confident; docs/RESULTS.md.)"""
    if step == "exact":
        a = float(np.exp(-dt / tau))
        noise = gtsam.noiseModel.Isotropic.Sigma(2, max(sigma * np.sqrt(1 - a * a), 1e-9))
        lin = gtsam.Values()
        lin.insert(key_i, np.zeros(2))
        lin.insert(key_j, np.zeros(2))
        jf = gtsam.JacobianFactor(key_i, -a * np.eye(2), key_j, np.eye(2), np.zeros(2), noise)
        return (gtsam.LinearContainerFactor(jf, lin),)
    if step != "builtin":
        raise ValueError(f"Gauss-Markov step {step!r}: choose from {GM_STEPS}")
    rw = gtsam.BetweenFactorPoint2(key_i, key_j, np.zeros(2),
                                   gtsam.noiseModel.Isotropic.Sigma(2, sigma * np.sqrt(2.0 * dt / tau)))
    pull = gtsam.PriorFactorPoint2(key_j, np.zeros(2),
                                   gtsam.noiseModel.Isotropic.Sigma(2, sigma * np.sqrt(2.0 * tau / max(dt, 1e-6))))
    return rw, pull


def _linear(keys_coeffs: list[tuple[int, float]], sigma: float) -> gtsam.NonlinearFactor:
    """``sum_i c_i x_i ~ N(0, sigma² I)`` over Point2 keys, exact (linear). Up to three keys: a built-in
    JacobianFactor linearised at zero in a ``LinearContainerFactor``; four (no such constructor in the Python
    wrapper): a ``CustomFactor`` with the same constant Jacobians."""
    noise = gtsam.noiseModel.Isotropic.Sigma(2, max(float(sigma), 1e-9))
    if len(keys_coeffs) <= 3:
        lin = gtsam.Values()
        args: list = []
        for key, c in keys_coeffs:
            lin.insert(key, np.zeros(2))
            args += [key, c * np.eye(2)]
        return gtsam.LinearContainerFactor(gtsam.JacobianFactor(*args, np.zeros(2), noise), lin)
    coeffs = [float(c) for _, c in keys_coeffs]
    return gtsam.CustomFactor(noise, [key for key, _ in keys_coeffs], partial(_linear_error, coeffs))


def _linear_error(coeffs: list[float], this: gtsam.CustomFactor, values: gtsam.Values,
                  H: list[np.ndarray] | None) -> np.ndarray:
    keys = this.keys()
    if H is not None:
        for i, c in enumerate(coeffs):
            H[i] = c * _I2
    return sum(c * values.atPoint2(k) for c, k in zip(coeffs, keys))


def two_gauss_markov_factors(e_i: int, p_i: int, e_j: int, p_j: int, dt: float, slow: tuple[float, float],
                             fast: tuple[float, float]) -> tuple[gtsam.LinearContainerFactor, ...]:
    """One step ``dt`` of a receiver error ``E = b + p``, the sum of two independent first-order Gauss-Markov
    processes: the slow bias ``b`` and the multipath ``p`` (``slow``, ``fast``: (std, correlation time)).
    The states are ``E`` (what a GPS fix sees, ``t + E - p_gps``) and ``p``; with ``a = exp(-dt / tau)``:
    ``(E_j - p_j) - a_b (E_i - p_i) ~ N(0, sb² (1 - a_b²))`` and ``p_j - a_p p_i ~ N(0, sp² (1 - a_p²))``,
    both exact (linear). Start a chain with :func:`two_gauss_markov_priors`."""
    (sb, tb), (sp, tp) = slow, fast
    ab, ap = float(np.exp(-dt / tb)), float(np.exp(-dt / tp))
    return (_linear([(e_j, 1.0), (p_j, -1.0), (e_i, -ab), (p_i, ab)], sb * np.sqrt(1 - ab * ab)),
            _linear([(p_j, 1.0), (p_i, -ap)], sp * np.sqrt(1 - ap * ap)))


def two_gauss_markov_priors(e: int, p: int, sigma_slow: float, sigma_fast: float
                            ) -> tuple[gtsam.LinearContainerFactor, ...]:
    """The stationary start of :func:`two_gauss_markov_factors`' chain: ``E - p ~ N(0, sb²)``, ``p ~ N(0, sp²)``."""
    return _linear([(e, 1.0), (p, -1.0)], sigma_slow), _linear([(p, 1.0)], sigma_fast)


def shot_noise_gauss_markov(rate_hz: float, sigma_m: float, duration_s: tuple[float, float]) -> tuple[float, float]:
    """(std, correlation time) of the Gauss-Markov process with the same variance and the same integral of its
    autocovariance (the same low-frequency power) as piecewise-constant multipath events: Poisson arrivals at
    ``rate_hz``, each an offset ``N(0, sigma_m²)`` per axis lasting ``d ~ U(duration_s)``. Its autocovariance
    is ``rate sigma_m² E[max(d - |t|, 0)]``: variance ``rate sigma_m² E[d]``, integral ``rate sigma_m² E[d²]``,
    so ``tau = E[d²] / (2 E[d])`` (``pureacl sim``'s 0.01 Hz, 6 m, 2-6 s: std 1.2 m, tau 2.17 s)."""
    lo, hi = (float(v) for v in duration_s)
    mean_d = 0.5 * (lo + hi)
    mean_d2 = (hi**3 - lo**3) / (3.0 * (hi - lo)) if hi > lo else lo * lo
    return float(np.sqrt(rate_hz * sigma_m**2 * mean_d)), (mean_d2 / (2.0 * mean_d) if mean_d > 0 else 0.0)


def gauss_markov_start_sigma(sigma: float, step: str = "exact") -> float:
    """Prior std of a chain's first bias: ``sigma`` for the exact step; ``sqrt(2) sigma`` for the built-in one,
    whose interior pull adds the rest, so that the first bias too has the variance ``sigma²``."""
    return float(sigma) * (np.sqrt(2.0) if step == "builtin" else 1.0)


def gps_bias_factor(index: int, receiver: int, p_enu: np.ndarray, cov_enu: np.ndarray, kernel: str | None,
                    k: float) -> gtsam.CustomFactor:
    """GPS fix of a biased receiver: ``e = t + b - p_gps`` in ENU metres (cov ``cov_enu`` [2, 2]);
    ``de/dT = [R(yaw), 0]`` (right perturbation), ``de/db = I``."""
    z = np.asarray(p_enu, float).reshape(2)
    keys = [frame_key(index), gps_bias_key(index, receiver)]
    return gtsam.CustomFactor(robust_noise(cov_enu, kernel, k), keys, partial(_gps_bias_error, z))


def _gps_bias_error(z: np.ndarray, this: gtsam.CustomFactor, values: gtsam.Values,
                    H: list[np.ndarray] | None) -> np.ndarray:
    k = this.keys()
    x, b = values.atPose2(k[0]), values.atPoint2(k[1])
    if H is not None:
        th = x.theta()
        c, s = math.cos(th), math.sin(th)
        H[0] = np.array([[c, -s, 0.0], [s, c, 0.0]])
        H[1] = _I2
    return np.array([x.x() + b[0] - z[0], x.y() + b[1] - z[1]])


_I2 = np.eye(2)


def point_prior(key: int, sigmas: np.ndarray, mean: np.ndarray | None = None) -> gtsam.PriorFactorPoint2:
    """Prior on a Point2 state with per-axis ``sigmas`` [2] (zero mean unless ``mean`` [2])."""
    mu = np.zeros(2) if mean is None else np.asarray(mean, float).reshape(2)
    return gtsam.PriorFactorPoint2(key, mu, gtsam.noiseModel.Diagonal.Sigmas(np.asarray(sigmas, float)))


# map misregistration -------------------------------------------------------------------------
# The satellite map of an area images the world shifted by its offset m (ENU metres): a PureACL fix, which
# is a pose in the map's frame, measures h(X, m) = Pose2(t + m, yaw) of the vehicle's world pose
# X = (t, yaw). GPS measures t. So m is observed through the disagreement of the two over time.
def visual_offset_factor(index: int, z: gtsam.Pose2, cov_map: np.ndarray, kernel: str | None, k: float
                         ) -> gtsam.CustomFactor:
    """PureACL fix ``z`` (map frame) on frame ``index`` with its map offset M(index).

    ``e = Log(z^-1 h)``, ``h = Pose2(t + m, yaw)``: the built-in prior's residual evaluated at h, in z's
    tangent, noise ``cov_map`` [3, 3] rotated into it (as :func:`visual_factor`). Jacobians (right
    perturbations): ``de/dX = Jr^-1(e)`` (h moves with X), ``de/dm = Jr^-1(e) [R(yaw)^T; 0]``.
    """
    noise = robust_noise(cov_map_to_body(cov_map, z.theta()), kernel, k)
    keys = [frame_key(index), map_offset_key(index)]
    return gtsam.CustomFactor(noise, keys, partial(_visual_offset_error, z))


def _visual_offset_error(z: gtsam.Pose2, this: gtsam.CustomFactor, values: gtsam.Values,
                         H: list[np.ndarray] | None) -> np.ndarray:
    k = this.keys()
    x, m = values.atPose2(k[0]), values.atPoint2(k[1])
    h = gtsam.Pose2(x.x() + m[0], x.y() + m[1], x.theta())
    e = gtsam.Pose2.Logmap(z.between(h))
    if H is not None:
        Jr_inv = np.linalg.inv(gtsam.Pose2.ExpmapDerivative(e))
        c, s = math.cos(x.theta()), math.sin(x.theta())
        H[0] = Jr_inv
        H[1] = Jr_inv @ np.array([[c, s], [-s, c], [0.0, 0.0]])
    return e


def shift_fix(z: gtsam.Pose2, cov_map: np.ndarray, m: np.ndarray, P_m: np.ndarray
              ) -> tuple[gtsam.Pose2, np.ndarray]:
    """A map-frame fix moved into the world by an offset estimate ``m`` [2] (cov ``P_m`` [2, 2]): the pose
    ``Pose2(t_z - m, yaw_z)`` and map-axes covariance ``cov_map + blockdiag(P_m, 0)`` (for gating)."""
    cov = np.array(cov_map, float, copy=True)
    cov[:2, :2] += np.asarray(P_m, float)
    return gtsam.Pose2(z.x() - float(m[0]), z.y() - float(m[1]), z.theta()), cov


def random_walk_factor(key_i: int, key_j: int, sigmas_per_sqrt_s: np.ndarray, dt: float) -> gtsam.BetweenFactorPoint2:
    """Random walk of a Point2 state over ``dt`` s (built-in ``BetweenFactorPoint2`` with zero motion)."""
    sig = np.asarray(sigmas_per_sqrt_s, float) * np.sqrt(max(dt, 1e-6))
    return gtsam.BetweenFactorPoint2(key_i, key_j, np.zeros(2), gtsam.noiseModel.Diagonal.Sigmas(sig))


def visual_mixture_factor(index: int, z: gtsam.Pose2, p_inlier: float, cov_inlier_map: np.ndarray,
                          cov_outlier_map: np.ndarray, kernel: str | None, k: float, map_offset: bool = False
                          ) -> gtsam.CustomFactor:
    """PureACL fix ``z`` as a max-mixture of two Gaussians (map-axes covariances [3, 3] rotated into z's
    tangent, as :func:`visual_factor`): the inlier component (weight ``p_inlier``, ``cov_inlier_map``) and the
    outlier one (``1 - p_inlier``, ``cov_outlier_map``). Each linearisation uses the component of the higher
    likelihood at the current estimate, ``w N(e; 0, S)`` with its normaliser (Olson and Agarwal's max-mixture):
    a fix near the estimate pulls with the inlier covariance, one far off with the wide one, without a hard
    decision. The residual is the built-in prior's (or :func:`visual_offset_factor`'s with ``map_offset``),
    whitened by the chosen component; the noise model is unit (with ``kernel`` on the whitened residual)."""
    comps = []
    for w, cov_map in ((p_inlier, cov_inlier_map), (1.0 - p_inlier, cov_outlier_map)):
        S = cov_map_to_body(np.asarray(cov_map, float), z.theta())
        L = np.linalg.cholesky(0.5 * (S + S.T))
        W = np.linalg.inv(L)                                  # whitening: |W e|² = e^T S^-1 e
        const = float(np.sum(np.log(np.diag(L))) - math.log(max(float(w), 1e-12)))
        comps.append((W, const))
    keys = [frame_key(index)] + ([map_offset_key(index)] if map_offset else [])
    return gtsam.CustomFactor(robust_noise(np.eye(3), kernel, k), keys, partial(_mixture_error, z, comps))


def mixture_component(e: np.ndarray, comps: list[tuple[np.ndarray, float]]) -> int:
    """Index of the component with the lowest negative log-likelihood ``|W e|² / 2 + const`` at residual e."""
    return int(np.argmin([0.5 * float(np.sum((W @ e) ** 2)) + c for W, c in comps]))


def _mixture_error(z: gtsam.Pose2, comps: list[tuple[np.ndarray, float]], this: gtsam.CustomFactor,
                   values: gtsam.Values, H: list[np.ndarray] | None) -> np.ndarray:
    keys = this.keys()
    x = values.atPose2(keys[0])
    m = values.atPoint2(keys[1]) if len(keys) > 1 else None
    h = x if m is None else gtsam.Pose2(x.x() + m[0], x.y() + m[1], x.theta())
    e = gtsam.Pose2.Logmap(z.between(h))
    W, _ = comps[mixture_component(e, comps)]
    if H is not None:
        Jr_inv = np.linalg.inv(gtsam.Pose2.ExpmapDerivative(e))
        H[0] = W @ Jr_inv
        if m is not None:
            c, s = math.cos(x.theta()), math.sin(x.theta())
            H[1] = W @ Jr_inv @ np.array([[c, s], [-s, c], [0.0, 0.0]])
    return W @ e
