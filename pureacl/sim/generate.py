"""Generate a dataset: towns, satellite tiles, drives, and the KITTI / Ford layouts plus plain logs.

Everything is seeded from ``conf['seed']``: the same config gives the same bytes. Work is
resumable: a drive with a completion marker (``logs/<drive>/DONE``) is skipped, and KITTI frames
whose files already exist are not rendered again.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
import torch
import yaml
from tqdm import tqdm

from ..config import dump_config
from ..data.ford import FordLayoutWriter
from ..data.kitti import KittiLayoutWriter, write_split
from ..data.tiles import write_xyz_tiles
from ..geometry import GeoOrigin, OrthoCamera, mercator_mpp
from . import seasons as S
from .motion import Trajectory, gps_errors, odometry, route_polyline, speed_profile
from .raycast import GroundRenderer
from .render import Scene, degrade_satellite, jpeg, satellite_top
from .rigs import Rig, make_rig
from .town import Town, make_town, parked_cars
from .traffic import make_traffic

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
            half = n * mpp / 2  # pixel (0, 0) centre images ENU (-half + mpp/2, half - mpp/2) + shift
            cam = OrthoCamera(torch.tensor([n, n, mpp, 0.0, 0.0, -half + mpp / 2 + shift[0],
                                            half - mpp / 2 + shift[1]], dtype=torch.float64))
            self._sat = (img, cam)
        return self._sat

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


def oxts_record(origin: GeoOrigin, x: float, y: float, yaw: float, v: float, w: float, a: float) -> list[float]:
    """The 30 KITTI OXTS fields of a planar ground-truth state."""
    lat, lon, alt = origin.from_enu(x, y, 0.0)
    vn, ve = v * np.sin(yaw), v * np.cos(yaw)
    return [float(lat), float(lon), float(alt), 0.0, 0.0, yaw, vn, ve, v, 0.0, 0.0, a, v * w, 9.81, a, v * w, 9.81,
            0.0, 0.0, w, 0.0, 0.0, w, 0.05, 0.02, 4, 12, 5, 5, 6]


def _write_csv(path: Path, header: str, rows) -> None:
    """Rows are tuples of values or already formatted strings."""
    lines = [header] + [r if isinstance(r, str) else ",".join(_fmt(v) for v in r) for r in rows]
    path.write_text("\n".join(lines) + "\n")


def _fmt(v) -> str:
    return v if isinstance(v, str) else (str(int(v)) if isinstance(v, (int, np.integer)) else f"{float(v):.9f}")


def write_logs(root: Path, conf: dict, assets: TownAssets, spec: DriveSpec, rig: Rig, traj: Trajectory,
               frame_t: np.ndarray, frame_paths: list[list[str]]) -> dict:
    """Plain logs of a drive (``docs/CONTRACTS.md`` "Drive logs") plus the JSON-lines measurement log."""
    d = root / "logs" / spec.name
    d.mkdir(parents=True, exist_ok=True)
    origin, ep = assets.origin, spec.epoch
    gt = traj.at(frame_t)
    lat, lon, _ = origin.from_enu(gt["x"], gt["y"], 0.0)
    _write_csv(d / "gt.csv", "stamp,frame,x,y,yaw,lat,lon",
               [(ep + t, i, gt["x"][i], gt["y"][i], gt["yaw"][i], lat[i], lon[i]) for i, t in enumerate(frame_t)])
    rng = np.random.default_rng([assets.seed, 19, spec.index])
    g = conf["gps"]
    t_gps = np.arange(0, frame_t[-1] + 1e-9, 1.0 / g["rate_hz"])
    err = gps_errors(rng, t_gps, g)
    st = traj.at(t_gps)
    glat, glon, galt = origin.from_enu(st["x"] + err["total"][:, 0], st["y"] + err["total"][:, 1], err["alt"])
    var = g["report_sigma_m"] ** 2
    _write_csv(d / "gps.csv", "stamp,lat,lon,alt,cov_ee,cov_en,cov_nn",
               [(ep + t, glat[i], glon[i], galt[i], var, 0.0, var) for i, t in enumerate(t_gps)])
    o = conf["odom"]
    odo = odometry(rng, traj, o)
    _write_csv(d / "odom.csv", "stamp,v,yaw_rate,var_v,var_yaw_rate",
               [(ep + t, odo["v"][i], odo["yaw_rate"][i], o["v_sigma"] ** 2, o["yaw_rate_sigma"] ** 2)
                for i, t in enumerate(odo["t"])])
    _write_csv(d / "frames.csv", "stamp,frame," + ",".join(rig.names),
               [",".join([_fmt(ep + t), str(i), *frame_paths[i]]) for i, t in enumerate(frame_t)])
    _write_measurements(d / "measurements.jsonl", origin, ep, frame_t, odo, o, t_gps, glat, glon, var)
    meta = {
        "origin": origin.to_dict(), "rig": rig.name, "town": assets.id, "split": spec.split, "season": spec.season,
        "satellite_season": sat_season(conf, assets.id), "epoch": ep, "rate_hz": conf["drive"]["rate_hz"],
        "cameras": {"names": rig.names, "size": [int(v) for v in rig.cameras[0].size.tolist()],
                    "intrinsics": [c.data.tolist() for c in rig.cameras],
                    "extrinsics": [T.matrix().tolist() for T in rig.T_cam2body]},
        "tiles": {"folder": "tiles", "zoom": int(conf["satellite"]["zoom"])},
        "noise": {"gps": g, "odom": o, "odom_scale": float(odo["scale"]), "odom_yaw_rate_bias": float(odo["bias"])},
    }
    (d / "meta.json").write_text(json.dumps(meta, indent=1))
    return meta


def _write_measurements(path: Path, origin: GeoOrigin, ep: float, frame_t, odo: dict, o: dict, t_gps, glat, glon,
                        var: float) -> None:
    events = [(ep + t, 0, {"type": "frame", "stamp": ep + t, "key": i}) for i, t in enumerate(frame_t)]
    events += [(ep + t, 1, {"type": "odom", "stamp": ep + t, "v": float(odo["v"][i]),
                            "yaw_rate": float(odo["yaw_rate"][i]), "var_v": o["v_sigma"] ** 2,
                            "var_w": o["yaw_rate_sigma"] ** 2}) for i, t in enumerate(odo["t"])]
    events += [(ep + t, 2, {"type": "gps", "stamp": ep + t, "lat": float(glat[i]), "lon": float(glon[i]),
                            "cov": [[var, 0.0], [0.0, var]]}) for i, t in enumerate(t_gps)]
    events.sort(key=lambda e: (e[0], e[1]))
    with open(path, "w") as f:
        f.write(json.dumps({"type": "header", "version": 1, "origin": origin.to_dict()}) + "\n")
        for _, _, ev in events:
            f.write(json.dumps(ev) + "\n")


# --------------------------------------------------------------------------------------------
def render_drive(root: Path, conf: dict, assets: TownAssets, spec: DriveSpec, rig: Rig,
                 renderer: GroundRenderer, bar: tqdm | None = None) -> None:
    """Render and write one drive, then its logs and its completion marker."""
    traj = assets.motion(spec)
    frame_t = np.arange(spec.frames) / conf["drive"]["rate_hz"]
    states = traj.at(frame_t)
    scene = assets.scene(spec.season, spec.time_seed, conf["drive"]["parking_occupancy"])
    traffic = make_traffic(assets.town, traj, spec.time_seed, conf["drive"]["moving_cars"],
                           conf["drive"]["pedestrians"], conf["drive"])
    c = conf["satellite"]
    size = int(c["tile_size"])
    writer, paths = _open_writer(root, assets, spec, rig), []
    for i, t in enumerate(frame_t):
        x, y, yaw = (float(states[k][i]) for k in ("x", "y", "yaw"))
        lat, lon, alt = (float(v) for v in assets.origin.from_enu(x, y, 0.0))
        mpp = mercator_mpp(lat, 18, 2)
        stamp = spec.epoch + float(t)
        if rig.name == "front":
            rel = f"raw_data/{spec.date}/{spec.name}/image_02/data/{i:010d}.png"
            paths.append([rel])
            done = [(root / rel).exists(), (writer.drive_dir / "oxts" / "data" / f"{i:010d}.txt").exists(),
                    (root / "satmap" / spec.date / spec.name / f"{i:010d}.png").exists()]
            if all(done):
                writer.stamps[i] = stamp
            else:
                out = renderer.render(scene, traffic.at(float(t)), (x, y, yaw))
                oxts = oxts_record(assets.origin, x, y, yaw, float(states["v"][i]), float(states["yaw_rate"][i]),
                                   float(states["a"][i]))
                writer.add_frame(i, out.images[0], oxts, stamp, assets.tile(x, y, size, mpp))
                if conf["write"]["masks"]:
                    write_mask(root / "masks" / spec.date / spec.name / f"{i:010d}.png", out, 0)
        else:
            out = renderer.render(scene, traffic.at(float(t)), (x, y, yaw))
            name = f"{int(round(stamp * 1e6))}.png"
            paths.append([f"{spec.name}/{spec.name}-{n}/{name}" for n in rig.names])
            writer.add_frame(i, stamp, dict(zip(rig.names, out.images)), lat, lon, alt, yaw,
                             sat_tile=assets.tile(x, y, size, mpp), sat_lat=lat, sat_lon=lon)
            if conf["write"]["masks"]:
                for k, n in enumerate(rig.names):
                    write_mask(root / "masks" / spec.name / n / name, out, k)
        if bar is not None:
            bar.update(1)
    writer.close()
    write_logs(root, conf, assets, spec, rig, traj, frame_t, paths)
    (root / "logs" / spec.name / "DONE").write_text("ok\n")


def write_mask(path: Path, out, cam: int) -> None:
    """Occluder mask of camera ``cam`` as a PNG: 0 ground plane, 1 sky, 2 static object, 3 moving object."""
    m = np.ones(out.ground[cam].shape, np.uint8)
    m[out.ground[cam]] = 0
    m[out.offground[cam]] = 2
    m[out.moving[cam]] = 3
    path.parent.mkdir(parents=True, exist_ok=True)
    cv2.imwrite(str(path), m)


def make_assets(conf: dict, town: int) -> TownAssets:
    """Town ``town`` of the config: a procedural town, or a real-photo place when ``photo.places`` is set."""
    if conf.get("photo", {}).get("places"):
        from .photo_world import PhotoAssets

        return PhotoAssets(conf, town)
    return TownAssets(conf, town)


def make_renderer(conf: dict, rig: Rig) -> GroundRenderer:
    """The ground renderer of the config (real-photo worlds add their camera look)."""
    args = (rig.cameras, rig.T_cam2body, conf["render"]["max_range_m"], conf["render"]["chunk_rays"])
    if conf.get("photo", {}).get("places"):
        from .photo_world import PhotoRenderer, check_photo_conf

        check_photo_conf(conf)
        return PhotoRenderer(*args, look=conf["photo"]["camera"])
    return GroundRenderer(*args)


def _open_writer(root: Path, assets: TownAssets, spec: DriveSpec, rig: Rig):
    if rig.name == "front":
        K = rig.cameras[0].K().double().numpy()
        size = tuple(int(v) for v in rig.cameras[0].size.tolist())
        T = rig.T_cam2body[0]
        return KittiLayoutWriter(root, spec.date, spec.name, K, size, T, camera_height=float(-T.t[2]))
    return FordLayoutWriter(root, spec.name, {n: (c, T) for n, c, T in zip(rig.names, rig.cameras, rig.T_cam2body)},
                            assets.origin)


def write_splits(root: Path, conf: dict, specs: list[DriveSpec], rig: Rig) -> None:
    """KITTI split files (frozen offsets on val/test) or, for the Ford layout, ``splits.yaml``.

    ``specs`` is the whole plan; only the splits of ``splits.only`` are written, with the same
    frozen offsets as in a full run (the offset generator runs over every split in order).
    """
    only = conf["splits"].get("only")
    rng = np.random.default_rng(conf["splits"]["offset_seed"])
    by_split = {s: [d for d in specs if d.split == s] for s in SPLITS}
    if rig.name == "front":
        for split, drives in by_split.items():
            lines = []
            for d in drives:
                for i in range(d.frames):
                    name = f"{d.date}/{d.name}/{i:010d}.png"
                    if split != "train":
                        name += " " + " ".join(f"{v:.6f}" for v in rng.uniform(-1, 1, 3))
                    lines.append(name)
            if lines and (only is None or split in only):
                write_split(root, split, lines)
    with open(root / "splits.yaml", "w") as f:
        yaml.safe_dump({s: [d.name for d in drives] for s, drives in by_split.items() if only is None or s in only},
                       f, sort_keys=False)


def resolve_rig(conf: dict) -> Rig:
    size = conf["size"]
    if isinstance(size, str):
        size = None if size.lower() in ("", "default") else size
    if size == "full":
        return make_rig(conf["rig"], make_rig(conf["rig"]).full_size)
    if isinstance(size, str):
        w, h = size.lower().split("x")
        size = (int(w), int(h))
    return make_rig(conf["rig"], size)


def generate(conf: dict, out: str | Path, progress: bool = True) -> Path:
    """Generate the whole dataset of ``conf`` into ``out`` (resumable); returns ``out``."""
    root = Path(out)
    root.mkdir(parents=True, exist_ok=True)
    dump_config(conf, root / "sim_config.yaml")
    rig = resolve_rig(conf)
    specs = selected_drives(conf)
    renderer = make_renderer(conf, rig)
    todo = [s for s in specs if not (root / "logs" / s.name / "DONE").exists()]
    bar = tqdm(total=sum(s.frames for s in todo), desc=f"sim {rig.name}", unit="frame", disable=not progress)
    for town in sorted({s.town for s in todo}):
        assets = make_assets(conf, town)
        if conf["write"]["xyz_tiles"]:
            img, cam = assets.satellite()
            write_xyz_tiles(img, cam, assets.origin, int(conf["satellite"]["zoom"]), root / "tiles")
        for spec in (s for s in todo if s.town == town):
            bar.set_postfix_str(spec.name)
            render_drive(root, conf, assets, spec, rig, renderer, bar)
    bar.close()
    write_splits(root, conf, plan_drives(conf), rig)
    (root / "DATA_READY").write_text(json.dumps({"drives": len(specs), "frames": sum(s.frames for s in specs),
                                                 "rig": rig.name}) + "\n")
    return root
