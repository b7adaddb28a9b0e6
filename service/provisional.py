"""A provisional pose for the frames before fusion's start-up, from GPS fixes and odometry.

Until the fusion engine has initialised (``FusionEngine.predict`` returns None) the service still
publishes one ``pose_fused`` per camera set, marked ``"initializing": true``. Its pose and covariance
come from here:

- odometry (forward speed, yaw rate) is dead-reckoned in its own frame ``dr`` (held readings);
- with two or more GPS fixes whose dead-reckoned positions spread enough, a 2-D rotation + translation
  maps ``dr`` to the map (least squares); its yaw variance is ``sigma_gps**2 / sum |q_i - q_mean|**2``
  plus the heading drift of the dead reckoning over the fixes' span. ``sigma_gps`` is each fix's reported
  sigma, as if the whole error of every fix were independent of the others' (conservative), unless the
  receiver's error model is known (:class:`ReceiverNoise`): then the white part of the error enters that
  way and each slowly varying part (a bias, multipath) only through its change over the fixes' span,
  ``2 sigma_k**2 (1 - exp(-T / tau_k)) / L**2`` for a span of T seconds and L metres (an error common to
  the fixes moves the fit, it does not turn it);
- otherwise the heading is unknown (yaw 0, variance ``pi**2 / 3``, that of a uniform angle) and the
  position is the newest fix, its variance grown by the square of the distance driven since;
- before any fix the position is unknown too: the ENU origin with variance :data:`UNKNOWN_VAR` m².

The covariance is in map axes (x east, y north, yaw), like every pose the service publishes.
"""

from __future__ import annotations

import bisect
import math
from collections import deque
from dataclasses import dataclass

import numpy as np

UNKNOWN_VAR = 1e12  # m²: the position is not known at all (no GPS fix yet)
UNIFORM_YAW_VAR = math.pi ** 2 / 3  # rad²: a heading uniform on the circle
MAX_YAW_SIGMA = 0.5  # rad: a fitted heading less certain than this is treated as unknown


@dataclass(frozen=True)
class ReceiverNoise:
    """A GPS receiver's error model for the provisional heading: white noise of ``white_sigma`` m per axis plus
    first-order Gauss-Markov processes ``(sigma m, tau s)`` (fusion's GPS states: bias, multipath)."""

    white_sigma: float
    slow: tuple[tuple[float, float], ...] = ()

    def heading_var(self, spread: float, span_s: float, length_m: float) -> float:
        """Variance (rad²) of the heading fitted to fixes whose dead-reckoned positions spread ``spread``
        (sum of squared distances to their mean, m²) over ``span_s`` seconds and ``length_m`` metres."""
        var = self.white_sigma ** 2 / spread
        for sigma, tau in self.slow:
            var += 2.0 * sigma ** 2 * -math.expm1(-span_s / tau) / max(length_m, 1e-6) ** 2
        return var


@dataclass
class _Fix:
    stamp: float
    p: np.ndarray  # [2] ENU m
    var: float  # m², the larger eigenvalue of the fix covariance
    q: np.ndarray | None = None  # [2] dead-reckoned position at the fix (filled per query)
    s: float = 0.0  # distance driven (dead reckoning) at the fix
    var_th: float = 0.0  # dead-reckoning heading variance at the fix


class ProvisionalPose:
    """Dead reckoning + GPS alignment for the start-up period (see the module docstring).

    Args:
        max_fixes: newest fixes used for the alignment.
        receiver: the GPS receiver's error model for the heading fit; None: each fix's reported sigma.
    """

    def __init__(self, max_fixes: int = 20, history: int = 4096, receiver: ReceiverNoise | None = None):
        self.receiver = receiver
        # dead-reckoning states at the odometry stamps: (t, [x, y, heading], distance, heading variance,
        # held reading (v, w, var_v, var_w)); a query at any stamp starts from the newest state before it
        self.states: deque[tuple[float, np.ndarray, float, float, tuple[float, float, float, float]]] = \
            deque(maxlen=history)
        self.fixes: deque[_Fix] = deque(maxlen=max_fixes)

    # inputs ---------------------------------------------------------------------------------
    def on_odom(self, stamp: float, v: float, yaw_rate: float, var_v: float, var_w: float) -> None:
        """Integrate the held reading up to ``stamp``, then hold this one (readings in stamp order)."""
        if self.states and stamp <= self.states[-1][0]:
            return
        x, s, var_th = self._advance(stamp)
        self.states.append((float(stamp), x, s, var_th, (float(v), float(yaw_rate), float(var_v), float(var_w))))

    def on_odom_pose(self, stamp: float, pose: np.ndarray, var_w: float = 1e-4) -> None:
        """Odometry in pose form: the motion since the previous pose, turned into the held speed and yaw rate
        of the interval (the dead reckoning then reproduces that motion)."""
        prev = getattr(self, "_last_pose", None)
        self._last_pose = (float(stamp), np.asarray(pose, float).copy())
        if prev is None or stamp <= prev[0]:
            return
        dt = stamp - prev[0]
        d = self._last_pose[1] - prev[1]
        c, s = np.cos(prev[1][2]), np.sin(prev[1][2])
        forward = c * d[0] + s * d[1]
        w = float(np.remainder(d[2] + np.pi, 2 * np.pi) - np.pi) / dt
        if self.states:  # the reading of [prev, stamp] is held from prev on
            t0, x0, s0, v0, _ = self.states[-1]
            if t0 == prev[0]:
                self.states[-1] = (t0, x0, s0, v0, (forward / dt, w, 0.0, var_w))
        self.on_odom(stamp, forward / dt, w, 0.0, var_w)

    def on_gps(self, stamp: float, p_enu: np.ndarray, cov: np.ndarray) -> None:
        """A fix at ``stamp`` (ENU position [2] m, covariance [2, 2] m²)."""
        var = float(np.linalg.eigvalsh(np.asarray(cov, float)).max())
        self.fixes.append(_Fix(float(stamp), np.asarray(p_enu, float)[:2].copy(), var))

    # output ---------------------------------------------------------------------------------
    def pose(self, stamp: float) -> tuple[np.ndarray, np.ndarray]:
        """Provisional (x, y, yaw) [3] and its map-axes covariance [3, 3] at ``stamp`` (only fixes and
        odometry up to ``stamp`` count, so the answer does not depend on what arrived after it)."""
        t = [st[0] for st in self.states]
        x, s, var_th = self._advance(stamp, t)
        fixes = sorted((f for f in self.fixes if f.stamp <= stamp), key=lambda f: f.stamp)
        for f in fixes:  # dead reckoning at each fix, from the odometry known now (any arrival order)
            xf, f.s, f.var_th = self._advance(f.stamp, t)
            f.q = xf[:2]
        aligned = _align(fixes, self.receiver)
        if aligned is not None:
            theta, t, var_theta, var_pos, q_mean = aligned
            c, si = math.cos(theta), math.sin(theta)
            pos = np.array([[c, -si], [si, c]]) @ x[:2] + t
            lever2 = float(np.sum((x[:2] - q_mean) ** 2))
            drift = max(var_th - fixes[-1].var_th, 0.0)  # heading drift since the newest fix
            var_xy = var_pos + lever2 * var_theta + (s - fixes[-1].s) ** 2 * drift
            yaw = math.remainder(theta + x[2], 2 * math.pi)
            return np.array([pos[0], pos[1], yaw]), np.diag([var_xy, var_xy, var_theta + drift])
        if not fixes:
            return np.zeros(3), np.diag([UNKNOWN_VAR, UNKNOWN_VAR, UNIFORM_YAW_VAR])
        f = fixes[-1]
        var_xy = f.var + (s - f.s) ** 2
        return np.array([f.p[0], f.p[1], 0.0]), np.diag([var_xy, var_xy, UNIFORM_YAW_VAR])

    # internals ------------------------------------------------------------------------------
    def _advance(self, stamp: float, stamps: list[float] | None = None) -> tuple[np.ndarray, float, float]:
        """Dead-reckoning state at ``stamp``: the newest state at or before it, moved on with its held
        reading (before the first reading: the dr origin). ``stamps``: those of :attr:`states`, if at hand."""
        i = bisect.bisect_right(stamps if stamps is not None else [st[0] for st in self.states], stamp) - 1
        if i < 0:
            return np.zeros(3), 0.0, 0.0
        t0, x0, s0, var0, (v, w, _, var_w) = self.states[i]
        dt = stamp - t0
        th = x0[2] + 0.5 * w * dt  # midpoint heading
        x = x0 + [v * dt * math.cos(th), v * dt * math.sin(th), w * dt]
        return x, s0 + abs(v) * dt, var0 + var_w * dt * dt


def _align(fixes: list[_Fix], receiver: ReceiverNoise | None = None
           ) -> tuple[float, np.ndarray, float, float, np.ndarray] | None:
    """Rotation, translation, yaw variance, position variance and dr centroid mapping dr to the map
    (least squares over the fixes), or None when the fixes do not fix the heading well enough. The yaw
    variance from the receiver's error model where given (:class:`ReceiverNoise`), else from the fixes'
    reported variances taken as independent."""
    if len(fixes) < 2:
        return None
    q = np.array([f.q for f in fixes])
    p = np.array([f.p for f in fixes])
    var = float(np.mean([f.var for f in fixes]))
    qm, pm = q.mean(0), p.mean(0)
    qc, pc = q - qm, p - pm
    spread = float(np.sum(qc ** 2))
    if spread <= 0:
        return None
    theta = math.atan2(float(np.sum(qc[:, 0] * pc[:, 1] - qc[:, 1] * pc[:, 0])), float(np.sum(qc * pc)))
    drift = fixes[-1].var_th - fixes[0].var_th
    if receiver is None:
        var_theta = var / spread + drift
    else:
        var_theta = receiver.heading_var(spread, fixes[-1].stamp - fixes[0].stamp,
                                         float(np.linalg.norm(q[-1] - q[0]))) + drift
    if var_theta > MAX_YAW_SIGMA ** 2:
        return None
    c, s = math.cos(theta), math.sin(theta)
    t = pm - np.array([[c, -s], [s, c]]) @ qm
    return theta, t, var_theta, var, qm  # GPS errors are correlated in time (a slow bias): no 1/n
