"""PureACL model: SAFCE, VOKD, multi-camera fusion and the 3-DoF RPRB optimizer.

Public API (see docs/CONTRACTS.md "Model API"): :class:`PureACL`, :func:`localize`,
:class:`LocalizationResult`, :func:`load_model`, :func:`save_checkpoint`, :func:`plot_confidence`.
"""

from .api import LocalizationResult, load_model, localize, read_checkpoint, save_checkpoint
from .plotting import plot_confidence
from .pureacl import PureACL, build_model

__all__ = ["PureACL", "build_model", "localize", "LocalizationResult", "load_model", "save_checkpoint",
           "read_checkpoint", "plot_confidence"]
