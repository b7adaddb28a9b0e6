"""Generate a dataset: towns, satellite tiles, drives, and the KITTI / Ford layouts plus plain logs.

Everything is seeded from ``conf['seed']``: the same config gives the same bytes. Work is
resumable: a drive with a completion marker (``logs/<drive>/DONE``) is skipped, and KITTI frames
whose files already exist are not rendered again.
"""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import yaml
from tqdm import tqdm

from ..config import dump_config
from ..data.ford import FordLayoutWriter
from ..data.kitti import KittiLayoutWriter, write_split
from ..data.tiles import write_xyz_tiles
from ..geometry import GeoOrigin, mercator_mpp
from .assets import (  # noqa: F401
    EPOCH0,
    SPLITS,
    DriveSpec,
    TownAssets,
    plan_drives,
    sat_season,
    selected_drives,
    town_origin,
    town_seed,
)
from .motion import Trajectory, gps_errors, odometry
from .photo_world import PhotoAssets, PhotoRenderer, check_photo_conf
from .raycast import GroundRenderer
from .rigs import Rig, make_rig
from .traffic import make_traffic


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


def sensor_readings(conf: dict, assets: TownAssets, spec: DriveSpec, traj: Trajectory, frame_t: np.ndarray) -> dict:
    """The drive's GPS fixes (``t_gps`` [M] s from the drive start, ``lat``/``lon``/``alt`` [M], reported
    variance ``var`` m²) and wheel odometry (``odom``: :func:`~pureacl.sim.motion.odometry`), seeded per drive."""
    rng = np.random.default_rng([assets.seed, 19, spec.index])
    g = conf["gps"]
    t_gps = np.arange(0, frame_t[-1] + 1e-9, 1.0 / g["rate_hz"])
    err = gps_errors(rng, t_gps, g)
    st = traj.at(t_gps)
    lat, lon, alt = assets.origin.from_enu(st["x"] + err["total"][:, 0], st["y"] + err["total"][:, 1], err["alt"])
    return {"t_gps": t_gps, "lat": lat, "lon": lon, "alt": alt, "var": g["report_sigma_m"] ** 2,
            "odom": odometry(rng, traj, conf["odom"])}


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
    g, o = conf["gps"], conf["odom"]
    r = sensor_readings(conf, assets, spec, traj, frame_t)
    t_gps, glat, glon, galt, var, odo = r["t_gps"], r["lat"], r["lon"], r["alt"], r["var"], r["odom"]
    _write_csv(d / "gps.csv", "stamp,lat,lon,alt,cov_ee,cov_en,cov_nn",
               [(ep + t, glat[i], glon[i], galt[i], var, 0.0, var) for i, t in enumerate(t_gps)])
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
        "map_shift_m": list(assets.map_shift_m()),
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


def backfill_map_shifts(root: str | Path, progress: bool = True) -> dict[str, list[float]]:
    """Write ``map_shift_m`` into every drive's ``logs/<drive>/meta.json`` of a world generated before the
    simulator recorded it (rebuilding each town's satellite map from ``ROOT/sim_config.yaml``, which draws
    the same shift); returns {drive: [dE, dN]}."""
    root = Path(root)
    conf = yaml.safe_load((root / "sim_config.yaml").read_text())
    metas = sorted((root / "logs").glob("*/meta.json"))
    shifts: dict[int, list[float]] = {}
    out = {}
    for path in tqdm(metas, desc="map shifts", disable=not progress, dynamic_ncols=True):
        meta = json.loads(path.read_text())
        town = int(meta["town"])
        if "map_shift_m" not in meta:
            if town not in shifts:
                shifts[town] = list(make_assets(conf, town).map_shift_m())
            meta["map_shift_m"] = shifts[town]
            path.write_text(json.dumps(meta, indent=1))
        out[path.parent.name] = meta["map_shift_m"]
    return out


def make_assets(conf: dict, town: int) -> TownAssets:
    """Town ``town`` of the config: a procedural town, or a real-photo place when ``photo.places`` is set."""
    if conf.get("photo", {}).get("places"):
        return PhotoAssets(conf, town)
    return TownAssets(conf, town)


def make_renderer(conf: dict, rig: Rig) -> GroundRenderer:
    """The ground renderer of the config (real-photo worlds add their camera look)."""
    args = (rig.cameras, rig.T_cam2body, conf["render"]["max_range_m"], conf["render"]["chunk_rays"])
    if conf.get("photo", {}).get("places"):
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
