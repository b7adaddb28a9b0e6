"""Per-vehicle setup from config: camera rig, ENU origin and satellite map source.

A vehicle's ``calibration`` is either a camera calibration file (YAML)::

    cameras:
      front:
        K: [[fx, 0, cx], [0, fy, cy], [0, 0, 1]]   # pixels, at width x height
        width: 1242
        height: 375
        T_cam2body: [[...], [...], [...], [0, 0, 0, 1]]   # camera (OpenCV axes) -> body
    origin: {lat: 49.01, lon: 8.43, alt: 115.0}            # optional

(body: x forward, y right, z down, origin on the ground; camera: x right, y down, z forward), or a
``pureacl sim`` drive's ``meta.json`` (docs/CONTRACTS.md "Drive logs"). ``cameras``/``origin``/``tiles``
in the config override what it says. Without an origin anywhere, a GeoTIFF map's centre is used.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from pureacl.data.maps import MapSource, is_url, map_centre, open_map
from pureacl.errors import ConfigError
from pureacl.geometry import GeoOrigin

from .localizer import Rig


@dataclass
class VehicleSetup:
    rig: Rig
    origin: GeoOrigin
    tiles: Path | str | None  # map source: XYZ folder, .mbtiles, GeoTIFF, or URL template
    zoom: int | None
    drive_dir: Path | None = None  # folder of the calibration meta.json, when it is a drive log
    gps_white_sigma_m: float | None = None  # the receiver's white noise (VehicleSection.gps_white_sigma_m)


def _camera_entries(cams: Any) -> dict[str, dict]:
    """Camera entries by name from a drive meta.json ``cameras`` block (the simulator's layout:
    ``names``, shared ``size``, per-camera ``intrinsics`` (w, h, fx, fy, cx, cy) and 4x4 ``extrinsics``)
    or from a mapping ``{name: {K, width, height, T_cam2body}}`` (calibration file, config)."""
    if isinstance(cams, dict) and "names" in cams:
        return {n: {"intrinsics": cams["intrinsics"][i], "size": cams.get("size"),
                    "T_cam2body": cams["extrinsics"][i]} for i, n in enumerate(cams["names"])}
    if isinstance(cams, list):
        return {c["name"]: c for c in cams}
    if isinstance(cams, dict):
        return dict(cams)
    raise ConfigError(f"cannot read cameras from {type(cams).__name__}")


def _camera(name: str, c: dict) -> tuple[np.ndarray, tuple[int, int], np.ndarray]:
    """(K [3, 3], (width, height), T_cam2body [4, 4]) of one entry, checked."""
    if not isinstance(c, dict):
        raise ConfigError(f"camera {name!r}: expected a mapping with K, width, height, T_cam2body")
    try:
        K = np.asarray(c.get("K", c.get("intrinsics")), float)
        T = np.asarray(c.get("T_cam2body", c.get("extrinsics")), float)
    except (TypeError, ValueError):
        raise ConfigError(f"camera {name!r}: K and T_cam2body must be numeric matrices") from None
    size = c.get("size") or (c.get("width"), c.get("height"))
    if K.shape == (6,):  # Camera data: w, h, fx, fy, cx, cy
        size = size if size and None not in size else (K[0], K[1])
        K = np.array([[K[2], 0, K[4]], [0, K[3], K[5]], [0, 0, 1.0]])
    if K.shape != (3, 3) or T.shape not in ((4, 4), (3, 4)) or size is None or None in size:
        raise ConfigError(f"camera {name!r}: need K 3x3, width, height and T_cam2body 4x4, got {sorted(c)}")
    if T.shape == (3, 4):
        T = np.vstack([T, [0, 0, 0, 1.0]])
    w, h = size
    if isinstance(w, bool) or isinstance(h, bool) or int(w) != w or int(h) != h or w <= 0 or h <= 0:
        raise ConfigError(f"camera {name!r}: width and height must be positive integers, got {w}, {h}")
    if not (np.isfinite(K).all() and np.isfinite(T).all()) or K[0, 0] <= 0 or K[1, 1] <= 0 \
            or not np.allclose(K[2], [0, 0, 1]) or K[1, 0] != 0:
        raise ConfigError(f"camera {name!r}: K must be [[fx, s, cx], [0, fy, cy], [0, 0, 1]] with fx, fy > 0")
    R = T[:3, :3]
    if not np.allclose(T[3], [0, 0, 0, 1]) or not np.allclose(R.T @ R, np.eye(3), atol=1e-4) \
            or np.linalg.det(R) < 0:
        raise ConfigError(f"camera {name!r}: T_cam2body must be a rigid transform (rotation + translation, "
                          "last row 0 0 0 1)")
    return K, (int(w), int(h)), T


def read_calibration(path: str | Path) -> dict:
    """A calibration file (YAML, or a drive's meta.json) as a dict with ``cameras`` (and maybe ``origin``)."""
    path = Path(path)
    if not path.exists():
        raise ConfigError(f"vehicle calibration {path} not found: write a calibration YAML (README \"Your own "
                          "vehicle\"), generate a drive with `pureacl sim`, or set vehicles.<name>.cameras/origin")
    text = path.read_text()
    try:
        data = yaml.safe_load(text) if path.suffix.lower() in (".yaml", ".yml") else json.loads(text)
    except (yaml.YAMLError, json.JSONDecodeError) as e:
        raise ConfigError(f"calibration {path} cannot be parsed: {e}") from None
    if not isinstance(data, dict) or not data.get("cameras"):
        raise ConfigError(f"calibration {path} has no cameras: {{<name>: {{K, width, height, T_cam2body}}}}")
    return data


def _map_spec(vconf: dict, conf: dict, meta: dict) -> tuple[str | None, int | None]:
    """(source, zoom) of a vehicle's map: its own ``tiles`` > top-level ``tiles.source``/``folder`` > the drive's."""
    own = vconf.get("tiles")
    own = {"source": own} if isinstance(own, str | Path) else dict(own or {})
    unknown = set(own) - {"source", "zoom"}
    if unknown:
        raise ConfigError(f"vehicle tiles: unknown keys {sorted(unknown)} (source, zoom)")
    tc, tiles_meta = conf["tiles"], meta.get("tiles") or {}
    source = own.get("source") or tc["source"] or tc["folder"] or tiles_meta.get("folder")
    zoom = own.get("zoom") or tc["zoom"] or tiles_meta.get("zoom")
    return (str(source) if source else None), (int(zoom) if zoom is not None else None)


def _resolve(source: str, base: Path) -> Path | str:
    """A relative path is tried as given, then against the calibration's folder and its parents (a
    drive's meta.json names its tiles relative to the dataset ROOT)."""
    if is_url(source):
        return source
    p = Path(source)
    if not p.is_absolute() and not p.exists():
        for root in (base, *base.parents):
            if (root / p).exists():
                return root / p
    return p


def open_vehicle_map(setup: VehicleSetup, conf: dict) -> MapSource:
    """The vehicle's map source, opened (``tiles.cache_*`` and ``timeout_s`` apply to URL templates)."""
    if setup.tiles is None:
        raise ConfigError("no satellite map for the vehicle: set tiles.source (or vehicles.<name>.tiles) to an "
                          "XYZ folder, .mbtiles, GeoTIFF or http(s) URL template")
    tc = conf["tiles"]
    try:
        return open_map(setup.tiles, setup.zoom, tc["cache_dir"], int(tc["cache_max_mb"]) << 20, tc["timeout_s"])
    except ValueError as e:
        raise ConfigError(str(e)) from None


def load_vehicle_setup(vconf: dict, conf: dict) -> VehicleSetup:
    """Rig + origin + map of one vehicle (``vconf`` = merged ``vehicles.<name>`` section)."""
    meta: dict = {}
    base = Path(".")
    if vconf.get("calibration"):
        path = Path(vconf["calibration"])
        meta = read_calibration(path)
        base = path.parent
    entries = _camera_entries(meta.get("cameras", {})) if meta.get("cameras") else {}
    entries.update(vconf.get("cameras") or {})
    if not entries:
        raise ConfigError("vehicle has no cameras: set calibration (a calibration YAML or drive meta.json) or cameras")
    rig = Rig([], {}, {}, {})
    for name, c in entries.items():
        rig.names.append(name)
        rig.K[name], rig.size[name], rig.T_cam2body[name] = _camera(name, c)
    source, zoom = _map_spec(vconf, conf, meta)
    tiles = _resolve(source, base) if source else None
    is_drive = bool(vconf.get("calibration")) and Path(vconf["calibration"]).suffix.lower() == ".json"
    white = vconf.get("gps_white_sigma_m")
    setup = VehicleSetup(rig, GeoOrigin(0.0, 0.0), tiles, zoom, base if is_drive else None,
                         None if white is None else float(white))
    setup.origin = _origin(vconf.get("origin") or meta.get("origin"), setup, conf)
    return setup


def _origin(o: Any, setup: VehicleSetup, conf: dict) -> GeoOrigin:
    if o:
        try:
            return GeoOrigin(float(o["lat"]), float(o["lon"]), float(o.get("alt", 0.0)))
        except (KeyError, TypeError, ValueError):
            raise ConfigError(f"origin must be {{lat, lon, alt}} in degrees and metres, got {o!r}") from None
    centre = None
    if setup.tiles is not None and not is_url(setup.tiles):
        src = open_vehicle_map(setup, conf)
        centre = map_centre(src)
        src.close()
    if centre is None:
        raise ConfigError("vehicle has no ENU origin: set origin {lat, lon, alt} (vehicle config or calibration "
                          "file); only a GeoTIFF map supplies its centre")
    return GeoOrigin(centre[0], centre[1], 0.0)
