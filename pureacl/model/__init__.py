"""PureACL model: SAFCE, VOKD, multi-camera fusion and the 3-DoF RPRB optimizer.

Public API (see docs/CONTRACTS.md "Model API"): :class:`PureACL`, :func:`localize`,
:class:`LocalizationResult`, :func:`load_model`, :func:`native_patch`, :func:`save_checkpoint`, :func:`plot_confidence`.
"""

from .api import (
    LocalizationResult,
    checkpoint_path,
    load_model,
    localize,
    native_patch,
    patch_for,
    read_checkpoint,
    rig_for,
    save_checkpoint,
)
from .frame import CameraRig, FrameFix, FrameLocalizer, SatellitePatches
from .plotting import plot_confidence
from .pureacl import PureACL, build_model

__all__ = ["PureACL", "build_model", "localize", "LocalizationResult", "load_model", "save_checkpoint",
           "read_checkpoint", "checkpoint_path", "native_patch", "patch_for", "rig_for", "plot_confidence",
           "FrameLocalizer", "FrameFix", "CameraRig", "SatellitePatches"]
