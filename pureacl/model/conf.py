"""The model's structured config: every key of :attr:`pureacl.model.PureACL.default_conf` with its type.

Light on purpose (no torch): ``pureacl.config.structured(ModelConf)`` is the default, and a checkpoint's
stored conf, a YAML file or ``key=value`` overrides are checked against these declarations.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

from ..config import Section, list_field, structured

__all__ = ["ModelConf", "BackboneConf", "EmbeddingConf", "ConfidenceConf", "KeypointsConf", "CameraFusionConf",
           "BasinConf", "OptimizerConf", "LossConf", "UncertaintyConf", "InputConf", "default_model_conf"]


@dataclass
class BackboneConf:
    """The U-Net: encoder widths, the first stride and the three output levels (coarse to fine)."""

    encoder_channels: list[int] = list_field(16, 32, 64, 64)
    first_stride: int = 2
    output_strides: list[int] = list_field(8, 4, 2)
    feature_dims: list[int] = list_field(16, 16, 16)
    norm: Literal["group", "batch", "none"] = "group"


@dataclass
class EmbeddingConf:
    """The camera-aware spatial embedding (3 extra input channels)."""

    enabled: bool = True
    max_distance: float = 200.0
    sat_height: float = -1.0
    no_ground_value: float = 0.0
    # satellite embedding relative to T_init (trained design); as a diagnostic of a per-area feature cache, to
    # a north-up reference sat_reference_offset_m (E, N) from T_init ("area"; docs/BENCHMARKS.md "LM and frame
    # speed, round 2"); or none (zeros in its channels: the satellite features depend on the patch alone, so
    # one patch's features serve every prior inside it; needs weights trained so)
    # "heads": the satellite U-Net's trunk gets zeros (prior-free, cacheable per patch) and the embedding of the
    # prior enters at the output heads instead, as 3 extra head input channels (zeros for the ground views)
    sat_reference: Literal["init", "area", "none", "heads"] = "init"
    sat_reference_offset_m: list[float] = list_field(0.0, 0.0)


@dataclass
class ConfidenceConf:
    mode: Literal["dual", "single"] = "dual"   # dual (V and O) | single (ablation: one map, O = 1)


@dataclass
class KeypointsConf:
    mode: Literal["vokd", "uniform", "random"] = "vokd"
    num_per_camera: int = 256
    patch_size: int = 8
    max_distance: float = 100.0


@dataclass
class CameraFusionConf:
    mode: Literal["max", "mean"] = "max"   # how the cameras' confidences are fused


@dataclass
class BasinConf:
    """Inference only: a dense cost search over the prior's window on one level; the LM starts in its best
    basin, and its landscape feeds the covariance."""

    enabled: bool = False
    xy_m: float = 6.0
    xy_step_m: float = 1.5
    yaw_deg: float = 15.0
    yaw_step_deg: float = 3.0
    sep_m: float = 2.0
    sep_deg: float = 5.0
    temperature: float = 0.05
    max_points: int = 128
    level: int = 0   # 0 coarsest ... 2 finest
    # where the LM starts: "best" (the best basin's grid pose) or "prior" (the prior itself; the search then
    # only informs the covariance and the quality features, e.g. basin_shift_m). On a place unlike the
    # training data the coarse landscape's best basin is often wrong (docs/RESULTS.md "Round 5")
    start: Literal["best", "prior"] = "best"


@dataclass
class OptimizerConf:
    """The Levenberg-Marquardt refinement, per level."""

    iterations: int = 20
    train_iterations: int = 5
    damping: float = 0.01
    learn_damping: bool = True
    robust: Literal["cauchy", "huber", "l2"] = "cauchy"
    robust_scale: float = 0.25
    grad_mode: Literal["central", "bilinear"] = "central"
    early_stop: bool = True
    tol_translation: float = 1e-4
    tol_yaw: float = 1e-5
    min_points: int = 4
    detach_between_levels: bool = True
    backend: Literal["auto", "cpp", "torch"] = "auto"   # inference without gradients (pureacl.model.lm_fast)
    basin: BasinConf = field(default_factory=BasinConf)


@dataclass
class LossConf:
    pab_alpha: float = 10.0
    pab_weight: float = 1.0
    reproj_weight: float = 1.0
    # > 0 adds yaw/<l> = lever * |yaw error| per level (a point at that range): the keypoints' mean range is
    # ~10 m, so their reprojection barely sees sub-degree yaw errors
    yaw_lever_m: float = 0.0
    # > 0: BCE of O on every ground level against the batch's ground_mask (simulator occluder masks;
    # -1 = unknown pixels are ignored)
    ground_weight: float = 0.0
    # > 0: PAB's ratio term against contrast_poses random wrong poses contrast_min_m..contrast_max_m and up
    # to contrast_yaw_deg from the truth, per level: rewards a landscape whose minimum is sharp at the truth
    contrast_weight: float = 0.0
    contrast_poses: int = 8
    contrast_min_m: float = 1.0
    contrast_max_m: float = 5.0
    contrast_yaw_deg: float = 10.0
    # > 0: InfoNCE of the descriptors, per level: each ground keypoint's feature must pick the satellite
    # feature at its own true map position among those of the other keypoints (nce_points per sample;
    # pairs closer than nce_min_sep_m on the map are not negatives). Rewards features that vary over the
    # ground, which the pose losses alone do not (docs/RESULTS.md "The selection and the features")
    nce_weight: float = 0.0
    nce_temperature: float = 0.1
    nce_points: int = 128
    nce_min_sep_m: float = 2.0


@dataclass
class UncertaintyConf:
    """The calibrated uncertainty (``pureacl eval --study calibrate``): ``quality.inlier_prob`` p =
    sigmoid(inlier_coef . features + inlier_bias) over the inlier features (an empty coef: no inlier model,
    p = 1) and cov_map = s * (cov_scale * Sigma_LM + basin_weight * Sigma_basin) + outlier_weight * (1 - p) *
    diag(outlier_cov), with the per-frame scale s = exp(scale_coef . features + scale_bias) over the same
    features (an empty scale_coef: s = 1)."""

    basin_weight: float = 0.0
    outlier_weight: float = 0.0
    outlier_cov: list[float] = list_field(1.0, 1.0, 0.01)
    inlier_coef: list[float] = list_field()
    inlier_bias: float = 0.0
    inlier_features: list[str] = list_field()   # names (INLIER_FEATURE_FNS) of inlier_coef; []: INLIER_FEATURES
    scale_coef: list[float] = list_field()      # over inlier_features (raw units), the heteroscedastic form
    scale_bias: float = 0.0


@dataclass
class TrackingUncertaintyConf(UncertaintyConf):
    """A second uncertainty model, fitted for priors as close as tracking gives them (``pureacl eval --study
    calibrate --as tracking`` with offsets within ``prior_ranges``: lateral m, longitudinal m, yaw deg, half
    widths of the uniform prior noise). The ±5 m / ±15° model spends most of its width on the wrong basins that
    far priors fall into; near the truth they are rare, so there it is several times too wide (docs/RESULTS.md
    "Round 8: an uncertainty model for tracking"). Used where the caller passes a prior covariance within
    half of those ranges (:meth:`pureacl.model.PureACL.tracking_applies`), if ``enabled``."""

    enabled: bool = False
    cov_scale: float = 1.0
    prior_ranges: list[float] = list_field(1.0, 1.0, 2.0)
    # multiplies the yaw variance of this model's covariance (and of its inlier component; the yaw
    # covariances by its square root), fitted in the closed loop (benchmarks/loop_fixes.py); 1: as calibrated
    yaw_var_scale: float = 1.0


@dataclass
class InputConf:
    """The input the model was trained at, recorded by the first training forward pass: image_size [W, H] of
    every ground camera (other sizes are resized to it, K scaled with them), sat_size (px) and sat_mpp
    (m/px) of the satellite patch (see native_patch)."""

    image_size: list[int] | None = None
    sat_size: int | None = None
    sat_mpp: float | None = None


@dataclass
class ModelConf:
    backbone: BackboneConf = field(default_factory=BackboneConf)
    embedding: EmbeddingConf = field(default_factory=EmbeddingConf)
    confidence: ConfidenceConf = field(default_factory=ConfidenceConf)
    keypoints: KeypointsConf = field(default_factory=KeypointsConf)
    fusion: CameraFusionConf = field(default_factory=CameraFusionConf)
    optimizer: OptimizerConf = field(default_factory=OptimizerConf)
    loss: LossConf = field(default_factory=LossConf)
    cov_scale: float = 1.0   # calibration factor of the LM covariance, fitted on held-out data
    uncertainty: UncertaintyConf = field(default_factory=UncertaintyConf)
    uncertainty_tracking: TrackingUncertaintyConf = field(default_factory=TrackingUncertaintyConf)
    input: InputConf = field(default_factory=InputConf)


def default_model_conf() -> Section:
    """A fresh default model conf (a :class:`~pureacl.config.Section` of :class:`ModelConf`)."""
    return structured(ModelConf)
