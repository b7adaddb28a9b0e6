"""The drive plan (towns, drives, splits, seeds) and a procedural town's assets: its satellite image and its
drive-time scenes. Real-photo places (:mod:`.photo_world`) build on these; :mod:`.generate` writes them out.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
import torch

from ..geometry import GeoOrigin, OrthoCamera, mercator_mpp
from . import seasons as S
from .motion import Trajectory, route_polyline, speed_profile
from .render import Scene, degrade_satellite, jpeg, satellite_top
from .town import Town, make_town, parked_cars

EPOCH0 = 1_900_000_000.0  # fictitious Unix time of the first drive
SPLITS = ("train", "val", "test1", "test2")  # test1: same area, other time; test2: cross-area


@dataclass(frozen=True)
class DriveSpec:
    town: int
    index: int  # drive number within the town
    split: str
    frames: int
    season: str
    time_seed: int  # lighting / parked cars / traffic of the drive time

    @property
    def date(self) -> str:
        return f"2030_{1 + self.town // 28:02d}_{1 + self.town % 28:02d}"

    @property
    def name(self) -> str:
        return f"{self.date}_drive_{self.index:04d}_sync"

    @property
    def epoch(self) -> float:
        return EPOCH0 + self.town * 86400.0 + self.index * 3600.0


def town_seed(conf: dict, town: int) -> int:
    return int(conf["seed"]) * 1000 + town


def town_origin(conf: dict, town: int) -> GeoOrigin:
    o = conf["origin"]
    d = float(o["town_spacing_deg"])
    return GeoOrigin(float(o["lat"]) + d * (town % 8), float(o["lon"]) + d * 1.5 * (town // 8), float(o["alt"]))


def sat_season(conf: dict, town: int) -> str:
    names = conf["satellite"]["seasons"]
    return names[np.random.default_rng([town_seed(conf, town), 3]).integers(len(names))]


def plan_drives(conf: dict) -> list[DriveSpec]:
    """Every drive of the dataset, in generation order (town by town)."""
    sp = conf["splits"]
    specs = []
    for town in range(sp["train_towns"] + sp["test_towns"]):
        rng = np.random.default_rng([town_seed(conf, town), 5])
        sat = sat_season(conf, town)
        others = [s for s in conf["drive"]["seasons"] if s != sat] or list(conf["drive"]["seasons"])
        order = [others[i] for i in rng.permutation(len(others))]
        test_town = town >= sp["train_towns"]
        k = 0
        n_drives = sp["drives_per_town"] if not test_town or sp.get("test_drives_per_town") is None \
            else sp["test_drives_per_town"]
        for d in range(n_drives):
            specs.append(DriveSpec(town, k, "test2" if test_town else "train", sp["frames_per_drive"],
                                   order[d % len(order)], 100 + k))
            k += 1
        if not test_town and sp["val_frames"] > 0:
            specs.append(DriveSpec(town, k, "val", sp["val_frames"], order[k % len(order)], 100 + k))
            k += 1
        if not test_town and sp["same_area_frames"] > 0:
            used = {s.season for s in specs if s.town == town}
            unused = [s for s in order if s not in used] or order
            specs.append(DriveSpec(town, k, "test1", sp["same_area_frames"], unused[0], 100 + k))
            k += 1
    return specs


def selected_drives(conf: dict) -> list[DriveSpec]:
    """The drives of :func:`plan_drives` in the splits of ``splits.only`` (all when None).

    The plan is made for the whole dataset first, so a selected drive is the same drive (town,
    route, season, traffic) as in a full run: e.g. a rig's ``test2`` on another rig's test towns.
    """
    only = conf["splits"].get("only")
    specs = plan_drives(conf)
    if only is None:
        return specs
    unknown = set(only) - set(SPLITS)
    if unknown:
        raise ValueError(f"splits.only: unknown split(s) {sorted(unknown)}; choose from {list(SPLITS)}")
    return [s for s in specs if s.split in only]


# --------------------------------------------------------------------------------------------
class TownAssets:
    """A town with its satellite image and its drive-time scenes (built once, cached)."""

    def __init__(self, conf: dict, town: int):
        self.conf, self.id = conf, town
        self.seed = town_seed(conf, town)
        self.origin = town_origin(conf, town)
        self.town: Town = make_town(self.seed, conf["town"])
        self.scenes: dict[tuple[str, int], Scene] = {}
        self._sat: tuple[np.ndarray, OrthoCamera] | None = None

    def scene(self, season: str, time_seed: int, occupancy: float) -> Scene:
        key = (season, time_seed)
        if key not in self.scenes:
            rng = np.random.default_rng([self.seed, 11, time_seed])
            time = S.make_time(rng, season)
            prims = self.town.static + parked_cars(self.town, time_seed, occupancy)
            shadows = S.shadow_raster(self.town, prims, time)
            albedo = self.albedo(time, shadows, season, time_seed)
            self.scenes = {k: v for k, v in self.scenes.items() if k[1] == 0}  # keep the satellite scene only
            self.scenes[key] = Scene(self.town, albedo, time, prims)
        return self.scenes[key]

    def albedo(self, time, shadows: np.ndarray, season: str, time_seed: int) -> np.ndarray:
        """The ground's albedo raster of one scene (procedural towns: painted materials)."""
        return S.ground_albedo(self.town, time, shadows, time_seed)

    def satellite(self) -> tuple[np.ndarray, OrthoCamera]:
        """The degraded satellite image of the town at the tile resolution and its camera (town ENU)."""
        if self._sat is None:
            c = self.conf["satellite"]
            scene = self.scene(sat_season(self.conf, self.id), 0, c["parking_occupancy"])
            top = satellite_top(scene, parked_cars(self.town, 0, 0.0))
            rng = np.random.default_rng([self.seed, 13])
            mpp = mercator_mpp(self.origin.lat, int(c["zoom"]))
            img = degrade_satellite(top, self.town, {**c, "_mpp": mpp}, rng)
            n = int(np.floor(self.town.size_m / mpp))
            img = cv2.resize(img, (n, n), interpolation=cv2.INTER_AREA)
            img = jpeg(img, c["jpeg_quality"])
            shift = rng.normal(0, c["misregistration_m"], 2)
            self._shift = (float(shift[0]), float(shift[1]))
            half = n * mpp / 2  # pixel (0, 0) centre images ENU (-half + mpp/2, half - mpp/2) + shift
            cam = OrthoCamera(torch.tensor([n, n, mpp, 0.0, 0.0, -half + mpp / 2 + shift[0],
                                            half - mpp / 2 + shift[1]], dtype=torch.float64))
            self._sat = (img, cam)
        return self._sat

    def map_shift_m(self) -> tuple[float, float]:
        """The satellite map's misregistration (E, N) in metres: a world point appears in the map at its
        ENU position plus this shift (``satellite.misregistration_m`` draws it per town)."""
        self.satellite()
        return self._shift

    def motion(self, spec: DriveSpec) -> Trajectory:
        """50-Hz ground-truth trajectory of a drive in this town (:func:`drive_motion`)."""
        return drive_motion(self.conf, self, spec)

    def tile(self, e: float, n: float, size: int, mpp: float) -> np.ndarray:
        """[S, S, 3] north-up tile centred on town ENU (e, n) at ``mpp``."""
        img, cam = self.satellite()
        c = (size - 1) / 2
        d = (np.arange(size) - c) * mpp
        E, N = np.meshgrid(e + d, n - d)
        m, e0, n0 = float(cam.mpp), float(cam.origin[0]), float(cam.origin[1])
        u = ((E - e0) / m).astype(np.float32)
        v = ((n0 - N) / m).astype(np.float32)
        return cv2.remap(img, u, v, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REFLECT)


# --------------------------------------------------------------------------------------------


def drive_motion(conf: dict, assets: TownAssets, spec: DriveSpec) -> Trajectory:
    """50-Hz ground-truth trajectory of a drive."""
    rng = np.random.default_rng([assets.seed, 17, spec.index])
    duration = (spec.frames - 1) / conf["drive"]["rate_hz"]
    path = route_polyline(rng, assets.town.roads, conf["drive"]["speed_max"] * duration + 20,
                          conf["drive"]["lane_change_prob"])
    return speed_profile(rng, path, conf["drive"], conf["odom"]["rate_hz"], duration)
