"""The structured configs of training and evaluation: one dataclass per section, turned into
:data:`~pureacl.train.trainer.DEFAULT_TRAIN_CONF`, :data:`~pureacl.train.studies.DEFAULT_EVAL_CONF` and
:data:`~pureacl.train.baseline.DEFAULT_BASELINE_CONF` by :func:`pureacl.config.structured`. Light on purpose
(no torch): the schemas can be read, checked and documented without loading the trainer.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Literal

from ..config import list_field

__all__ = ["TrainDataConf", "OptimConf", "TrainLoopConf", "OutputConf", "TrainConf",
           "AugmentConf", "BaselineConf", "ConvergenceConf", "FigureConf", "EvalConf"]


# ---------------------------------------------------------------------------------------------------------
# training (pureacl.train.trainer)


@dataclass
class TrainDataConf:
    layout: Literal["kitti", "ford"] = "kitti"                 # kitti | ford
    root: str = "data/sim_front"
    extra_roots: list[str] = list_field()  # more roots of the same layout whose train split is appended
    train_split: str = "train"
    val_split: str = "val"
    # passed to the dataset (KittiCrossView / FordCrossView conf), which checks it
    conf: dict[str, Any] = field(default_factory=dict)


@dataclass
class OptimConf:
    lr: float = 1.0e-4
    weight_decay: float = 0.0
    grad_clip: float = 1.0                                        # max gradient norm, 0 = off
    schedule: Literal["constant", "cosine", "step"] = "cosine"   # constant | cosine | step
    warmup_steps: int = 0
    final_lr_factor: float = 0.1                                  # cosine floor / step decay factor


@dataclass
class AugmentConf:
    """Photometric augmentation of every training batch (:mod:`pureacl.train.augment`); half-widths of
    log factors unless stated."""

    enabled: bool = False
    prob: float = 0.8                 # share of images re-coloured
    satellite: bool = True            # also the satellite patch (its own draw)
    brightness: float = 0.4           # exposure gain exp(U(-b, b)): about +-0.6 EV
    white_balance: float = 0.1        # per-channel gains
    contrast: float = 0.3
    saturation: float = 0.4
    gamma: float = 0.25
    blur_prob: float = 0.3
    blur_sigma: float = 1.2           # px, upper bound
    noise: float = 0.02               # sigma upper bound, in [0, 1] units


@dataclass
class TrainLoopConf:
    batch_size: int = 4
    max_steps: int = 1000
    max_minutes: float = 0.0          # stop (with a checkpoint) after this wall time, 0 = off
    stop_at_step: int = 0             # stop (with a checkpoint) at this step without changing the schedule
    num_workers: int = 0
    seed: int = 0
    log_every: int = 10
    checkpoint_every: int = 100
    keep_checkpoints: int = 2
    device: Literal["auto", "cpu", "cuda"] = "auto"   # auto | cpu | cuda
    threads: int = 0                  # torch intra-op threads, 0 = leave as is
    find_unused_parameters: bool = True
    progress: bool = True
    augment: AugmentConf = field(default_factory=AugmentConf)


@dataclass
class OutputConf:
    dir: str = "runs/train"


@dataclass
class TrainConf:
    data: TrainDataConf = field(default_factory=TrainDataConf)
    model: dict[str, Any] = field(default_factory=dict)   # overrides of PureACL.default_conf
    init_from: str | None = None      # checkpoint whose weights initialise the model (fine-tuning)
    optim: OptimConf = field(default_factory=OptimConf)
    train: TrainLoopConf = field(default_factory=TrainLoopConf)
    output: OutputConf = field(default_factory=OutputConf)


# ---------------------------------------------------------------------------------------------------------
# the IPM + NCC baseline (pureacl.train.baseline)


@dataclass
class BaselineConf:
    search_m: float = 7.5           # half-width of the (x, y) search window around the initial position (m)
    yaw_range_deg: float = 15.0     # half-width of the yaw search
    yaw_step_deg: float = 2.0       # coarse yaw step, then a pass at yaw_step/4 around the best (parabolic refinement)
    template_m: float = 25.0        # half-width of the bird's-eye template (m)
    max_distance_m: float = 30.0    # ground points farther from the vehicle are not used
    min_coverage: float = 0.02      # fraction of template pixels that must be seen by a camera
    feature: Literal["gray", "grad"] = "gray"   # gray | grad (gradient magnitude)


# ---------------------------------------------------------------------------------------------------------
# evaluation studies (pureacl.train.studies)


@dataclass
class ConvergenceConf:
    translation_m: list[float] = list_field(5.0, 10.0, 15.0)
    yaw_deg: list[float] = list_field(5.0, 15.0, 30.0, 45.0, 60.0)
    fixed_translation_m: float = 5.0
    fixed_yaw_deg: float = 15.0
    sat_size: int = 160


@dataclass
class FigureConf:
    frames: list[int] = list_field(0, 1)


@dataclass
class EvalConf:
    batch_size: int = 4
    max_frames: int = 0               # 0 = the whole split (frames spread evenly otherwise)
    seed: int = 0                     # RNG of the random-keypoint ablation
    offset_seed: int = 1234           # offsets of splits without frozen offsets (seeded per index)
    baselines: bool = True
    baseline: BaselineConf = field(default_factory=BaselineConf)
    # dataset-conf overrides over the checkpoint's training data conf
    data: dict[str, Any] = field(default_factory=dict)
    # model-conf overrides at load time (e.g. optimizer.basin.enabled=true)
    model: dict[str, Any] = field(default_factory=dict)
    convergence: ConvergenceConf = field(default_factory=ConvergenceConf)
    figure: FigureConf = field(default_factory=FigureConf)
    progress: bool = True
    # calibrate: the inlier model's features (names of INLIER_FEATURE_FNS; [] = INLIER_FEATURES) and an
    # optional .npz that receives every known feature and the errors of the val and test frames
    inlier_features: list[str] = list_field()
    calibration_dump: str = ""
    # calibrate's covariance form (with the basin search): mix = one scale, basin and outlier weights fitted for
    # coverage and mean NEES together (fit_covariance_mix, the shipped calibrations); hetero = a per-frame scale
    # from the same features by maximum likelihood (fit_covariance_hetero): honest on the procedural towns,
    # over-confident on an unseen real place (docs/RESULTS.md "Round 6")
    uncertainty_form: Literal["hetero", "mix"] = "mix"
