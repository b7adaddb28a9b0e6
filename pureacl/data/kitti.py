"""KITTI raw + satellite tiles, the layout of the KITTI cross-view benchmark (Shi & Li, CVPR 2022).

Layout (``RAW`` is ``ROOT/raw_data`` when that folder exists, else ``ROOT`` itself, so a plain
KITTI raw download such as ``<date>/<drive>/...`` is read in place)::

    RAW/<date>/calib_cam_to_cam.txt, calib_imu_to_velo.txt, calib_velo_to_cam.txt
    RAW/<date>/<drive>/image_02/data/<frame:010d>.png   + image_02/timestamps.txt
    RAW/<date>/<drive>/oxts/data/<frame:010d>.txt       + oxts/timestamps.txt  (30 fields)
    ROOT/satmap/<date>/<drive>/<frame:010d>.png          north-up tile centred on the frame's
                                                         OXTS lat/lon, mercator_mpp(lat, 18, 2) m/px
    ROOT/<split>_files.txt   "<date>/<drive>/<frame:010d>.png" [lateral longitudinal yaw fractions]

Extrinsics: ``T_cam2body`` of camera 02 comes from the chain rect-cam2 <- rect-cam0 <-
cam0 <- velodyne <- IMU (``P_rect_02``, ``R_rect_00``, ``calib_velo_to_cam``,
``calib_imu_to_velo``); the IMU frame (x forward, y left, z up) is turned into the FRD body
frame whose origin is the ground point below the IMU (where the OXTS pose is measured), and
the camera height above the ground is the configured ``camera_height`` (KITTI: 1.65 m).

Timestamps are read as UTC and returned as seconds since the Unix epoch.
"""

from __future__ import annotations

import calendar
import json
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, replace
from datetime import UTC, datetime
from functools import lru_cache
from pathlib import Path

import cv2
import numpy as np
import torch
from torch.utils.data import Dataset

from pureacl.config import merge_strict, structured
from pureacl.geometry import Camera, OrthoCamera, Pose2, Pose3, mercator_mpp

from .conf import KittiConf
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

OXTS_FIELDS = (
    "lat", "lon", "alt", "roll", "pitch", "yaw", "vn", "ve", "vf", "vl", "vu", "ax", "ay", "az",
    "af", "al", "au", "wx", "wy", "wz", "wf", "wl", "wu", "pos_accuracy", "vel_accuracy",
    "navstat", "numsats", "posmode", "velmode", "orimode",
)
OXTS_INT_FIELDS = 5  # the last five fields are integers
R_FLU2FRD = np.diag([1.0, -1.0, -1.0])
WRITER_IMU_HEIGHT = 0.93  # IMU height above ground in the calibration the writer invents (m)
_MONTHS = ("Jan", "Feb", "Mar", "Apr", "May", "Jun", "Jul", "Aug", "Sep", "Oct", "Nov", "Dec")


# calibration ---------------------------------------------------------------------------------
def read_calib_file(path: str | Path) -> dict[str, np.ndarray]:
    """Numeric entries of a KITTI calibration text file (``key: v1 v2 ...``) as float64 arrays."""
    out = {}
    for line in Path(path).read_text().splitlines():
        if ":" not in line:
            continue
        key, val = line.split(":", 1)
        try:
            out[key.strip()] = np.array([float(v) for v in val.split()], dtype=np.float64)
        except ValueError:
            continue  # calib_time and other text fields
    return out


def _rt(R: np.ndarray, t: np.ndarray) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = R.reshape(3, 3)
    T[:3, 3] = t.reshape(3)
    return T


@dataclass(frozen=True)
class KittiCalib:
    """Calibration of the left colour camera (02) of one KITTI recording day.

    ``K [3,3]`` at ``image_size`` (W, H) (from ``P_rect_02`` / ``S_rect_02``), ``T_cam2imu [4,4]``.
    """

    K: np.ndarray
    image_size: tuple[int, int]
    T_cam2imu: np.ndarray

    def T_cam2body(self, camera_height: float) -> Pose3:
        """Extrinsics in the FRD body frame on the ground below the IMU, camera at ``camera_height``."""
        T = _rt(R_FLU2FRD, np.zeros(3)) @ self.T_cam2imu
        T[2, 3] = -camera_height
        return Pose3.from_matrix(torch.from_numpy(T).to(torch.float32))

    def camera(self) -> Camera:
        return Camera.from_K(self.K, *self.image_size, dtype=torch.float32)


def load_calib(date_dir: str | Path) -> KittiCalib:
    """Parse ``calib_cam_to_cam.txt``, ``calib_velo_to_cam.txt`` and ``calib_imu_to_velo.txt`` of a day."""
    date_dir = Path(date_dir)
    c2c = read_calib_file(date_dir / "calib_cam_to_cam.txt")
    v2c = read_calib_file(date_dir / "calib_velo_to_cam.txt")
    i2v = read_calib_file(date_dir / "calib_imu_to_velo.txt")
    P2 = c2c["P_rect_02"].reshape(3, 4)
    K = P2[:, :3].copy()
    T_rect0_to_cam2 = _rt(np.eye(3), np.linalg.solve(K, P2[:, 3]))
    T_cam0_to_rect0 = _rt(c2c["R_rect_00"], np.zeros(3))
    T_imu2cam2 = T_rect0_to_cam2 @ T_cam0_to_rect0 @ _rt(v2c["R"], v2c["T"]) @ _rt(i2v["R"], i2v["T"])
    w, h = (int(round(v)) for v in c2c["S_rect_02"])
    return KittiCalib(K=K, image_size=(w, h), T_cam2imu=np.linalg.inv(T_imu2cam2))


def _fmt_e(values) -> str:
    return " ".join(f"{float(v):e}" for v in np.asarray(values, dtype=np.float64).ravel())


def _calib_time(date: str) -> str:
    y, m, d = (int(v) for v in date.split("_"))
    return f"{d:02d}-{_MONTHS[m - 1]}-{y:04d} 00:00:00"


def write_calib(date_dir: str | Path, date: str, K, image_size: tuple[int, int], T_cam2body: Pose3) -> None:
    """Write the three KITTI calibration files so that :func:`load_calib` gives back ``K`` and the
    rotation / horizontal position of ``T_cam2body`` (the height is the reader's ``camera_height``)."""
    date_dir = Path(date_dir)
    date_dir.mkdir(parents=True, exist_ok=True)
    K = np.asarray(K, dtype=np.float64).reshape(3, 3)
    T_c2b = T_cam2body.matrix().double().numpy()
    T_cam2imu = _rt(R_FLU2FRD, np.zeros(3)) @ T_c2b
    T_cam2imu[2, 3] = -T_c2b[2, 3] - WRITER_IMU_HEIGHT
    T_imu2cam = np.linalg.inv(T_cam2imu)  # imu -> velo is the identity, R_rect_00 too
    stamp = f"calib_time: {_calib_time(date)}\n"
    lines = [stamp.rstrip("\n"), "corner_dist: 9.950000e-02"]
    P = np.concatenate([K, np.zeros((3, 1))], 1)
    for i in range(4):
        c = f"{i:02d}"
        lines += [f"S_{c}: {_fmt_e(image_size)}", f"K_{c}: {_fmt_e(K)}", f"D_{c}: {_fmt_e(np.zeros(5))}",
                  f"R_{c}: {_fmt_e(np.eye(3))}", f"T_{c}: {_fmt_e(np.zeros(3))}",
                  f"S_rect_{c}: {_fmt_e(image_size)}", f"R_rect_{c}: {_fmt_e(np.eye(3))}",
                  f"P_rect_{c}: {_fmt_e(P)}"]
    (date_dir / "calib_cam_to_cam.txt").write_text("\n".join(lines) + "\n")
    (date_dir / "calib_imu_to_velo.txt").write_text(
        stamp + f"R: {_fmt_e(np.eye(3))}\nT: {_fmt_e(np.zeros(3))}\n")
    (date_dir / "calib_velo_to_cam.txt").write_text(
        stamp + f"R: {_fmt_e(T_imu2cam[:3, :3])}\nT: {_fmt_e(T_imu2cam[:3, 3])}\n"
        f"delta_f: {_fmt_e(np.zeros(2))}\ndelta_c: {_fmt_e(np.zeros(2))}\n")


# OXTS and timestamps -------------------------------------------------------------------------
def read_oxts(path: str | Path) -> np.ndarray:
    """One OXTS text file -> [30] float64 (field order :data:`OXTS_FIELDS`)."""
    vals = np.array([float(v) for v in Path(path).read_text().split()], dtype=np.float64)
    if vals.shape != (30,):
        raise ValueError(f"{path}: expected 30 OXTS fields, got {vals.shape[0]}")
    return vals


def format_oxts(oxts) -> str:
    """[30] values -> one OXTS line in KITTI's text format."""
    oxts = np.asarray(oxts, dtype=np.float64).ravel()
    if oxts.shape != (30,):
        raise ValueError(f"expected 30 OXTS fields, got {oxts.shape}")
    floats = [f"{v:.14g}" for v in oxts[:-OXTS_INT_FIELDS]]
    ints = [str(int(round(v))) for v in oxts[-OXTS_INT_FIELDS:]]
    return " ".join(floats + ints)


def parse_timestamp(text: str) -> float:
    """``2011-09-26 13:08:24.967930880`` (UTC) -> Unix seconds."""
    text = text.strip()
    base, _, frac = text.partition(".")
    t = calendar.timegm(datetime.strptime(base, "%Y-%m-%d %H:%M:%S").timetuple())
    return t + (int(frac.ljust(9, "0")[:9]) * 1e-9 if frac else 0.0)


def format_timestamp(stamp: float) -> str:
    """Unix seconds -> KITTI's ``YYYY-MM-DD HH:MM:SS.nnnnnnnnn`` (UTC)."""
    ns = int(round(stamp * 1e9))
    sec, nsec = divmod(ns, 10**9)
    return datetime.fromtimestamp(sec, UTC).strftime("%Y-%m-%d %H:%M:%S") + f".{nsec:09d}"


def read_timestamps(path: str | Path) -> np.ndarray:
    """A KITTI ``timestamps.txt`` -> [N] float64 Unix seconds."""
    return np.array([parse_timestamp(s) for s in Path(path).read_text().splitlines() if s.strip()])


def oxts_poses(oxts: np.ndarray, origin) -> Pose2:
    """ENU poses of OXTS records.

    Args:
        oxts: [N, 30] records; origin: :class:`GeoOrigin` of the map frame.
    Returns:
        Pose2 [N] float64 ``T_body2map`` (yaw is OXTS yaw: 0 = east, CCW +).
    """
    enu = origin.to_enu(oxts[:, 0], oxts[:, 1], oxts[:, 2])
    return Pose2(torch.from_numpy(np.stack([enu[:, 0], enu[:, 1], oxts[:, 5]], -1)))


class KittiDrive:
    """Files of one drive: ``RAW/<date>/<drive>/``."""

    def __init__(self, raw_root: str | Path, date: str, drive: str):
        self.date, self.drive = date, drive
        self.path = Path(raw_root) / date / drive
        if not self.path.is_dir():
            raise FileNotFoundError(f"KITTI drive folder not found: {self.path}")
        self._image_stamps: np.ndarray | None = None

    def image_path(self, frame: int) -> Path:
        return self.path / "image_02" / "data" / f"{frame:010d}.png"

    def oxts(self, frame: int) -> np.ndarray:
        return read_oxts(self.path / "oxts" / "data" / f"{frame:010d}.txt")

    def all_oxts(self) -> np.ndarray:
        """[F, 30] every OXTS record of the drive, in frame order."""
        files = sorted((self.path / "oxts" / "data").glob("*.txt"))
        return np.stack([read_oxts(f) for f in files])

    def image_stamps(self) -> np.ndarray:
        if self._image_stamps is None:
            self._image_stamps = read_timestamps(self.path / "image_02" / "timestamps.txt")
        return self._image_stamps

    def oxts_stamps(self) -> np.ndarray:
        return read_timestamps(self.path / "oxts" / "timestamps.txt")


def raw_root(root: str | Path) -> Path:
    """``ROOT/raw_data`` if it exists, else ``ROOT``."""
    root = Path(root)
    return root / "raw_data" if (root / "raw_data").is_dir() else root


# splits ----------------------------------------------------------------------------------------
@dataclass(frozen=True)
class SplitEntry:
    date: str
    drive: str
    frame: int
    offsets: tuple[float, float, float] | None = None

    @property
    def name(self) -> str:
        return f"{self.date}/{self.drive}/{self.frame:010d}.png"

    def line(self) -> str:
        if self.offsets is None:
            return self.name
        return self.name + " " + " ".join(f"{v:.6f}" for v in self.offsets)


def parse_split_line(line: str) -> SplitEntry:
    """``"<date>/<drive>/<frame>.png [a b c]"`` -> :class:`SplitEntry`."""
    parts = line.split()
    if len(parts) not in (1, 4):
        raise ValueError(f"split line must be a name optionally followed by 3 offsets: {line!r}")
    date, drive, fname = parts[0].split("/")
    offsets = None
    if len(parts) == 4:
        offsets = tuple(float(v) for v in parts[1:])
        if any(abs(v) > 1.0 for v in offsets):
            raise ValueError(f"split offsets must lie in [-1, 1]: {line!r}")
    return SplitEntry(date, drive, int(Path(fname).stem), offsets)


def split_path(root: str | Path, split: str) -> Path:
    return Path(root) / f"{split}_files.txt"


def read_split(root: str | Path, split: str) -> list[SplitEntry]:
    path = split_path(root, split)
    if not path.exists():
        raise FileNotFoundError(f"split file not found: {path}")
    return [parse_split_line(s) for s in path.read_text().splitlines() if s.strip()]


def write_split(root: str | Path, name: str, entries: Sequence[str | SplitEntry]) -> Path:
    """Write ``ROOT/<name>_files.txt``; entries are split lines or :class:`SplitEntry`."""
    lines = [e.line() if isinstance(e, SplitEntry) else parse_split_line(e).line() for e in entries]
    path = split_path(root, name)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text("\n".join(lines) + "\n")
    return path


def freeze_offsets(root: str | Path, split: str, seed: int, out_split: str | None = None) -> str:
    """Draw seeded offsets for the lines of a split that lack them and write them out.

    Lines that already carry offsets are kept. By default the result goes to a sibling split
    ``<split>_frozen`` (``ROOT/<split>_frozen_files.txt``); pass ``out_split=split`` to rewrite
    in place. Returns the name of the written split.
    """
    entries = read_split(root, split)
    drawn = sample_offsets(len(entries), seed)
    frozen = [e if e.offsets is not None else SplitEntry(e.date, e.drive, e.frame, tuple(map(float, o)))
              for e, o in zip(entries, drawn)]
    out_split = out_split or f"{split}_frozen"
    write_split(root, out_split, frozen)
    return out_split


# dataset -----------------------------------------------------------------------------------------
def read_ground_mask(path: Path, size_hw) -> torch.Tensor:
    """int8 [H, W] ground mask from a simulator occluder PNG (0 ground, 1 sky, 2 static, 3 moving):
    1 on the ground plane, 0 elsewhere, -1 everywhere when the file does not exist; nearest-resized."""
    H, W = int(size_hw[0]), int(size_hw[1])
    if not Path(path).exists():
        return torch.full((H, W), -1, dtype=torch.int8)
    m = cv2.imread(str(path), cv2.IMREAD_GRAYSCALE)
    if m is None:
        raise OSError(f"cannot read mask {path}")
    if m.shape != (H, W):
        m = cv2.resize(m, (W, H), interpolation=cv2.INTER_NEAREST)
    return torch.from_numpy((m == 0).astype(np.int8))



@lru_cache(maxsize=32)
def _cached_calib(date_dir: str) -> KittiCalib:
    return load_calib(date_dir)


class KittiCrossView(Dataset):
    """KITTI cross-view samples (contract in ``docs/CONTRACTS.md``), one camera named ``front``.

    Args:
        root: dataset root (see the module docstring).
        split: a split name (``ROOT/<split>_files.txt``) or a list of split lines.
        conf: overrides of :attr:`default_conf` (strict).
    """

    default_conf = structured(KittiConf)  # keys, types and defaults: pureacl.data.conf.KittiConf

    def __init__(self, root: str | Path, split: str | Sequence[str], conf: Mapping | None = None):
        self.conf = merge_strict(self.default_conf, conf or {})
        self.root = Path(root)
        self.raw = raw_root(root)
        self.ranges = OffsetRanges.from_conf(self.conf["offset_ranges"])
        if isinstance(split, str):
            self.entries = read_split(root, split)
        else:
            self.entries = [parse_split_line(s) for s in split]
        self._drives: dict[tuple[str, str], KittiDrive] = {}
        self._shifts: dict[str, tuple[float, float]] = {}

    def __len__(self) -> int:
        return len(self.entries)

    def drive(self, date: str, drive: str) -> KittiDrive:
        key = (date, drive)
        if key not in self._drives:
            self._drives[key] = KittiDrive(self.raw, date, drive)
        return self._drives[key]

    def offsets(self, idx: int) -> np.ndarray:
        """[3] offset fractions of sample ``idx``: frozen in the split, else drawn."""
        e = self.entries[idx]
        if e.offsets is not None:
            return np.asarray(e.offsets, dtype=np.float64)
        return sample_offsets(1, self.conf["seed"], idx)[0]

    def map_shift(self, drive: str) -> tuple[float, float]:
        """The map's misregistration (E, N) in metres for a drive (``ROOT/logs/<drive>/meta.json``)."""
        if drive not in self._shifts:
            path = self.root / "logs" / drive / "meta.json"
            meta = json.loads(path.read_text()) if path.is_file() else {}
            if "map_shift_m" not in meta:
                raise FileNotFoundError(
                    f"truth: map needs the map's misregistration in {path} (key map_shift_m); simulator worlds "
                    "record it (older ones: pureacl.sim.generate.backfill_map_shifts(ROOT)), real datasets do not")
            self._shifts[drive] = (float(meta["map_shift_m"][0]), float(meta["map_shift_m"][1]))
        return self._shifts[drive]

    def satmap_path(self, e: SplitEntry) -> Path:
        return self.root / "satmap" / e.date / e.drive / f"{e.frame:010d}.png"

    def _ground(self, e: SplitEntry, drv: KittiDrive) -> dict:
        calib = _cached_calib(str(self.raw / e.date))
        rgb = read_rgb_uint8(drv.image_path(e.frame))
        cam = Camera.from_K(calib.K, rgb.shape[1], rgb.shape[0], dtype=torch.float32)
        size = self.conf["image_size"]
        if size is not None:
            cam = cam.resize(int(size[0]), int(size[1]))
        image = rgb_to_tensor(rgb, size)
        T = calib.T_cam2body(self.conf["camera_height"])
        out = {"images": image[None], "cameras": cam[None], "T_cam2body": Pose3(T.R[None], T.t[None])}
        if self.conf["masks"]:
            out["ground_mask"] = read_ground_mask(self.root / "masks" / e.date / e.drive / f"{e.frame:010d}.png",
                                                  image.shape[-2:])[None]
        return out

    def _satellite(self, e: SplitEntry, lat: float, T_gt: Pose2, idx: int) -> dict:
        tile = read_rgb_uint8(self.satmap_path(e))
        mpp = mercator_mpp(lat, self.conf["sat_zoom"], self.conf["sat_scale"])
        t_gt = T_gt.t.double()
        tile_cam = OrthoCamera.centred(tile.shape[1], tile.shape[0], mpp, float(t_gt[0]), float(t_gt[1]),
                                       dtype=torch.float64)
        r = float(self.conf["patch_offset_m"])
        centre = (0.0, 0.0)
        if r > 0:     # a patch reused from an earlier prior: centred r metres away (direction per index)
            a = np.random.default_rng([int(self.conf["seed"] or 0), 77, idx]).uniform(-np.pi, np.pi)
            centre = (r * math.cos(a), r * math.sin(a))
        ranges = replace(self.ranges, lateral=self.ranges.max_radius + r, longitudinal=0.0) if r > 0 else self.ranges
        check_patch_fits(tile_cam, t_gt, self.conf["sat_size"], self.conf["sat_mpp"], ranges,
                         where=str(self.satmap_path(e)))
        sat_image, sat_camera = cut_patch(tile, tile_cam, self.conf["sat_size"], self.conf["sat_mpp"], centre)
        return {"sat_image": sat_image, "sat_camera": sat_camera}

    def __getitem__(self, idx: int) -> dict:
        e = self.entries[idx]
        drv = self.drive(e.date, e.drive)
        oxts = drv.oxts(e.frame)
        offsets = self.offsets(idx)
        origin, T_init, T_gt = local_frame(oxts[0], oxts[1], oxts[2], oxts[5], offsets, self.ranges)
        sample = self._ground(e, drv)
        if self.conf["require_satellite"]:
            sample.update(self._satellite(e, oxts[0], T_gt, idx))
        if self.conf["truth"] == "map":
            shift = torch.tensor([*self.map_shift(e.drive), 0.0], dtype=T_gt.data.dtype)
            T_gt, T_init = Pose2(T_gt.data + shift), Pose2(T_init.data + shift)
        stamps = drv.image_stamps()
        sample.update({
            "T_init": T_init.to(torch.float32),
            "T_gt": T_gt.to(torch.float32),
            "camera_names": ["front"],
            "meta": {"name": e.name, "drive": e.drive, "frame": e.frame,
                     "stamp": float(stamps[e.frame]) if e.frame < len(stamps) else math.nan,
                     "lat": origin.lat, "lon": origin.lon, "offsets": offsets.tolist()},
        })
        return sample


# writer ----------------------------------------------------------------------------------------
class KittiLayoutWriter:
    """Write one drive in the real KITTI cross-view layout (read back by :class:`KittiCrossView`).

    Frames must be added with contiguous indices 0..F-1. Satellite tiles, when given, must be
    north-up, centred on the frame's OXTS lat/lon, at ``mercator_mpp(lat, 18, 2)`` m/px. The
    reader must be configured with the same ``camera_height``.
    """

    def __init__(self, root: str | Path, date: str, drive: str, K, image_size: tuple[int, int],
                 T_cam2body: Pose3, camera_height: float = 1.65):
        if abs(float(-T_cam2body.t[..., 2]) - camera_height) > 1e-3:
            raise ValueError(f"T_cam2body puts the camera {float(-T_cam2body.t[..., 2]):.3f} m above the "
                             f"ground but camera_height is {camera_height}")
        self.root, self.date, self.drive = Path(root), date, drive
        self.K, self.image_size, self.T_cam2body = np.asarray(K, float), tuple(image_size), T_cam2body
        self.drive_dir = self.root / "raw_data" / date / drive
        self.stamps: dict[int, float] = {}

    def add_frame(self, index: int, image: np.ndarray, oxts, stamp: float,
                  sat_tile: np.ndarray | None = None) -> None:
        """Write frame ``index``: RGB uint8 [H,W,3] image, 30 OXTS values, Unix stamp, optional tile."""
        if (image.shape[1], image.shape[0]) != self.image_size:
            raise ValueError(f"image is {image.shape[1]}x{image.shape[0]}, writer expects {self.image_size}")
        write_rgb_uint8(self.drive_dir / "image_02" / "data" / f"{index:010d}.png", image)
        oxts_file = self.drive_dir / "oxts" / "data" / f"{index:010d}.txt"
        oxts_file.parent.mkdir(parents=True, exist_ok=True)
        oxts_file.write_text(format_oxts(oxts) + "\n")
        if sat_tile is not None:
            write_rgb_uint8(self.root / "satmap" / self.date / self.drive / f"{index:010d}.png", sat_tile)
        self.stamps[int(index)] = float(stamp)

    def close(self) -> None:
        """Write the timestamp files and the day's calibration files."""
        n = len(self.stamps)
        if sorted(self.stamps) != list(range(n)):
            raise ValueError(f"frames must be contiguous from 0, got {sorted(self.stamps)[:5]}...")
        text = "\n".join(format_timestamp(self.stamps[i]) for i in range(n)) + "\n"
        for sub in ("image_02", "oxts"):
            (self.drive_dir / sub).mkdir(parents=True, exist_ok=True)
            (self.drive_dir / sub / "timestamps.txt").write_text(text)
        (self.drive_dir / "oxts" / "dataformat.txt").write_text(
            "\n".join(f"{name}:" for name in OXTS_FIELDS) + "\n")
        write_calib(self.root / "raw_data" / self.date, self.date, self.K, self.image_size, self.T_cam2body)

    def __enter__(self) -> KittiLayoutWriter:
        return self

    def __exit__(self, exc_type, *_) -> None:
        if exc_type is None:
            self.close()
