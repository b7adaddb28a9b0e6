"""Absolute measurements and their gate: the chi-square test against a predicted marginal, and the factor
an accepted measurement becomes.

Used online by :class:`fusion.engine.FusionEngine` (against the solver's marginals) and offline by
:func:`fusion.smoother.smooth_log` (re-gating against the smoothed ones); both see the same statistic.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import gtsam
import numpy as np

from . import factors as F
from .stats import chi2_ppf

__all__ = ["GateResult", "Measurement", "Gate"]


@dataclass
class GateResult:
    """Decision on one absolute measurement (never silently dropped)."""

    accepted: bool
    mahalanobis: float      # squared Mahalanobis distance of the innovation (chi-square statistic)
    threshold: float        # chi-square gate it was compared with
    reason: str             # ok | inflated | pending | gate | not_converged | too_late | unknown_frame | no_frame
    kind: str               # "gps" | "visual"
    key: int | None
    stamp: float


@dataclass
class Measurement:
    """An absolute measurement of frame ``key`` (waiting for a decision, or rejected and kept for re-gating)."""

    kind: str               # "visual" | "gps"
    key: int
    stamp: float
    z: object               # gtsam.Pose2 (visual) or np.ndarray [2] ENU m (gps)
    cov: np.ndarray         # [3, 3] map axes (visual) or [2, 2] ENU m² (gps)
    reason: str = "ok"
    extra: dict = field(default_factory=dict)   # receiver (gps); decided: an earlier decision being replaced;
    #                                             mixture (visual): (p, inlier cov, outlier cov) map axes

    @property
    def receiver(self) -> int:
        return self.extra.get("receiver", 0)


class Gate:
    """Chi-square gates (``visual.gate_prob`` on 3 DoF, ``gps.gate_prob`` on 2, ``link_prob`` on 3 for the
    odometry between two segments offline) and measurement factors.

    Args:
        conf: the engine's config (its ``visual`` and ``gps`` sections).
        map_offset: visual fixes measure pose + map offset ``M(k)`` (``map_offset.enabled``).
        gps_bias: GPS fixes measure position + receiver bias ``B_r(k)`` (``states.gps_bias``).
    """

    def __init__(self, conf: dict, map_offset: bool, gps_bias: bool):
        self.conf, self.map_offset, self.gps_bias = conf, bool(map_offset), bool(gps_bias)
        self.threshold = {"visual": chi2_ppf(conf["visual"]["gate_prob"], 3),
                          "gps": chi2_ppf(conf["gps"]["gate_prob"], 2),
                          "link": chi2_ppf(conf["link_prob"], 3)}   # offline: odometry between segments

    def state_key(self, kind: str, key: int, receiver: int = 0) -> int | None:
        """Key of the extra state a measurement of frame ``key`` sees (map offset, GPS bias), or None."""
        if kind == "visual":
            return F.map_offset_key(key) if self.map_offset else None
        return F.gps_bias_key(key, receiver) if self.gps_bias else None

    def innovation(self, kind: str, x_hat: gtsam.Pose2, P: np.ndarray, z, cov: np.ndarray,
                   state: tuple[np.ndarray, np.ndarray] | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Innovation of ``z`` against the frame estimate ``x_hat`` with tangent marginal ``P [3, 3]``, and its
        covariance: (e [3], S [3, 3]) in ``x_hat``'s tangent (visual) or (e [2], S [2, 2]) in ENU axes (GPS);
        ``state`` (mean [2], cov [2, 2]) of :meth:`state_key`'s variable where there is one."""
        if kind == "visual":
            if state is not None:
                z, cov = F.shift_fix(z, cov, *state)
            return F.visual_innovation(x_hat, P, z, cov)
        if state is not None:
            z, cov = np.asarray(z) - state[0], cov + state[1]
        return F.gps_innovation(x_hat, P, z, cov)

    def statistic(self, kind: str, x_hat: gtsam.Pose2, P: np.ndarray, z, cov: np.ndarray,
                  state: tuple[np.ndarray, np.ndarray] | None = None) -> float:
        """Squared Mahalanobis distance of :meth:`innovation`."""
        return F.mahalanobis2(*self.innovation(kind, x_hat, P, z, cov, state))

    def passes(self, kind: str, d2: float) -> bool:
        """Whether a statistic passes (always, with ``<kind>.gate: false``)."""
        return not self.conf[kind]["gate"] or d2 <= self.threshold[kind]

    def factor(self, m: Measurement):
        """The robust factor of an accepted measurement."""
        sub = self.conf[m.kind]
        if m.kind == "visual" and m.extra.get("mixture") is not None:
            p, cov_in, cov_out = m.extra["mixture"]
            return F.visual_mixture_factor(m.key, m.z, p, cov_in, cov_out, sub["kernel"], sub["k"], self.map_offset)
        if m.kind == "visual":
            make = F.visual_offset_factor if self.map_offset else F.visual_factor
            return make(m.key, m.z, m.cov, sub["kernel"], sub["k"])
        if self.gps_bias:
            return F.gps_bias_factor(m.key, m.receiver, m.z, m.cov, sub["kernel"], sub["k"])
        return F.gps_factor(m.key, m.z, m.cov, sub["kernel"], sub["k"])
