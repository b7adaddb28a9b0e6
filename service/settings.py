"""Service configuration: a typed, strict schema (pydantic), the YAML file, ``key=value`` overrides.

Every key is declared in :class:`ServiceConfig`; a misspelt one, at any depth (``ros2.topics.car1.gsp``,
``vehicles.car1.calibrashun``), is a :class:`~pureacl.errors.ConfigError` naming its dotted path, and so is
a value of the wrong type or a mode outside its choices. :func:`load_service_config` returns the
validated config as plain nested dicts (the form the service, its tests and its tools read). The
``fusion`` section is checked against the engine's structured config (``fusion.conf.EngineConf``, light:
no gtsam).
"""

from __future__ import annotations

import copy
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Annotated, Any, Literal, get_args, get_origin

import yaml
from pydantic import BaseModel, BeforeValidator, ConfigDict, Field, ValidationError, field_validator

from fusion.conf import default_engine_conf
from pureacl.config import merge_strict, parse_overrides
from pureacl.errors import ConfigError

__all__ = ["ServiceConfig", "DEFAULT_CONFIG_PATH", "default_service_conf", "load_service_config"]

DEFAULT_CONFIG_PATH = Path(__file__).resolve().parent / "service.yaml"



def _path_text(v: Any) -> Any:
    return str(v) if isinstance(v, Path) else v


PathLike = Annotated[str, BeforeValidator(_path_text)]  # a path (given as str or Path), kept as str

# the settings of a long-running service over fusion.engine.default_conf: a fixed-lag window and no
# in-memory measurement log or factor store (the SQLite journal keeps the measurements)
FUSION_SERVICE_DEFAULTS = {"mode": "fixed_lag", "record": False, "store_graph": False}


class _Section(BaseModel):
    model_config = ConfigDict(extra="forbid")


class ZenohSection(_Section):
    mode: Literal["peer", "client", "router"] = "peer"
    connect: list[str] = []  # e.g. ["tcp/zenoh-router:7447"]
    listen: list[str] = []  # empty: the config file's, else loopback only (peer tcp/127.0.0.1:0, router :7447)
    config_file: PathLike | None = None  # pass-through zenoh JSON5 config (TLS, auth, ACL); the keys above win
    multicast_scouting: bool | None = None  # true/false override the config file; null keeps the file's (on)


class OriginSection(_Section):
    lat: float
    lon: float
    alt: float = 0.0


class VehicleTiles(_Section):
    source: PathLike | None = None
    zoom: int | None = None


class VehicleSection(_Section):
    # a camera calibration file: YAML {cameras: {name: {K, width, height, T_cam2body}}, origin: {lat, lon, alt}}
    # (origin optional), or a `pureacl sim` drive's meta.json (cameras, origin, tiles)
    calibration: PathLike | None = None
    # {name: {K: 3x3, width, height, T_cam2body: 4x4}} overrides/extends the calibration (checked when loaded)
    cameras: dict[str, dict[str, Any]] | None = None
    origin: OriginSection | None = None  # of the local ENU map frame; None: the calibration's, else the map's centre
    # this vehicle's map: a source (path or URL) or {source, zoom}; None: top-level tiles, else the drive's
    tiles: PathLike | VehicleTiles | None = None
    # the GPS receiver's white (fix-to-fix) noise, m per axis, where its datasheet states it: the provisional
    # heading before start-up then uses the receiver's error model (this white part, plus the slow errors of
    # fusion's GPS states only through their change over the fixes' span); None: every fix's reported sigma
    # taken as independent noise (conservative: a slow bias does not turn the fitted heading)
    gps_white_sigma_m: float | None = Field(None, gt=0.0)


class TilesSection(_Section):
    # XYZ folder, .mbtiles, GeoTIFF/COG (any CRS) or http(s) URL template ({z}/{x}/{y}; {-y} for TMS rows)
    source: PathLike | None = None
    folder: PathLike | None = None  # older name of source
    zoom: int | None = None  # tile zoom (XYZ, MBTiles, URL); None: the highest level of a folder or MBTiles file
    cache_dir: PathLike | None = None  # URL sources: disk cache (None: $XDG_CACHE_HOME/pureacl/tiles/<hash>)
    cache_max_mb: int = 512  # URL sources: bound of the disk cache
    timeout_s: float = 10.0  # URL sources: per tile request


class StartupPrior(_Section):
    max_sigma_xy: float  # m
    max_sigma_yaw: float  # rad


class OracleSection(_Section):
    sigma_xy: float = 0.3
    sigma_yaw: float = 0.005
    delay_s: float = 0.0


class LocalizerSection(_Section):
    # model: PureACL; oracle: drive ground truth + noise, a test double the caller injects
    # (pureacl.app.doubles.localizer_factory: `pureacl serve`, tests and benchmarks only)
    kind: Literal["model", "oracle"] = "model"
    checkpoint: PathLike | None = None
    device: str = "cpu"
    # torch intra-op threads for PureACL (null: torch's default, one per core). Give it only the cores
    # nothing else needs: with more threads than free cores (zenoh's receive threads, image decoding,
    # fusion, other jobs) OpenMP's barriers stall and a frame takes several times longer
    threads: int | None = 1
    sat_size: int | None = None  # satellite patch (px); None: the checkpoint's training patch
    sat_mpp: float | None = None  # its resolution (m/px); None: the checkpoint's
    # > 0 with weights whose satellite branch is prior-free (embedding.sat_reference: none, e.g.
    # pureacl/weights/pureacl_front_satfree.pt): one patch's features serve every prior within this many
    # metres of it, so the satellite pass runs once per that stretch of road; other weights ignore it
    sat_reuse_m: float = Field(0.0, ge=0.0)
    every_n: int = 1  # localize every n-th camera set; the others are fused from odometry and GPS
    # before fusion's start-up, run PureACL from the provisional pose (GPS + odometry) when its standard
    # deviations are within these (m, rad); null: PureACL waits for start-up
    startup_prior: StartupPrior | None = None
    # pass fusion's predicted covariance to PureACL, so that a prior certain enough gets the checkpoint's
    # tracking uncertainty model; false: every fix gets the wide (±5 m / ±15°) model, the safe one on imagery
    # unlike the weights' calibration data (docs/RESULTS.md "Round 9": over-confident on an unseen real place)
    tracking_uncertainty: bool = True
    oracle: OracleSection = Field(default_factory=OracleSection)


class SyncSection(_Section):
    camera_tolerance_s: float = 0.02
    odom_wait_s: float = 0.25
    ring_size: int = 2


class LimitsSection(_Section):
    max_payload_bytes: int = 8 << 20
    max_image_side: int = 4096
    max_future_s: float = 60.0


class JournalSection(_Section):
    path: PathLike = "service_journal.sqlite"  # ":memory:" disables restart recovery

    @field_validator("path", mode="before")
    @classmethod
    def _a_path(cls, v: Any) -> Any:
        if not isinstance(v, str | Path):
            raise ValueError("must be a path or ':memory:' (quote it on the command line: "
                             "journal.path=\"':memory:'\")")
        return v


class StatusSection(_Section):
    latency_window: int = 1000


class RosTopics(_Section):
    images: dict[str, str] | None = None  # camera -> /topic
    gps: str | None = None
    odom: str | None = None
    pose: str | None = None


class Ros2Section(_Section):
    enabled: bool = False
    domain: int = 0
    frame_id: str = "map"
    topics: dict[str, RosTopics] = {}  # vehicle -> {images: {cam: /topic}, gps: /topic, odom: /topic, pose: /topic}
    # what of a nav_msgs/Odometry is fused: "pose" (its pose, as motion between readings:
    # FusionEngine.add_odometry_pose) or "twist" (twist.linear.x, twist.angular.z and their variances)
    odom_form: Literal["pose", "twist"] = "pose"


class ServiceConfig(_Section):
    """Every key of the service's YAML (``service/service.yaml`` is the shipped file)."""

    zenoh: ZenohSection = Field(default_factory=ZenohSection)
    prefix: str = "pureacl/v1"
    instance: str = "svc-0"
    shard: list[str] = ["*"]  # vehicle key chunks this instance subscribes to (zenoh key expressions)
    vehicle_defaults: VehicleSection = Field(default_factory=VehicleSection)
    vehicles: dict[str, VehicleSection] = {}  # name -> vehicle_defaults overrides
    tiles: TilesSection = Field(default_factory=TilesSection)
    localizer: LocalizerSection = Field(default_factory=LocalizerSection)
    # fusion.engine.default_conf keys (checked against it by load_service_config) over FUSION_SERVICE_DEFAULTS
    fusion: dict[str, Any] = Field(default_factory=lambda: dict(FUSION_SERVICE_DEFAULTS))
    sync: SyncSection = Field(default_factory=SyncSection)
    limits: LimitsSection = Field(default_factory=LimitsSection)
    journal: JournalSection = Field(default_factory=JournalSection)
    status: StatusSection = Field(default_factory=StatusSection)
    ros2: Ros2Section = Field(default_factory=Ros2Section)


def default_service_conf() -> dict[str, Any]:
    """The defaults as nested dicts (``fusion``: the full engine defaults with the service's settings)."""
    conf = ServiceConfig().model_dump()
    conf["fusion"] = _fusion_section({})
    return conf


def load_service_config(path: str | Path | None = None, overrides: Sequence[str] = (),
                        update: Mapping[str, Any] | None = None,
                        vehicles: Mapping[str, Any] | None = None) -> dict[str, Any]:
    """Defaults <- YAML file <- ``update`` dict <- ``key=value`` overrides, validated by :class:`ServiceConfig`.

    ``vehicles`` (name -> section) replaces the file's vehicles (``pureacl serve --map --calibration``).
    Each vehicle's section is merged over ``vehicle_defaults``.

    Raises:
        ConfigError: an unknown key or a bad value, with its dotted path (``ros2.topics.car1.gsp``).
    """
    raw: dict[str, Any] = {}
    if path is not None:
        with open(path) as f:
            raw = _layer(raw, yaml.safe_load(f) or {}, "")
    if vehicles is not None:
        raw["vehicles"] = copy.deepcopy(dict(vehicles))
    if update:
        raw = _layer(raw, update, "")
    raw = _layer(raw, parse_overrides(overrides), "")
    defaults = raw.get("vehicle_defaults") or {}
    raw["vehicles"] = {name: _layer(copy.deepcopy(defaults), v or {}, f"vehicles.{name}.")
                       for name, v in (raw.get("vehicles") or {}).items()}
    try:
        conf = ServiceConfig.model_validate(raw).model_dump()
    except ValidationError as e:
        raise ConfigError(_describe(e)) from None
    conf["fusion"] = _fusion_section(raw.get("fusion") or {})
    return conf


def _fusion_section(user: Mapping[str, Any]) -> dict[str, Any]:
    """fusion.engine.default_conf <- the service's settings <- ``user``, strictly (``fusion.`` paths)."""
    if not isinstance(user, Mapping):
        raise ConfigError(f"fusion must be a mapping of fusion.engine.default_conf keys, got {user!r}")
    return merge_strict(merge_strict(default_engine_conf(), FUSION_SERVICE_DEFAULTS), user, "fusion.")


def _layer(base: dict[str, Any], update: Any, where: str) -> dict[str, Any]:
    """``update`` over ``base`` key by key (mappings recursively); keys are checked later, by the schema."""
    if not isinstance(update, Mapping):
        raise ConfigError(f"{where.rstrip('.') or 'the service config'} must be a mapping, got {update!r}")
    out = dict(base)
    for k, v in update.items():
        both = isinstance(out.get(k), Mapping) and isinstance(v, Mapping)
        out[k] = _layer(out[k], v, f"{where}{k}.") if both else copy.deepcopy(v)
    return out


def _describe(err: ValidationError) -> str:
    """One clause per key: its dotted path and what is wrong (an unknown key: the known ones). The
    alternatives of a union (``tiles``: a path or ``{source, zoom}``) are joined with "or", and dropped
    where a deeper problem (an unknown or a missing sub-key) says more."""
    unknown, problems = {}, {}
    for e in err.errors():
        key = ".".join(str(p) for p in e["loc"] if not _is_union_tag(p))
        if e["type"] == "extra_forbidden":
            known = _known_keys(e["loc"][:-1])
            unknown[key] = f"unknown config key {key!r}" + (f"; known: {known}" if known else "")
        else:
            problems.setdefault(key, []).append((e["type"], e["msg"], e["input"]))
    deeper = {k.rpartition(".")[0] for k in unknown} | {k.rpartition(".")[0] for k, ps in problems.items()
                                                         if any(t == "missing" for t, _, _ in ps)}
    lines = list(unknown.values())
    for key, ps in problems.items():
        if key in deeper and all(t != "missing" for t, _, _ in ps):
            continue
        msgs = " or ".join(dict.fromkeys(m for _, m, _ in ps))
        lines.append(f"config key {key!r}: {msgs} (got {ps[0][2]!r:.80})")
    return "; ".join(lines)


def _is_union_tag(part: Any) -> bool:
    """pydantic names the union member it tried in an error's location (``VehicleTiles``, ``str``)."""
    return isinstance(part, str) and (part[:1].isupper() or "[" in part or part in ("str", "int", "float", "bool"))


def _known_keys(loc: tuple) -> list[str]:
    """The keys of the section at ``loc`` (a pydantic error location), walking the schema."""
    model: Any = ServiceConfig
    for part in loc:
        if isinstance(part, str) and part[:1].isupper():
            model = next((m for m in _members(model) if getattr(m, "__name__", None) == part), model)
            continue
        if isinstance(model, type) and issubclass(model, BaseModel) and part in model.model_fields:
            model = model.model_fields[part].annotation
        elif get_origin(model) is dict:
            model = get_args(model)[1]
        else:
            model = next((m for m in _members(model) if isinstance(m, type) and issubclass(m, BaseModel)), None)
            if model is None or part not in model.model_fields:
                return []
            model = model.model_fields[part].annotation
    models = [m for m in [model, *_members(model)] if isinstance(m, type) and issubclass(m, BaseModel)]
    return sorted(models[0].model_fields) if models else []


def _members(annotation: Any) -> tuple:
    """The members of a union annotation (``A | B | None``), else ``(annotation,)``."""
    return get_args(annotation) if get_origin(annotation) is not dict and get_args(annotation) else (annotation,)
