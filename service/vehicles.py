"""Per-vehicle setup from config: camera rig, ENU origin and satellite tile folder.

A vehicle's ``calibration`` may point at a drive's ``meta.json`` (docs/CONTRACTS.md "Drive
logs"); ``cameras``/``origin``/``tiles`` in the config override what it says.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from pureacl.config import ConfigError
from pureacl.geometry import GeoOrigin

from .localizer import Rig


@dataclass
class VehicleSetup:
    rig: Rig
    origin: GeoOrigin
    tiles: Path | None
    zoom: int | None
    drive_dir: Path | None = None  # folder of the calibration meta.json, when it is a drive log


def _camera_entries(cams: Any) -> dict[str, dict]:
    """Camera entries by name from a drive meta.json ``cameras`` block (the simulator's layout:
    ``names``, shared ``size``, per-camera ``intrinsics`` (w, h, fx, fy, cx, cy) and 4x4 ``extrinsics``)
    or from a config mapping ``{name: {K, size, T_cam2body}}``."""
    if isinstance(cams, dict) and "names" in cams:
        return {n: {"intrinsics": cams["intrinsics"][i], "size": cams.get("size"),
                    "T_cam2body": cams["extrinsics"][i]} for i, n in enumerate(cams["names"])}
    if isinstance(cams, list):
        return {c["name"]: c for c in cams}
    if isinstance(cams, dict):
        return dict(cams)
    raise ConfigError(f"cannot read cameras from {type(cams).__name__}")


def _camera(name: str, c: dict) -> tuple[np.ndarray, tuple[int, int], np.ndarray]:
    K = np.asarray(c.get("K", c.get("intrinsics")), float)
    size = c.get("size") or (c.get("width"), c.get("height"))
    if K.shape == (6,):  # Camera data: w, h, fx, fy, cx, cy
        size = size if size and None not in size else (K[0], K[1])
        K = np.array([[K[2], 0, K[4]], [0, K[3], K[5]], [0, 0, 1.0]])
    T = np.asarray(c.get("T_cam2body", c.get("extrinsics")), float)
    if K.shape != (3, 3) or T.shape not in ((4, 4), (3, 4)) or size is None or None in size:
        raise ConfigError(f"camera {name!r}: need K 3x3, size (w, h) and T_cam2body 4x4, got {sorted(c)}")
    if T.shape == (3, 4):
        T = np.vstack([T, [0, 0, 0, 1.0]])
    return K, (int(size[0]), int(size[1])), T


def load_vehicle_setup(vconf: dict, conf: dict) -> VehicleSetup:
    """Rig + origin + tiles of one vehicle (``vconf`` = merged ``vehicles.<name>`` section)."""
    meta: dict = {}
    base = Path(".")
    if vconf.get("calibration"):
        path = Path(vconf["calibration"])
        if not path.exists():
            raise ConfigError(f"vehicle calibration {path} not found: generate a drive with `pureacl sim` or set "
                              "vehicles.<name>.calibration (a drive meta.json) or vehicles.<name>.cameras/origin")
        meta = json.loads(path.read_text())
        base = path.parent
    entries = _camera_entries(meta.get("cameras", {})) if meta.get("cameras") else {}
    entries.update(vconf.get("cameras") or {})
    if not entries:
        raise ConfigError("vehicle has no cameras: set calibration (a drive meta.json) or cameras")
    rig = Rig([], {}, {}, {})
    for name, c in entries.items():
        rig.names.append(name)
        rig.K[name], rig.size[name], rig.T_cam2body[name] = _camera(name, c)
    o = vconf.get("origin") or meta.get("origin")
    if not o:
        raise ConfigError("vehicle has no ENU origin: set origin or calibration")
    tiles_meta = meta.get("tiles") or {}
    folder = vconf.get("tiles") or conf["tiles"]["folder"] or tiles_meta.get("folder")
    zoom = conf["tiles"]["zoom"] or tiles_meta.get("zoom")
    tiles = None
    if folder:
        tiles = Path(folder)
        if not tiles.is_absolute() and not tiles.exists():
            for root in (base, *base.parents):  # meta.json paths are relative to the dataset ROOT
                if (root / tiles).exists():
                    tiles = root / tiles
                    break
    return VehicleSetup(rig, GeoOrigin(float(o["lat"]), float(o["lon"]), float(o.get("alt", 0.0))), tiles,
                        int(zoom) if zoom is not None else None, base if vconf.get("calibration") else None)
