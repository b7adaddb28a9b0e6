"""Ford-CVL: the Ford multi-AV seasonal data in the layout released with PureACL (ICCV 2023).

Layout::

    ROOT/V2/camera{FrontLeft,RearRight,SideLeft,SideRight}Intrinsics.yaml   ('K': 9 values, row-major)
    ROOT/V2/camera{FrontLeft,RearRight,SideLeft,SideRight}_body.yaml        camera -> body transform:
        transform: {translation: {x, y, z}, rotation: {x, y, z, w}}
    ROOT/<log>/<log>-{FL,RR,SL,SR}/<stamp_us>.png          same file names for the four cameras
    ROOT/<log>/info_files/<log>-{FL,RR,SL,SR}-names.txt    first line: the folder name, then one name a line
    ROOT/<log>/info_files/groundview_gps.npy               [F, 3] lat, lon, alt of each frame
    ROOT/<log>/info_files/groundview_{yaws,rolls,pitchs}_pose_gt.npy   [F] degrees, NED Euler angles
    ROOT/<log>/info_files/groundview_NED_pose_gt.npy       [F, 3] north, east, down (m)
    ROOT/<log>/info_files/groundview_satellite_pair.npy    [F] index of the paired satellite image
    ROOT/<log>/info_files/satellite_gps_center.npy         [M, 3] lat, lon, alt of each satellite centre
    ROOT/<log>/Satellite_Images_18/satellite_<i>_lat_<lat>_long_<lon>_zoom_18_size_640x640_scale_2.png
        north-up, centred on (lat, lon), mercator_mpp(lat, 18, 2) m/px (1280 px in the release)

Facts taken from the released data loader: the file names above, the NED heading (0 = north,
clockwise positive, degrees) and the FRD body frame with the camera yaml giving OpenCV-camera
-> body, the ground truth position from ``groundview_gps``, the satellite resolution from the
satellite centre's latitude, and the camera heights above the ground (FL 1.60, RR 1.623,
SL 1.545, SR 1.527 m), which the release hard-codes instead of reading them from the yaml.

Choices of this project where the release does not say:
- ``T_cam2body`` takes the rotation and the horizontal position from the ``_body.yaml`` and
  sets ``t[2] = -height`` (body origin on the ground).
- Heights come from the config ``camera_heights``, else from ``V2/camera_heights.yaml`` (a
  file this project's writer adds; absent in the release), else from the published values.
- Intrinsics are scaled from the size of the image file actually read (the yaml K refers to
  the native 1656x860 images), so any stored size is read correctly.
- Roll and pitch are ignored (planar pose); the yaw in ENU is ``pi/2 - heading``.
- A satellite folder spelt ``Satellit_Image_18`` (as in the release README) is also accepted.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np
import torch
import yaml
from torch.utils.data import Dataset

from pureacl.config import merge_strict, structured
from pureacl.geometry import Camera, GeoOrigin, OrthoCamera, Pose3, mercator_mpp

from .conf import FordConf
from .sample import (
    OffsetRanges,
    check_patch_fits,
    cut_patch,
    local_frame,
    read_rgb_uint8,
    rgb_to_tensor,
    sample_offsets,
    write_rgb_uint8,
)

CAMERA_FILES = {"FL": "FrontLeft", "RR": "RearRight", "SL": "SideLeft", "SR": "SideRight"}
PUBLISHED_HEIGHTS = {"FL": 1.60, "RR": 1.623, "SL": 1.545, "SR": 1.527}
CALIB_DIR, INFO_DIR, SAT_DIR = "V2", "info_files", "Satellite_Images_18"
SAT_DIR_ALIASES = (SAT_DIR, "Satellit_Image_18", "Satellite_Images")
HEIGHTS_FILE = "camera_heights.yaml"
SAT_ZOOM, SAT_SCALE = 18, 2


# calibration ---------------------------------------------------------------------------------
def quat_to_R(w: float, x: float, y: float, z: float) -> np.ndarray:
    """Unit quaternion (normalised here) -> [3, 3] rotation matrix."""
    q = np.array([w, x, y, z], dtype=np.float64)
    w, x, y, z = q / np.linalg.norm(q)
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
        [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
        [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
    ])


def R_to_quat(R: np.ndarray) -> tuple[float, float, float, float]:
    """[3, 3] rotation -> (w, x, y, z) with w >= 0 (Shepperd's method)."""
    R = np.asarray(R, dtype=np.float64)
    tr = np.trace(R)
    if tr > 0:
        s = 2 * math.sqrt(1 + tr)
        q = (s / 4, (R[2, 1] - R[1, 2]) / s, (R[0, 2] - R[2, 0]) / s, (R[1, 0] - R[0, 1]) / s)
    else:
        i = int(np.argmax(np.diag(R)))
        j, k = (i + 1) % 3, (i + 2) % 3
        s = 2 * math.sqrt(1 + R[i, i] - R[j, j] - R[k, k])
        v = [0.0, 0.0, 0.0]
        v[i] = s / 4
        v[j] = (R[j, i] + R[i, j]) / s
        v[k] = (R[k, i] + R[i, k]) / s
        q = ((R[k, j] - R[j, k]) / s, *v)
    q = np.array(q)
    return tuple(float(v) for v in (q if q[0] >= 0 else -q))


def _read_yaml(path: Path) -> dict:
    if not path.exists():
        raise FileNotFoundError(f"Ford calibration file not found: {path}")
    with open(path) as f:
        return yaml.safe_load(f)


def read_intrinsics(calib_dir: str | Path, name: str) -> np.ndarray:
    """[3, 3] K of camera ``name`` (FL, RR, SL, SR) at the native image size."""
    d = _read_yaml(Path(calib_dir) / f"camera{CAMERA_FILES[name]}Intrinsics.yaml")
    return np.asarray(d["K"], dtype=np.float64).reshape(3, 3)


def read_cam2body(calib_dir: str | Path, name: str) -> np.ndarray:
    """[4, 4] camera -> body transform of the ``_body.yaml`` (translation as stored)."""
    tf = _read_yaml(Path(calib_dir) / f"camera{CAMERA_FILES[name]}_body.yaml")["transform"]
    r, t = tf["rotation"], tf["translation"]
    T = np.eye(4)
    T[:3, :3] = quat_to_R(r["w"], r["x"], r["y"], r["z"])
    T[:3, 3] = [t["x"], t["y"], t["z"]]
    return T


def camera_heights(calib_dir: str | Path, override: Mapping[str, float] | None = None) -> dict[str, float]:
    """Camera heights above the ground: ``override`` > ``V2/camera_heights.yaml`` > published values."""
    heights = dict(PUBLISHED_HEIGHTS)
    side = Path(calib_dir) / HEIGHTS_FILE
    if side.exists():
        heights.update({k: float(v) for k, v in _read_yaml(side).items()})
    heights.update({k: float(v) for k, v in (override or {}).items()})
    return heights


def T_cam2body_from_yaml(calib_dir: str | Path, name: str, height: float) -> Pose3:
    """``T_cam2body`` (FRD, origin on the ground) of camera ``name`` at ``height`` m."""
    T = read_cam2body(calib_dir, name)
    T[2, 3] = -height
    return Pose3.from_matrix(torch.from_numpy(T).to(torch.float32))


# logs ----------------------------------------------------------------------------------------
def _sat_folder(log_dir: Path) -> Path:
    for name in SAT_DIR_ALIASES:
        if (log_dir / name).is_dir():
            return log_dir / name
    raise FileNotFoundError(f"no satellite folder ({', '.join(SAT_DIR_ALIASES)}) in {log_dir}")


def parse_satellite_name(name: str) -> tuple[int, float, float]:
    """``satellite_<i>_lat_<lat>_long_<lon>_...png`` -> (i, lat, lon)."""
    parts = Path(name).name.split("_")
    if len(parts) < 6 or parts[0] != "satellite" or parts[2] != "lat" or parts[4] != "long":
        raise ValueError(f"not a Ford satellite image name: {name}")
    return int(parts[1]), float(parts[3]), float(parts[5])


def satellite_name(i: int, lat: float, lon: float, size: int = 640, zoom: int = SAT_ZOOM,
                   scale: int = SAT_SCALE) -> str:
    return f"satellite_{i}_lat_{lat!r}_long_{lon!r}_zoom_{zoom}_size_{size}x{size}_scale_{scale}.png"


class FordLog:
    """The info arrays, names and satellite index of one log ``ROOT/<log>/``."""

    def __init__(self, root: str | Path, log: str):
        self.log, self.dir = log, Path(root) / log
        info = self.dir / INFO_DIR
        if not info.is_dir():
            raise FileNotFoundError(f"Ford log not found (no {INFO_DIR}/): {self.dir}")
        lines = (info / f"{log}-FL-names.txt").read_text().splitlines()
        self.names = [s.strip() for s in lines[1:] if s.strip()]  # the first line is the folder name
        self.gps = np.load(info / "groundview_gps.npy", allow_pickle=False)
        self.heading_deg = np.load(info / "groundview_yaws_pose_gt.npy", allow_pickle=False).reshape(-1)
        self.sat_pair = np.load(info / "groundview_satellite_pair.npy", allow_pickle=False).reshape(-1)
        n = len(self.names)
        if not (len(self.gps) == len(self.heading_deg) == len(self.sat_pair) == n):
            raise ValueError(f"{info}: {n} names but gps {len(self.gps)}, yaws {len(self.heading_deg)}, "
                             f"pairs {len(self.sat_pair)}")
        self.satellites = {}
        for f in _sat_folder(self.dir).glob("satellite_*.png"):
            i, lat, lon = parse_satellite_name(f.name)
            self.satellites[i] = (f, lat, lon)

    def __len__(self) -> int:
        return len(self.names)

    def image_path(self, camera: str, idx: int) -> Path:
        return self.dir / f"{self.log}-{camera}" / self.names[idx]

    def yaw_enu(self, idx: int) -> float:
        """ENU yaw (0 = east, CCW +) from the NED heading (0 = north, clockwise +)."""
        return math.atan2(math.cos(math.radians(self.heading_deg[idx])),
                          math.sin(math.radians(self.heading_deg[idx])))

    def stamp(self, idx: int) -> float:
        """Seconds from the image name (microseconds)."""
        try:
            return int(Path(self.names[idx]).stem) * 1e-6
        except ValueError:
            return math.nan


# dataset ---------------------------------------------------------------------------------------
class FordCrossView(Dataset):
    """Ford-CVL cross-view samples (contract in ``docs/CONTRACTS.md``), N = len(conf.cameras).

    Args:
        root: Ford-CVL root (holding ``V2/`` and the log folders).
        logs: a log id, a list of log ids, or a split name of ``conf.splits``.
        conf: overrides of :attr:`default_conf` (strict).
    """

    default_conf = structured(FordConf)  # keys, types and defaults: pureacl.data.conf.FordConf

    def __init__(self, root: str | Path, logs: str | Sequence[str], conf: Mapping | None = None):
        self.conf = merge_strict(self.default_conf, conf or {})
        self.root = Path(root)
        unknown = set(self.conf["cameras"]) - set(CAMERA_FILES)
        if unknown or not self.conf["cameras"]:
            raise ValueError(f"cameras must be a non-empty subset of {list(CAMERA_FILES)}, got {self.conf['cameras']}")
        if isinstance(logs, str):
            logs = self.conf["splits"].get(logs, [logs])
        self.logs = [FordLog(self.root, log) for log in logs]
        self.index = [(i, j) for i, log in enumerate(self.logs) for j in range(0, len(log), self.conf["stride"])]
        self.ranges = OffsetRanges.from_conf(self.conf["offset_ranges"])
        calib = self.root / CALIB_DIR
        heights = camera_heights(calib, self.conf["camera_heights"])
        names = self.conf["cameras"]
        self.K = {n: read_intrinsics(calib, n) for n in names}
        T = [T_cam2body_from_yaml(calib, n, heights[n]) for n in names]
        self.T_cam2body = Pose3(torch.stack([t.R for t in T]), torch.stack([t.t for t in T]))

    def __len__(self) -> int:
        return len(self.index)

    def offsets(self, idx: int) -> np.ndarray:
        return sample_offsets(1, self.conf["seed"], idx)[0]

    def _ground(self, log: FordLog, j: int) -> dict:
        images, cams = [], []
        size = self.conf["image_size"]
        for n in self.conf["cameras"]:
            rgb = read_rgb_uint8(log.image_path(n, j))
            cam = Camera.from_K(self.K[n], rgb.shape[1], rgb.shape[0], dtype=torch.float32)
            if size is not None:
                cam = cam.resize(int(size[0]), int(size[1]))
            images.append(rgb_to_tensor(rgb, size))
            cams.append(cam.data)
        if len({tuple(im.shape) for im in images}) > 1:
            raise ValueError(f"cameras of {log.log} frame {j} differ in size; set image_size")
        return {"images": torch.stack(images), "cameras": Camera(torch.stack(cams)),
                "T_cam2body": Pose3(self.T_cam2body.R.clone(), self.T_cam2body.t.clone())}

    def _satellite(self, log: FordLog, j: int, origin: GeoOrigin, t_gt: torch.Tensor) -> dict:
        k = int(log.sat_pair[j])
        if k not in log.satellites:
            raise FileNotFoundError(f"satellite image {k} paired with {log.log} frame {j} is missing")
        path, lat, lon = log.satellites[k]
        tile = read_rgb_uint8(path)
        e, n, _ = origin.to_enu(lat, lon)
        tile_cam = OrthoCamera.centred(tile.shape[1], tile.shape[0], mercator_mpp(lat, SAT_ZOOM, SAT_SCALE),
                                       float(e), float(n), dtype=torch.float64)
        check_patch_fits(tile_cam, t_gt.double(), self.conf["sat_size"], self.conf["sat_mpp"], self.ranges,
                         where=str(path))
        sat_image, sat_camera = cut_patch(tile, tile_cam, self.conf["sat_size"], self.conf["sat_mpp"])
        return {"sat_image": sat_image, "sat_camera": sat_camera}

    def __getitem__(self, idx: int) -> dict:
        i, j = self.index[idx]
        log = self.logs[i]
        lat, lon, alt = (float(v) for v in log.gps[j][:3])
        offsets = self.offsets(idx)
        origin, T_init, T_gt = local_frame(lat, lon, alt, log.yaw_enu(j), offsets, self.ranges)
        sample = self._ground(log, j)
        if self.conf["require_satellite"]:
            sample.update(self._satellite(log, j, origin, T_gt.t))
        sample.update({
            "T_init": T_init.to(torch.float32),
            "T_gt": T_gt.to(torch.float32),
            "camera_names": list(self.conf["cameras"]),
            "meta": {"name": f"{log.log}/{log.names[j]}", "drive": log.log, "frame": j, "stamp": log.stamp(j),
                     "lat": origin.lat, "lon": origin.lon, "offsets": offsets.tolist()},
        })
        return sample


# writer ----------------------------------------------------------------------------------------
class FordLayoutWriter:
    """Write one log (and the shared ``V2/`` calibration) in the Ford-CVL layout.

    Args:
        root: dataset root; log: log id (folder name).
        cameras: {name: (Camera at the stored image size, T_cam2body)} for names in FL, RR, SL, SR.
        origin: ENU anchor of ``groundview_NED_pose_gt.npy``.
    """

    def __init__(self, root: str | Path, log: str, cameras: Mapping[str, tuple[Camera, Pose3]],
                 origin: GeoOrigin):
        unknown = set(cameras) - set(CAMERA_FILES)
        if unknown:
            raise ValueError(f"unknown Ford camera names {sorted(unknown)}; use {list(CAMERA_FILES)}")
        self.root, self.log, self.cameras, self.origin = Path(root), log, dict(cameras), origin
        self.frames: dict[int, tuple] = {}
        self.satellites: list[tuple[float, float, float]] = []

    def add_frame(self, index: int, stamp: float, images: Mapping[str, np.ndarray], lat: float, lon: float,
                  alt: float, yaw_enu: float, sat_tile: np.ndarray | None = None, sat_lat: float | None = None,
                  sat_lon: float | None = None) -> None:
        """Write the images of frame ``index``; a new ``sat_tile`` (centred on sat_lat, sat_lon,
        mercator_mpp(sat_lat, 18, 2) m/px) is paired with this and the following frames."""
        if set(images) != set(self.cameras):
            raise ValueError(f"frame needs images for {sorted(self.cameras)}, got {sorted(images)}")
        name = f"{int(round(stamp * 1e6))}.png"
        for cam_name, img in images.items():
            w, h = (int(v) for v in self.cameras[cam_name][0].size.tolist())
            if img.shape[:2] != (h, w):
                raise ValueError(f"{cam_name} image is {img.shape[1]}x{img.shape[0]}, camera says {w}x{h}")
            write_rgb_uint8(self.root / self.log / f"{self.log}-{cam_name}" / name, img)
        if sat_tile is not None:
            if sat_lat is None or sat_lon is None:
                raise ValueError("sat_tile needs sat_lat and sat_lon")
            k = len(self.satellites)
            size = sat_tile.shape[1] // SAT_SCALE
            write_rgb_uint8(self.root / self.log / SAT_DIR / satellite_name(k, float(sat_lat), float(sat_lon), size),
                            sat_tile)
            self.satellites.append((float(sat_lat), float(sat_lon), float(alt)))
        if not self.satellites:
            raise ValueError("the first frame needs a sat_tile")
        self.frames[int(index)] = (name, lat, lon, alt, yaw_enu, len(self.satellites) - 1)

    def _write_calib(self) -> None:
        calib = self.root / CALIB_DIR
        calib.mkdir(parents=True, exist_ok=True)
        heights = {}
        for n, (cam, T) in self.cameras.items():
            K = cam.K().double().numpy()
            w, h = (int(v) for v in cam.size.tolist())
            P = np.concatenate([K, np.zeros((3, 1))], 1)
            intr = {"height": h, "width": w, "distortion_model": "plumb_bob", "D": [0.0] * 5,
                    "K": K.ravel().tolist(), "R": np.eye(3).ravel().tolist(), "P": P.ravel().tolist()}
            qw, qx, qy, qz = R_to_quat(T.R.double().numpy())
            t = T.t.double().tolist()
            body = {"header": {"frame_id": "body"}, "child_frame_id": f"camera_{CAMERA_FILES[n]}",
                    "transform": {"translation": {"x": t[0], "y": t[1], "z": t[2]},
                                  "rotation": {"x": qx, "y": qy, "z": qz, "w": qw}}}
            for fname, data in ((f"camera{CAMERA_FILES[n]}Intrinsics.yaml", intr),
                                (f"camera{CAMERA_FILES[n]}_body.yaml", body)):
                with open(calib / fname, "w") as f:
                    yaml.safe_dump(data, f, sort_keys=False)
            heights[n] = -t[2]
        with open(calib / HEIGHTS_FILE, "w") as f:
            yaml.safe_dump(heights, f)

    def close(self) -> None:
        """Write names, info arrays and calibration."""
        order = sorted(self.frames)
        rows = [self.frames[i] for i in order]
        names = [r[0] for r in rows]
        if names != sorted(names):
            raise ValueError("stamps must increase with the frame index")
        info = self.root / self.log / INFO_DIR
        info.mkdir(parents=True, exist_ok=True)
        for cam_name in CAMERA_FILES:
            if cam_name in self.cameras:
                folder = f"{self.log}-{cam_name}"
                (info / f"{folder}-names.txt").write_text("\n".join([folder, *names]) + "\n")
        gps = np.array([[r[1], r[2], r[3]] for r in rows], dtype=np.float64)
        heading = np.array([math.degrees(math.atan2(math.cos(r[4]), math.sin(r[4]))) for r in rows])
        enu = self.origin.to_enu(gps[:, 0], gps[:, 1], gps[:, 2])
        np.save(info / "groundview_gps.npy", gps)
        np.save(info / "groundview_yaws_pose_gt.npy", heading)
        np.save(info / "groundview_rolls_pose_gt.npy", np.zeros(len(rows)))
        np.save(info / "groundview_pitchs_pose_gt.npy", np.zeros(len(rows)))
        np.save(info / "groundview_NED_pose_gt.npy", np.stack([enu[:, 1], enu[:, 0], -enu[:, 2]], -1))
        np.save(info / "groundview_satellite_pair.npy", np.array([r[5] for r in rows], dtype=np.int64))
        np.save(info / "satellite_gps_center.npy", np.array(self.satellites, dtype=np.float64).reshape(-1, 3))
        self._write_calib()

    def __enter__(self) -> FordLayoutWriter:
        return self

    def __exit__(self, exc_type, *_) -> None:
        if exc_type is None:
            self.close()
