"""GTSAM iSAM2 fusion of PureACL priors, odometry and GPS (API: docs/CONTRACTS.md "Fusion API").

``from fusion import FusionEngine, GateResult, default_conf``; the names load lazily, so
importing a light submodule (``fusion.metrics``, ``fusion.drive``) does not import gtsam.
"""

from __future__ import annotations

__all__ = ["FusionEngine", "GateResult", "default_conf"]


def __getattr__(name: str):
    if name in __all__:
        from . import engine  # gtsam: only when an engine name is asked for

        return getattr(engine, name)
    raise AttributeError(f"module 'fusion' has no attribute {name!r}")
