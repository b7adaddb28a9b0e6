"""Visual localization behind a small interface: PureACL + satellite patches cut around a pose.

The service calls a :class:`Localizer`; :class:`ModelLocalizer` wraps the library's one frame
localizer, :class:`pureacl.model.FrameLocalizer` (model, rig, satellite patch, input resizing).
Tests inject light fakes with the same interface.
"""

from __future__ import annotations

from typing import Protocol

import numpy as np

from pureacl import model as pmodel
from pureacl.errors import MapCoverageError
from pureacl.model import CameraRig, FrameFix, FrameLocalizer

from .protocol import ErrorCode, FrameError

# the vehicle's cameras and PureACL's per-frame answer are the library's own types
Rig = CameraRig
VisualEstimate = FrameFix


class Localizer(Protocol):
    def localize(self, images: dict[str, np.ndarray], T_init: np.ndarray, stamp: float,
                 prior_cov: np.ndarray | None = None) -> VisualEstimate:
        """images: name -> uint8 [H, W, 3] RGB; T_init [3] prior (x, y, yaw) in map ENU; prior_cov [3, 3] its
        map-axes covariance where known (fusion's prediction)."""


class ModelLocalizer:
    """The service's face of :class:`pureacl.model.FrameLocalizer`: off-map priors become
    ``map_coverage`` errors of the camera set, everything else is the library's. ``tracking_uncertainty``:
    pass the prior's covariance on (the checkpoint's tracking uncertainty model where it applies), or not
    (the wide model for every fix)."""

    def __init__(self, frame: FrameLocalizer, tracking_uncertainty: bool = True):
        self.frame, self.tracking_uncertainty = frame, bool(tracking_uncertainty)

    def localize(self, images: dict[str, np.ndarray], T_init: np.ndarray, stamp: float,
                 prior_cov: np.ndarray | None = None) -> VisualEstimate:
        try:
            return self.frame.localize(images, T_init, prior_cov=prior_cov if self.tracking_uncertainty else None)
        except (MapCoverageError, OSError) as err:  # no tiles under the patch, or unreadable ones
            e, n = float(T_init[0]), float(T_init[1])
            raise FrameError(ErrorCode.MAP_COVERAGE,
                             f"satellite map does not cover ENU ({e:.1f}, {n:.1f}) m: {err}") from None


def patch_geometry(localizer_conf: dict, rig_kind: str) -> tuple[int, float]:
    """Satellite patch ``(px, m/px)`` of the localizer: ``sat_size``/``sat_mpp`` where set, else
    the resolution the checkpoint (or the rig's shipped weights) was trained at."""
    return pmodel.patch_for(localizer_conf.get("checkpoint"), rig_kind, localizer_conf.get("sat_size"),
                            localizer_conf.get("sat_mpp"))
