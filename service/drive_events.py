"""A drive log (docs/CONTRACTS.md "Drive logs") as one time-ordered event stream (replay, offline reference).

Drives are found with :func:`fusion.drive.find_drive`.
"""

from __future__ import annotations

import csv
import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

ORDER = {"odom": 0, "gps": 1, "frame": 2}  # at equal stamps: odometry, then GPS, then images


@dataclass
class Event:
    stamp: float
    kind: str  # odom | gps | frame
    data: dict  # csv row (floats) or {"frame": int, "images": {cam: Path}}


def _rows(path: Path) -> list[dict]:
    if not path.exists():
        return []
    with open(path) as f:
        return list(csv.DictReader(f))


def _root_of(drive_dir: Path) -> Path:
    return drive_dir.parent.parent if drive_dir.parent.name == "logs" else drive_dir


def load_meta(drive_dir: Path) -> dict:
    return json.loads((drive_dir / "meta.json").read_text())


def events(drive_dir: Path, max_frames: int | None = None) -> list[Event]:
    """All odometry, GPS and frame events of a drive sorted by (stamp, kind order)."""
    root = _root_of(drive_dir)
    out: list[Event] = []
    frames = _rows(drive_dir / "frames.csv")
    if max_frames is not None:
        frames = frames[:max_frames]
    last = float(frames[-1]["stamp"]) if frames else np.inf
    for row in frames:
        cams = {k: _image_path(root, drive_dir, v) for k, v in row.items() if k not in ("stamp", "frame")}
        out.append(Event(float(row["stamp"]), "frame", {"frame": int(row["frame"]), "images": cams}))
    for kind, name in (("odom", "odom.csv"), ("gps", "gps.csv")):
        for row in _rows(drive_dir / name):
            rec = {k: float(v) for k, v in row.items()}
            if rec["stamp"] <= last:
                out.append(Event(rec["stamp"], kind, rec))
    out.sort(key=lambda e: (e.stamp, ORDER[e.kind]))
    return out


def _image_path(root: Path, drive_dir: Path, rel: str) -> Path:
    p = root / rel
    return p if p.exists() else drive_dir / rel


def ground_truth(drive_dir: Path) -> tuple[np.ndarray, np.ndarray]:
    """gt.csv -> stamps [K], (x, y, yaw) [K, 3]."""
    rows = _rows(drive_dir / "gt.csv")
    return (np.array([float(r["stamp"]) for r in rows]),
            np.array([[float(r["x"]), float(r["y"]), float(r["yaw"])] for r in rows]).reshape(-1, 3))
