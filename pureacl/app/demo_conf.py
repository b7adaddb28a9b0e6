"""The structured config of ``pureacl demo`` (:mod:`pureacl.app.demo`): every key with its type and default.

Light on purpose (no torch, no zenoh): ``pureacl.config.structured(DemoConf)`` is :data:`DEFAULT_CONF`, and the
shipped ``pureacl/configs/demo.yaml``, ``--tiny`` and ``key=value`` overrides are checked against these
declarations (a wrong type raises :class:`~pureacl.errors.ConfigError` naming the key's dotted path).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Literal

from ..config import structured

__all__ = ["DEFAULT_CONF", "DemoConf", "DemoSimConf", "DemoOriginConf", "DemoDataConf", "DemoModelConf",
           "DemoServiceConf", "DemoReplayConf", "DemoReportConf"]


@dataclass
class DemoOriginConf:
    lat: float = 48.95
    lon: float = 8.50


@dataclass
class DemoSimConf:
    """The demo town and its drive (turned into a ``pureacl sim`` config by ``demo.sim_conf_of``)."""

    seed: int = 42  # town seed 42000: no training dataset uses it (checked at run time)
    origin: DemoOriginConf = field(default_factory=DemoOriginConf)  # ~7 km from the training towns
    duration_s: float = 90.0  # drive length
    frames: int | None = None  # camera frames (overrides duration_s)
    frame_rate_hz: float = 5.0  # camera rate (odometry keeps the simulator's 50 Hz)
    gps_rate_hz: float | None = None  # None: the camera rate (fusion attaches a fix to a frame within 0.1 s)
    size: str | None = None  # camera image WxH; None: the rig's CPU default (320x96)
    road_margin_m: float = 80.0  # roads this far inside the 400-m town: the 82-m satellite patch stays on the map
    overrides: dict[str, Any] = field(default_factory=dict)  # any further `pureacl sim` config keys (nested)


@dataclass
class DemoDataConf:
    root: str | None = None  # cache root of generated towns; None: $PUREACL_DATA/demo or ./data/demo


@dataclass
class DemoModelConf:
    checkpoint: str | None = None  # None: the shipped weights pureacl/weights/pureacl_front.pt


@dataclass
class DemoServiceConf:
    threads: int = 2  # torch threads of the localizer
    every_n: int = 1  # PureACL on every n-th processed frame
    sat_size: int = 256  # satellite patch (px) at the model's training resolution (0.32 m/px)
    # > 0 with prior-free-satellite weights (--checkpoint pureacl/weights/pureacl_front_satfree.pt): one
    # patch's satellite features for every prior within this many metres (service localizer.sat_reuse_m)
    sat_reuse_m: float = 0.0
    odom_wait_s: float = 0.25
    # PureACL before fusion's start-up, from the provisional pose when its stds are within these
    # [max_sigma_xy m, max_sigma_yaw rad] (service localizer.startup_prior); null: PureACL waits for start-up
    startup_prior: list[float] | None = None
    # fusion.engine.default_conf overrides; a short drive: the whole graph
    fusion: dict[str, Any] = field(default_factory=lambda: {"mode": "full"})
    # the engine takes the drive's sensor error models (meta.json noise: the GPS receiver's bias and multipath,
    # the odometry's), where fusion does not set them, as `pureacl drift` does (fusion.drift.sensor_spec), and
    # the receiver's white noise for the provisional heading before start-up (vehicles.*.gps_white_sigma_m)
    sensor_spec: bool = True


@dataclass
class DemoReplayConf:
    rate: float = 1.0  # x real time (0: no waits)
    encoding: Literal["png", "jpeg", "rgb8"] = "png"
    drain_timeout_s: float = 60.0
    # wait for the service to handle each frame before publishing the next (no frame dropped, whatever the
    # machine's speed; the rate still caps it); false: real time, the service drops the frames it cannot keep up with
    lockstep: bool = False


@dataclass
class DemoReportConf:
    enabled: bool = True
    zoom_half_m: float = 20.0


@dataclass
class DemoConf:
    """The whole ``pureacl demo`` config."""

    sim: DemoSimConf = field(default_factory=DemoSimConf)
    data: DemoDataConf = field(default_factory=DemoDataConf)
    model: DemoModelConf = field(default_factory=DemoModelConf)
    service: DemoServiceConf = field(default_factory=DemoServiceConf)
    replay: DemoReplayConf = field(default_factory=DemoReplayConf)
    report: DemoReportConf = field(default_factory=DemoReportConf)


DEFAULT_CONF = structured(DemoConf)
