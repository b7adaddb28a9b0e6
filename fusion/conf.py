"""The fusion engine's structured config: every key of :data:`fusion.engine.default_conf` with its type.

Light on purpose (no gtsam, no torch): the service's settings and the CLIs check a ``fusion`` section
against it without building an engine. Units: metres, radians, seconds (ENU map axes).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Literal

from pureacl.config import Section, list_field, structured

__all__ = ["EngineConf", "DriftConf", "default_engine_conf", "default_drift_conf"]

Kernel = Literal["huber", "cauchy", "none"]


@dataclass
class Isam2Conf:
    relinearize_threshold: list[float] = list_field(0.25, 0.25, 0.05)
    state_relinearize_threshold: float = 1.0
    relinearize_skip: int = 1
    factorization: Literal["CHOLESKY", "QR"] = "CHOLESKY"
    find_unused_factor_slots: bool = True


@dataclass
class GapConf:
    """Beyond ``max_hold_s``: the last twist rate continues, its speed / yaw-rate errors growing with the time
    since the reading (m/s + m/s^2 x age, rad/s + rad/s^2 x age; lateral slip m^2/s)."""

    sigma_v: float = 0.5
    sigma_acc: float = 1.5
    sigma_w: float = 0.05
    sigma_yaw_acc: float = 0.15
    sigma_lat: float = 0.5


@dataclass
class PoseOdometryConf:
    """Pose-form odometry (add_odometry_pose) without a covariance: noise per metre travelled and per radian
    turned (m / sqrt(m), rad / sqrt(rad), rad / sqrt(m)) plus a floor per increment (defaults: S-PTAM stereo
    SLAM on KITTI 00 over 10-frame increments)."""

    sigma_xy_per_m: float = 0.06
    sigma_yaw_per_rad: float = 0.02
    sigma_yaw_per_m: float = 0.005
    min_sigma_xy: float = 0.002
    min_sigma_yaw: float = 0.0002


@dataclass
class OdometryConf:
    var_scale: float = 1.0           # multiplies the readings' own variances
    rel_sigma_v: float = 0.015       # slowly varying speed-scale error (fraction; set to the odometry's)
    sigma_w_bias: float = 0.002      # slowly varying gyro bias, rad/s
    corr_time: float = 1.0           # seconds: how long those errors stay correlated
    lateral_sigma: float = 0.03      # slip, m per sqrt(m) (KITTI OXTS: a car's real side-slip)
    yaw_sigma_per_m: float = 0.002   # rad per sqrt(m)
    min_var: float = 1e-10
    no_odom_sigma: list[float] = list_field(2.0, 0.3)  # m/s, rad/s per sqrt(s) before any odometry
    max_hold_s: float = 0.5          # a reading (or the last pose increment's rate) is held at most this long
    gap: GapConf = field(default_factory=GapConf)
    pose: PoseOdometryConf = field(default_factory=PoseOdometryConf)


@dataclass
class StatesConf:
    """Sensor errors as states (GTSAM variables per frame): the odometry's speed-scale error and gyro bias
    (Point2 C(k), random walk; the odometry's rel_sigma_v / sigma_w_bias / corr_time white-noise terms are
    then left out) and a first-order Gauss-Markov GPS bias per receiver (Point2 per frame, ENU metres).
    With gps_multipath_sigma > 0 (exact step only) each receiver's error is the slow bias plus a second, fast
    Gauss-Markov process, its multipath (std gps_multipath_sigma, correlation time gps_multipath_tau_s):
    B_r(k) is then the whole error a fix sees and P_r(k) its multipath part (fusion.factors.
    two_gauss_markov_factors; a receiver's jump statistics map to them: shot_noise_gauss_markov)."""

    odometry: bool = True
    scale_sigma: float = 0.03        # prior std: fraction
    gyro_bias_sigma: float = 0.01    # prior std: rad/s
    scale_rw: float = 0.001          # random walk per sqrt(s)
    gyro_bias_rw: float = 0.0005
    gps_bias: bool = True
    gps_bias_sigma: float = 2.0      # m
    gps_bias_tau_s: float = 60.0     # s
    gps_bias_step: str = "exact"     # exact | builtin (fusion.factors.gauss_markov_factors)
    gps_multipath_sigma: float = 0.0  # m per axis; 0: no multipath state
    gps_multipath_tau_s: float = 2.0  # s
    gps_receivers: list[str] = list_field("default")   # names for add_gps(receiver=)


@dataclass
class MapOffsetConf:
    """Map misregistration as a state: a Point2 M(k) per frame (ENU metres; the satellite map images the world
    shifted by it, so a PureACL fix measures Pose2(t + m, yaw)), a random walk of rw_sigma m per sqrt(s)
    inside a map area (a square cell of area_m metres of the map; 0: one area) and a fresh prior on entering
    an area: that area's entry in ``prior`` ({"area": id, "offset": [m, m], "sigma": [m, m]}, e.g. the
    map_offsets() of an earlier drive), else zero mean with prior_sigma_m. Observed through GPS over time."""

    enabled: bool = False
    prior_sigma_m: float = 1.0
    rw_sigma: float = 0.001
    area_m: float = 0.0
    prior: list[dict[str, Any]] = list_field()


@dataclass
class InlierPolicyConf:
    """PureACL's calibrated inlier probability p (quality.inlier_prob, where the checkpoint has an inlier
    model): below min_prob the fix is rejected; weight: covariance / max(p, 0.05); mixture: a fix that also
    brings its inlier component's covariance (add_visual cov_inlier_map) enters, once accepted, as a
    max-mixture of that component (weight p) and the outlier one (1 - p; covariance such that the mixture's is
    the fix's cov_map): fusion.factors.visual_mixture_factor."""

    min_prob: float = 0.0
    weight: bool = False
    mixture: bool = False


@dataclass
class VisualConf:
    kernel: Kernel | None = "huber"   # robust kernel (none or null: Gaussian)
    k: float = 3.0                   # kernel width, sigmas
    gate: bool = True
    gate_prob: float = 0.999
    cov_scale: float = 1.0
    nonconverged: Literal["reject", "inflate"] = "reject"
    inflate: float = 25.0            # covariance factor of a non-converged fix (nonconverged: inflate)
    frame_tol_s: float = 0.005       # a fix given by stamp attaches to a frame this close
    inlier: InlierPolicyConf = field(default_factory=InlierPolicyConf)


@dataclass
class GpsConf:
    kernel: Kernel | None = "huber"   # robust kernel (none or null: Gaussian)
    k: float = 3.0
    gate: bool = True
    gate_prob: float = 0.999
    cov_scale: float = 1.0
    max_dt: float = 0.1              # a fix attaches to a frame at most this far away in time


@dataclass
class StartupConf:
    min_span_m: float = 15.0
    min_fixes: int = 5
    pos_sigma: float = 5.0
    yaw_sigma: float = 0.3
    min_visual_support: int = 2
    visual_cov_scale: float = 4.0


@dataclass
class KidnapConf:
    """Re-initialise after this many gate rejections in a row (PureACL; GPS alone needs a longer streak, since
    a GPS bias must not override good PureACL fixes; an accepted PureACL result resets both)."""

    consecutive: int = 20
    min_time_s: float = 2.0
    consecutive_gps: int = 50
    min_time_gps_s: float = 10.0
    # and, with divergence_window_s > 0, when accepted fixes persistently disagree with the estimate: the mean
    # innovation of the fixes accepted in the last divergence_window_s (at least divergence_min_fixes) fails a
    # chi-square(3) test at divergence_prob (fusion.initializer.Divergence). Off by default: PureACL's errors
    # are correlated in time, and on real model fixes in the closed loop it restarted the engine on a run of
    # wrong ones (docs/RESULTS.md "Divergence of accepted fixes"); for fix sources with independent errors
    divergence_window_s: float = 0.0
    divergence_min_fixes: int = 10
    divergence_prob: float = 0.99999999


@dataclass
class EngineConf:
    mode: Literal["fixed_lag", "full"] = "fixed_lag"  # fixed_lag: bounded cost, hours-long drives; full: iSAM2 over all
    lag_s: float = 10.0              # fixed-lag window, seconds (delayed results older than this: too_late)
    record: bool = False             # keep the measurement log in memory (to_log / write_log)
    store_graph: bool = True         # keep every factor for smooth() (full mode)
    odom_keep_s: float = 2.0         # odometry history kept behind the newest frame (predict)
    keep_trajectory: bool = True     # fixed lag: keep final estimates of marginalised frames (24 B/frame)
    max_pending_decisions: int = 10000   # decisions() buffer (oldest dropped, counted, if never drained)
    max_rejected: int = 100000       # rejected measurements kept for rejected() / offline re-gating
    isam2: Isam2Conf = field(default_factory=Isam2Conf)
    odometry: OdometryConf = field(default_factory=OdometryConf)
    states: StatesConf = field(default_factory=StatesConf)
    map_offset: MapOffsetConf = field(default_factory=MapOffsetConf)
    visual: VisualConf = field(default_factory=VisualConf)
    gps: GpsConf = field(default_factory=GpsConf)
    startup: StartupConf = field(default_factory=StartupConf)
    kidnap: KidnapConf = field(default_factory=KidnapConf)
    # offline smoothing (batch_problem): odometry links two segments unless the link fails this chi-square
    # gate (a true discontinuity, kidnap or sensor jump, is tens of sigmas; a spurious re-init is not)
    link_prob: float = 0.9999


def default_engine_conf() -> Section:
    """A fresh default engine conf (a :class:`~pureacl.config.Section` of :class:`EngineConf`)."""
    return structured(EngineConf)


@dataclass
class DriftVisualConf:
    """The PureACL fixes of the drift experiment: simulated from the truth (per-axis body-frame noise, a share
    of outliers, a delay) unless ``pureacl drift --visual model`` runs the model (it then sets mode)."""

    mode: Literal["simulated", "model"] = "simulated"
    sigma_lat: float = 0.3
    sigma_long: float = 0.5
    sigma_yaw_deg: float = 1.0
    outlier_share: float = 0.0
    outlier_min_m: float = 5.0
    outlier_max_m: float = 20.0
    outlier_yaw_deg: float = 10.0
    every: int = 1                   # a fix on every n-th frame
    delay_s: float = 0.3
    seed: int = 1
    map_offset_m: list[float] = list_field(0.0, 0.0)   # the map's misregistration (map = world + offset)


@dataclass
class DriftConf:
    visual: DriftVisualConf = field(default_factory=DriftVisualConf)
    engine: dict[str, Any] = field(default_factory=dict)   # overrides of fusion.engine.default_conf
    rpe_m: float = 100.0             # RPE segment length


def default_drift_conf() -> Section:
    """A fresh default drift-experiment conf (:class:`DriftConf`)."""
    return structured(DriftConf)
