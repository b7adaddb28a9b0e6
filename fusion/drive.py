"""Reader of the drive logs of docs/CONTRACTS.md (``ROOT/logs/<drive>/``: meta.json, gt.csv, gps.csv, odom.csv)."""

from __future__ import annotations

import csv
import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from pureacl.geometry import GeoOrigin

__all__ = ["Drive", "read_drive", "find_drive"]


@dataclass
class Drive:
    """One drive's logs as float64 arrays (stamps in seconds, ENU metres of ``origin``)."""

    name: str
    path: Path
    origin: GeoOrigin
    meta: dict
    gt_stamp: np.ndarray      # [K]
    gt_frame: np.ndarray      # [K] int
    gt_pose: np.ndarray       # [K, 3] x, y, yaw
    gps: np.ndarray           # [M, 6] stamp, lat, lon, cov_ee, cov_en, cov_nn
    odom: np.ndarray          # [L, 5] stamp, v, yaw_rate, var_v, var_yaw_rate

    def path_length(self) -> np.ndarray:
        """[K] distance travelled along the ground truth, metres."""
        d = np.linalg.norm(np.diff(self.gt_pose[:, :2], axis=0), axis=1)
        return np.concatenate([[0.0], np.cumsum(d)])


def _read_csv(path: Path, columns: list[str]) -> np.ndarray:
    with open(path, newline="") as f:
        rows = list(csv.DictReader(f))
    missing = [c for c in columns if rows and c not in rows[0]]
    if missing:
        raise ValueError(f"{path}: missing columns {missing}")
    return np.array([[float(r[c]) for c in columns] for r in rows], float).reshape(-1, len(columns))


def read_drive(path: str | Path) -> Drive:
    """Read one drive folder."""
    path = Path(path)
    meta = json.loads((path / "meta.json").read_text())
    o = meta["origin"]
    gt = _read_csv(path / "gt.csv", ["stamp", "frame", "x", "y", "yaw"])
    gps = _read_csv(path / "gps.csv", ["stamp", "lat", "lon", "cov_ee", "cov_en", "cov_nn"])
    odom = _read_csv(path / "odom.csv", ["stamp", "v", "yaw_rate", "var_v", "var_yaw_rate"])
    return Drive(path.name, path, GeoOrigin(float(o["lat"]), float(o["lon"]), float(o.get("alt", 0.0))), meta,
                 gt[:, 0], gt[:, 1].astype(int), gt[:, 2:5], gps, odom)


def find_drive(dataset: str | Path, name: str | None = None) -> Path:
    """The folder of one drive log (the folder holding its ``meta.json``).

    ``dataset`` may be that folder, a ``logs`` folder or a dataset root holding ``logs/``; ``name`` picks a
    drive by folder name (default: the first in name order). The one lookup for fusion, the service, the
    demo and the benchmarks.
    """
    root = Path(dataset)
    if (root / "meta.json").exists():
        return root
    logs = root / "logs" if (root / "logs").is_dir() else root
    drives = sorted(p for p in logs.iterdir() if (p / "meta.json").exists()) if logs.is_dir() else []
    if name is not None:
        drives = [p for p in drives if p.name == name]
    if not drives:
        raise FileNotFoundError(f"no drive log{' ' + repr(name) if name else ''} (a folder with meta.json) under "
                                f"{logs}")
    return drives[0]
