"""PureACL model: SAFCE, VOKD, multi-camera fusion and the 3-DoF RPRB optimizer.

Public API (see docs/CONTRACTS.md "Model API"): :class:`PureACL`, :func:`localize`,
:class:`LocalizationResult`, :func:`load_model`, :func:`native_patch`, :func:`save_checkpoint`, :func:`plot_confidence`.
The names load lazily (torch only when one is asked for), so ``pureacl.model.conf``, the model's structured
config, stays light.
"""

from __future__ import annotations

import importlib

_HOMES = {
    "api": ["LocalizationResult", "checkpoint_path", "load_model", "localize", "native_patch", "patch_for",
            "read_checkpoint", "rig_for", "save_checkpoint"],
    "frame": ["CameraRig", "FrameFix", "FrameLocalizer", "SatellitePatches"],
    "plotting": ["plot_confidence"],
    "pureacl": ["PureACL", "build_model"],
}
_WHERE = {name: mod for mod, names in _HOMES.items() for name in names}

__all__ = ["PureACL", "build_model", "localize", "LocalizationResult", "load_model", "save_checkpoint",
           "read_checkpoint", "checkpoint_path", "native_patch", "patch_for", "rig_for", "plot_confidence",
           "FrameLocalizer", "FrameFix", "CameraRig", "SatellitePatches"]


def __getattr__(name: str):
    if name in _WHERE:
        return getattr(importlib.import_module(f".{_WHERE[name]}", __name__), name)
    raise AttributeError(f"module 'pureacl.model' has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(__all__))
