"""Default configuration of ``pureacl sim`` (every key a YAML file or override may set).

Structured (:func:`pureacl.config.structured`): one dataclass per section declares every key with its type and
default, and a YAML file or ``key=value`` override of the wrong type raises
:class:`~pureacl.errors.ConfigError` naming the key's dotted path. :data:`DEFAULT_CONF` is read as a dict
(``conf["town"]["roads"]["grid"]``). Light on purpose: no torch, no numpy.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

from ..config import list_field, structured

__all__ = ["DEFAULT_CONF", "Season", "SimConf", "OriginConf", "SplitsConf", "TownConf", "RoadsConf",
           "TownObjectsConf", "SatelliteConf", "DriveConf", "GpsConf", "OdomConf", "RenderConf", "WriteConf",
           "PhotoConf", "PhotoObjectsConf", "PhotoAppearanceConf", "PhotoCameraConf"]

#: a capture time of year (the keys of :data:`pureacl.sim.seasons.SEASONS`)
Season = Literal["summer", "spring", "autumn", "winter"]


@dataclass
class OriginConf:
    lat: float = 49.011
    lon: float = 8.416
    alt: float = 115.0
    town_spacing_deg: float = 0.01


@dataclass
class SplitsConf:
    train_towns: int = 8
    test_towns: int = 2  # cross-area: never used in training
    drives_per_town: int = 2
    test_drives_per_town: int | None = None  # drives per cross-area town; None = drives_per_town
    frames_per_drive: int = 150
    val_frames: int = 40  # one validation drive per train town (covariance calibration)
    same_area_frames: int = 50  # one other-time drive per train town (same-area test)
    offset_seed: int = 1234  # frozen test offsets
    # render only these splits, e.g. [test2]: the same towns and drives as a full run (names checked by
    # pureacl.sim.generate.selected_drives against its SPLITS)
    only: list[str] | None = None


@dataclass
class RoadsConf:
    grid: int = 4
    margin_m: float = 45.0
    jitter: float = 0.09
    drop_prob: float = 0.2
    curve_prob: float = 0.35
    main_prob: float = 0.3
    parking_prob: float = 0.35
    roundabout_prob: float = 0.25


@dataclass
class TownObjectsConf:
    building_tries: int = 700
    max_buildings: int = 90
    tree_row_prob: float = 0.6
    wall_prob: float = 0.4
    park_trees: int = 60


@dataclass
class TownConf:
    size_m: float = 400.0
    mpp: float = 0.1
    roads: RoadsConf = field(default_factory=RoadsConf)
    objects: TownObjectsConf = field(default_factory=TownObjectsConf)


@dataclass
class SatelliteConf:
    zoom: int = 19
    seasons: list[Season] = list_field("summer", "spring")
    blur_sigma_px: float = 0.6
    jpeg_quality: int = 70
    misregistration_m: float = 0.3  # sigma of a per-town constant shift
    parking_occupancy: float = 0.6
    tile_size: int = 512  # per-frame KITTI-style tile


@dataclass
class DriveConf:
    seasons: list[Season] = list_field("summer", "autumn", "winter", "spring")  # drive time differs from satellite time
    rate_hz: float = 10.0
    speed_min: float = 5.0
    speed_max: float = 15.0
    a_lat_max: float = 2.5
    a_lon_max: float = 1.5
    lane_change_prob: float = 0.5  # per main-road edge
    moving_cars: int = 30
    pedestrians: int = 50
    parking_occupancy: float = 0.6


@dataclass
class GpsConf:
    rate_hz: float = 10.0
    white_sigma_m: float = 0.8
    bias_sigma_m: float = 2.0  # Gauss-Markov, per axis
    bias_tau_s: float = 60.0
    jump_rate_hz: float = 0.01  # multipath events per second
    jump_sigma_m: float = 6.0
    jump_duration_s: list[float] = list_field(2.0, 6.0)
    alt_sigma_m: float = 1.5
    report_sigma_m: float = 2.5  # sigma written into cov_ee / cov_nn


@dataclass
class OdomConf:
    rate_hz: float = 50.0
    v_sigma: float = 0.05  # m/s white
    yaw_rate_sigma: float = 0.005  # rad/s white
    scale_sigma: float = 0.02  # per-drive speed scale error
    yaw_rate_bias_sigma: float = 0.002  # rad/s per-drive constant bias


@dataclass
class RenderConf:
    max_range_m: float = 150.0
    chunk_rays: int = 65536


@dataclass
class WriteConf:
    kitti: bool = True
    logs: bool = True
    xyz_tiles: bool = True
    masks: bool = False  # per-frame occluder masks (masks/...png: 0 ground, 1 sky, 2 static, 3 moving)


@dataclass
class PhotoObjectsConf:
    parking_prob: float = 0.5
    tree_row_prob: float = 0.5
    wall_prob: float = 0.35
    facade_prob: float = 0.5


@dataclass
class PhotoAppearanceConf:
    sat_gain: float = 0.08
    sat_gamma: float = 0.12
    drive_gain: float = 0.08
    drive_gamma: float = 0.15


@dataclass
class PhotoCameraConf:
    ev: float = 0.5
    wb: float = 0.08
    blur_px: list[float] = list_field(0.0, 0.9)
    noise: list[float] = list_field(0.005, 0.03)
    jpeg: list[int] = list_field(70, 95)


@dataclass
class PhotoConf:
    """Real-photo worlds (:mod:`pureacl.sim.photo_world`): empty places = procedural towns."""

    places: list[str] = list_field()  # orthophoto folders, one town each, in town order: train places, then test places
    # the cross-area places (test2 only); must be the last splits.test_towns places
    test_places: list[str] = list_field()
    root: str | None = None  # orthophoto folder; None = $PUREACL_ORTHOPHOTOS or ../shared/data/orthophotos
    roads_dir: str | None = None  # folder of <place>.geojson centre lines; None = the shipped pureacl/sim/roads_geojson
    mpp: float = 0.125  # ground raster resolution (m/px)
    margin_m: float = 10.0  # world beyond the image footprint (smoothly filled)
    patch_half_m: float = 48.2  # 256 px x 0.32 m / 2 + the largest initial offset (5 m, 5 m): 40.96 + 7.07
    # untraced drive lines per training place, drawn at random where the patch fits (any ground, not only
    # streets; docs/TRAINING.md "Round 12"); never on the test places. A place without a traced GeoJSON
    # then uses these alone
    virtual_roads: int = 0
    virtual_road_m: list[float] = list_field(40.0, 100.0)  # length range of one such line (m)
    objects: PhotoObjectsConf = field(default_factory=PhotoObjectsConf)
    appearance: PhotoAppearanceConf = field(default_factory=PhotoAppearanceConf)
    camera: PhotoCameraConf = field(default_factory=PhotoCameraConf)


@dataclass
class SimConf:
    """The whole ``pureacl sim`` config."""

    seed: int = 0
    rig: Literal["front", "surround"] = "front"
    size: str | None = None  # "WxH" per camera (or "full"); None = rig default
    origin: OriginConf = field(default_factory=OriginConf)
    splits: SplitsConf = field(default_factory=SplitsConf)
    town: TownConf = field(default_factory=TownConf)
    satellite: SatelliteConf = field(default_factory=SatelliteConf)
    drive: DriveConf = field(default_factory=DriveConf)
    gps: GpsConf = field(default_factory=GpsConf)
    odom: OdomConf = field(default_factory=OdomConf)
    render: RenderConf = field(default_factory=RenderConf)
    write: WriteConf = field(default_factory=WriteConf)
    # real-photo worlds (pureacl.sim.photo_world): empty places = procedural towns
    photo: PhotoConf = field(default_factory=PhotoConf)


DEFAULT_CONF = structured(SimConf)
