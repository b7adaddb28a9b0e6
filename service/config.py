"""Service configuration: strict defaults, YAML file, ``key=value`` overrides."""

from __future__ import annotations

import copy
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import yaml

from fusion.engine import default_conf as fusion_default_conf
from pureacl.config import ConfigError, merge_strict, parse_overrides

DEFAULT_CONFIG_PATH = Path(__file__).resolve().parent / "service.yaml"

default_conf: dict[str, Any] = {
    "zenoh": {
        "mode": "peer",  # peer | client | router
        "connect": [],  # e.g. ["tcp/zenoh-router:7447"]
        "listen": [],  # empty: the config file's, else loopback only (peer tcp/127.0.0.1:0, router :7447)
        "config_file": None,  # pass-through zenoh JSON5 config (TLS, auth, ACL); the keys above override it
        "multicast_scouting": None,  # true/false override the config file; null keeps the file's (zenoh: on)
    },
    "prefix": "pureacl/v1",
    "instance": "svc-0",
    "shard": ["*"],  # vehicle key chunks this instance subscribes to (zenoh key expressions)
    "vehicle_defaults": {
        # a camera calibration file: YAML {cameras: {name: {K, width, height, T_cam2body}}, origin: {lat, lon, alt}}
        # (origin optional), or a `pureacl sim` drive's meta.json (cameras, origin, tiles)
        "calibration": None,
        "cameras": None,  # {name: {K: 3x3, width, height, T_cam2body: 4x4}} overrides/extends the calibration
        "origin": None,  # {lat, lon, alt} of the local ENU map frame; None: the calibration's, else the map's centre
        # this vehicle's map: a source (path or URL) or {source, zoom}; None: top-level tiles, else the drive's
        "tiles": None,
    },
    "vehicles": {},  # name -> vehicle_defaults overrides
    "tiles": {
        # XYZ folder, .mbtiles, GeoTIFF/COG (any CRS) or http(s) URL template ({z}/{x}/{y}; {-y} for TMS rows)
        "source": None,
        "folder": None,  # older name of source
        "zoom": None,  # tile zoom (XYZ, MBTiles, URL); None: the highest level of a folder or MBTiles file
        "cache_dir": None,  # URL sources: disk cache (None: $XDG_CACHE_HOME/pureacl/tiles/<hash>)
        "cache_max_mb": 512,  # URL sources: bound of the disk cache
        "timeout_s": 10.0,  # URL sources: per tile request
    },
    "localizer": {
        "kind": "model",  # model (PureACL) | oracle (drive ground truth + noise: plumbing tests and benchmarks only)
        # torch intra-op threads for PureACL (null: torch's default, one per core). Give it only the cores
        # nothing else needs: with more threads than free cores (zenoh's receive threads, image decoding,
        # fusion, other jobs) OpenMP's barriers stall and a frame takes several times longer
        "checkpoint": None, "device": "cpu", "threads": 1,
        "sat_size": None, "sat_mpp": None,  # satellite patch (px, m/px); None: the checkpoint's training patch
        "every_n": 1,  # localize every n-th camera set; the others are fused from odometry and GPS
        # before fusion's start-up, run PureACL from the provisional pose (GPS + odometry) when its standard
        # deviations are within these (m, rad); null: PureACL waits for start-up
        "startup_prior": None,  # e.g. {max_sigma_xy: 2.0, max_sigma_yaw: 0.1}
        "oracle": {"sigma_xy": 0.3, "sigma_yaw": 0.005, "delay_s": 0.0},
    },
    # fusion.engine.default_conf, with the settings of a long-running service: a fixed-lag window and no
    # in-memory measurement log or factor store (the SQLite journal keeps the measurements)
    "fusion": {**copy.deepcopy(fusion_default_conf), "mode": "fixed_lag", "record": False, "store_graph": False},
    "sync": {"camera_tolerance_s": 0.02, "odom_wait_s": 0.25, "ring_size": 2},
    "limits": {"max_payload_bytes": 8 << 20, "max_image_side": 4096, "max_future_s": 60.0},
    "journal": {"path": "service_journal.sqlite"},  # ":memory:" disables restart recovery
    "status": {"latency_window": 1000},
    # odom_form: what of a nav_msgs/Odometry is fused: "pose" (its pose, as motion between readings:
    # FusionEngine.add_odometry_pose) or "twist" (twist.linear.x, twist.angular.z and their variances)
    "ros2": {"enabled": False, "domain": 0, "frame_id": "map", "topics": {}, "odom_form": "pose"},
    # ros2.topics: vehicle -> {images: {cam: /topic}, gps: /topic, odom: /topic, pose: /topic}
}


def load_service_config(path: str | Path | None = None, overrides: Sequence[str] = (),
                        update: Mapping[str, Any] | None = None,
                        vehicles: Mapping[str, Any] | None = None) -> dict:
    """Defaults <- YAML file <- ``update`` dict <- ``key=value`` overrides (all strict).

    ``vehicles`` (name -> section) replaces the file's vehicles (``pureacl serve --map --calibration``)."""
    conf = copy.deepcopy(default_conf)
    if path is not None:
        with open(path) as f:
            conf = merge_strict(conf, yaml.safe_load(f) or {})
    if vehicles is not None:
        conf["vehicles"] = copy.deepcopy(dict(vehicles))
    if update:
        conf = merge_strict(conf, update)
    conf = merge_strict(conf, parse_overrides(overrides))
    for name, v in conf["vehicles"].items():
        conf["vehicles"][name] = merge_strict(conf["vehicle_defaults"], v or {}, f"vehicles.{name}.")
    if not isinstance(conf["journal"]["path"], str | Path):
        raise ConfigError(f"journal.path must be a path or ':memory:', got {conf['journal']['path']!r} "
                          "(quote it on the command line: journal.path=\"':memory:'\")")
    if conf["zenoh"]["mode"] not in ("peer", "client", "router"):
        raise ConfigError(f"zenoh.mode must be peer, client or router, got {conf['zenoh']['mode']!r}")
    return conf
