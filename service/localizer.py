"""Visual localization behind a small interface: PureACL + satellite patches cut around a pose.

The service calls a :class:`Localizer`; :class:`ModelLocalizer` wraps ``pureacl.model.localize``
and ``pureacl.data.tiles.TileSource``. Tests inject light fakes with the same interface.
"""

from __future__ import annotations

import math
from collections import OrderedDict
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np
import torch

from pureacl import model as pmodel
from pureacl.geometry import Camera, GeoOrigin, OrthoCamera, Pose2, Pose3

from .protocol import BadInput


@dataclass
class Rig:
    """Calibrated cameras of one vehicle, in a fixed order."""

    names: list[str]
    K: dict[str, np.ndarray]  # [3, 3] at (width, height)
    size: dict[str, tuple[int, int]]  # (width, height)
    T_cam2body: dict[str, np.ndarray]  # [4, 4], FRD body frame

    def cameras(self) -> Camera:
        return Camera(torch.stack([Camera.from_K(self.K[n], *self.size[n], dtype=torch.float32).data
                                   for n in self.names]))

    def extrinsics(self) -> Pose3:
        T = torch.as_tensor(np.stack([self.T_cam2body[n] for n in self.names]), dtype=torch.float32)
        return Pose3.from_matrix(T)


@dataclass
class VisualEstimate:
    pose: np.ndarray  # [3] (x, y, yaw) T_body2map in the vehicle's ENU frame
    cov_map: np.ndarray  # [3, 3] map axes
    converged: bool
    quality: dict = field(default_factory=dict)


class Localizer(Protocol):
    def localize(self, images: dict[str, np.ndarray], T_init: np.ndarray, stamp: float) -> VisualEstimate:
        """images: name -> uint8 [H, W, 3] RGB; T_init [3] prior (x, y, yaw) in map ENU."""


class PatchCache:
    """LRU cache of satellite patches on a grid of centres (``step`` metres)."""

    def __init__(self, tiles, origin: GeoOrigin, size_px: int, mpp: float, step: float = 0.0, capacity: int = 64):
        self.tiles, self.origin, self.size_px, self.mpp = tiles, origin, size_px, mpp
        self.step, self.capacity = step, capacity
        self._cache: OrderedDict = OrderedDict()

    def patch(self, e: float, n: float) -> tuple[np.ndarray, OrthoCamera]:
        if self.step > 0:
            e, n = round(e / self.step) * self.step, round(n / self.step) * self.step
        key = (round(e, 3), round(n, 3))
        if key in self._cache:
            self._cache.move_to_end(key)
            return self._cache[key]
        lat, lon, _ = self.origin.from_enu(e, n)
        try:
            out = self.tiles.patch(float(lat), float(lon), self.size_px, self.mpp, origin=self.origin)
        except Exception as err:  # TileSource raises MapCoverageError (or an IO error) off the map
            raise BadInput("map_coverage", f"satellite map does not cover ENU ({e:.1f}, {n:.1f}) m "
                                           f"= lat {float(lat):.6f}, lon {float(lon):.6f}: {err}") from None
        self._cache[key] = out
        if len(self._cache) > self.capacity:
            self._cache.popitem(last=False)
        return out


class ModelLocalizer:
    """PureACL on a satellite patch centred on the prior pose."""

    def __init__(self, net: torch.nn.Module, rig: Rig, patches: PatchCache, device: str = "cpu"):
        self.net, self.rig, self.patches = net.eval().to(device), rig, patches
        self.device = torch.device(device)
        self.cameras = rig.cameras().to(self.device)
        self.T_cam2body = rig.extrinsics().to(self.device)

    @torch.no_grad()
    def localize(self, images: dict[str, np.ndarray], T_init: np.ndarray, stamp: float) -> VisualEstimate:
        sat, sat_cam = self.patches.patch(float(T_init[0]), float(T_init[1]))
        ims = torch.stack([torch.from_numpy(np.ascontiguousarray(images[n])).permute(2, 0, 1) for n in self.rig.names])
        ims = ims.float().div(255).to(self.device)
        sat_t = torch.from_numpy(np.ascontiguousarray(sat)).permute(2, 0, 1).float().div(255).to(self.device)
        T0 = Pose2(torch.as_tensor(np.asarray(T_init, np.float32)).to(self.device))
        res = pmodel.localize(self.net, ims[None], self.cameras[None], _batch(self.T_cam2body),
                              sat_t[None], sat_cam.to(self.device, torch.float32)[None], T0[None])
        pose = res.pose.data[0].detach().double().cpu().numpy()
        cov = res.cov_map[0].detach().double().cpu().numpy()
        q = {k: float(v[0]) for k, v in res.quality.items()}
        converged = bool(q.pop("converged", 1.0)) and bool(np.isfinite(pose).all() and np.isfinite(cov).all())
        pose[2] = math.remainder(pose[2], 2 * math.pi)
        return VisualEstimate(pose, 0.5 * (cov + cov.T), converged, q)


def _batch(T: Pose3) -> Pose3:
    return Pose3(T.R[None], T.t[None])


def patch_geometry(localizer_conf: dict, rig_kind: str) -> tuple[int, float]:
    """Satellite patch ``(px, m/px)`` of the localizer: ``sat_size``/``sat_mpp`` where set, else
    the resolution the checkpoint (or the rig's shipped weights) was trained at."""
    return pmodel.patch_for(localizer_conf.get("checkpoint"), rig_kind, localizer_conf.get("sat_size"),
                            localizer_conf.get("sat_mpp"))


def build_model_localizer(setup, conf: dict) -> ModelLocalizer:
    """PureACL (``localizer.checkpoint`` or the shipped weights for the rig) + the vehicle's tiles."""
    from pureacl.data.tiles import TileSource

    lc = conf["localizer"]
    if lc["threads"]:
        torch.set_num_threads(int(lc["threads"]))
    if setup.tiles is None or setup.zoom is None:
        raise ValueError("no satellite tile folder/zoom for the vehicle: set tiles.folder/tiles.zoom or calibration")
    rig_kind = pmodel.rig_for(len(setup.rig.names))
    net = pmodel.load_model(lc["checkpoint"], rig=rig_kind)
    size, mpp = patch_geometry(lc, rig_kind)
    patches = PatchCache(TileSource(setup.tiles, setup.zoom), setup.origin, size, mpp)
    return ModelLocalizer(net, setup.rig, patches, lc["device"])
