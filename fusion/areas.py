"""Map areas of the map-offset state (``map_offset.*``): which area a position lies in, and an area's prior.

A map area is a square cell of ``area_m`` metres of the map (``"i_j"``; one area ``"all"`` when 0). On
entering an area its offset gets that area's entry of ``map_offset.prior`` (e.g. the ``map_offsets()`` of
an earlier drive), else zero mean with ``prior_sigma_m``.
"""

from __future__ import annotations

import gtsam
import numpy as np

__all__ = ["MapAreas"]


class MapAreas:
    """Area lookup and per-area offset priors (``conf`` is the engine's ``map_offset`` section)."""

    def __init__(self, conf: dict):
        self.enabled = bool(conf["enabled"])
        self.area_m = float(conf["area_m"])
        self.prior_sigma_m = float(conf["prior_sigma_m"])
        self._prior = {str(p["area"]): (np.asarray(p["offset"], float).reshape(2),
                                        np.broadcast_to(np.asarray(p["sigma"], float), (2,)).copy())
                       for p in conf["prior"]}

    def area_of(self, T: gtsam.Pose2) -> str:
        """Map area of a position: ``"i_j"``, the ``area_m`` cell (``"all"`` when 0)."""
        a = self.area_m
        return "all" if a <= 0 else f"{int(np.floor(T.x() / a))}_{int(np.floor(T.y() / a))}"

    def prior(self, area: str) -> tuple[np.ndarray, np.ndarray]:
        """(mean [2], sigmas [2]) of an area's offset on entering it."""
        if area in self._prior:
            return self._prior[area]
        return np.zeros(2), np.full(2, self.prior_sigma_m)

    def unshift(self, z: gtsam.Pose2) -> gtsam.Pose2:
        """A map-frame fix moved to the world by its area's prior offset (start-up, before any estimate)."""
        if not self.enabled:
            return z
        mean = self.prior(self.area_of(z))[0]
        return gtsam.Pose2(z.x() - mean[0], z.y() - mean[1], z.theta())
