"""Test doubles for the service's plumbing: small drive logs with camera frames, and an oracle localizer.

:func:`write_test_drive` builds on ``fusion.synthetic.write_synthetic_drive`` (trajectory, GPS,
odometry) and adds ``frames.csv`` with small procedural images plus the rig in ``meta.json``.
:class:`OracleLocalizer` answers with the ground truth of ``gt.csv`` plus deterministic noise
(seeded by the stamp, so online and offline runs agree), optionally after a delay that stands in
for model inference. The service never imports this module: a caller injects
:func:`localizer_factory` (``pureacl serve``, the tests, the benchmarks), which builds the oracle for
``localizer.kind: oracle`` and the service's PureACL localizer otherwise.
"""

from __future__ import annotations

import csv
import json
import time
from pathlib import Path

import cv2
import numpy as np

from fusion.synthetic import write_synthetic_drive
from pureacl.errors import ConfigError
from pureacl.geometry import camera_extrinsics
from service.drive_events import ground_truth
from service.factories import default_localizer_factory
from service.localizer import Localizer, VisualEstimate
from service.vehicles import VehicleSetup


def _cameras_meta(names: tuple[str, ...], size: tuple[int, int]) -> dict:
    """The simulator's meta.json ``cameras`` layout for a small pinhole rig (90 deg field of view)."""
    w, h = size
    f = 0.5 * w
    yaws = {"front": 0.0, "FL": 0.0, "RR": 180.0, "SL": -90.0, "SR": 90.0}
    return {"names": list(names), "size": [w, h],
            "intrinsics": [[w, h, f, f, (w - 1) / 2, (h - 1) / 2] for _ in names],
            "extrinsics": [camera_extrinsics(yaws.get(n, 0.0), 1.65).matrix().double().tolist() for n in names]}


def write_test_drive(root: str | Path, n_frames: int = 60, cameras: tuple[str, ...] = ("front",),
                     size: tuple[int, int] = (64, 48), name: str = "synth_0000", seed: int = 0,
                     rate_hz: float = 10.0) -> Path:
    """A drive log with ``n_frames`` frames per camera; returns the drive folder."""
    drive = write_synthetic_drive(root, name, {"duration_s": (n_frames - 1) / rate_hz, "rate_hz": rate_hz,
                                               "seed": seed})
    stamps, _ = ground_truth(drive)
    rng = np.random.default_rng(seed)
    rows = []
    for k, stamp in enumerate(stamps[:n_frames]):
        row = [f"{stamp:.10f}", k]
        for cam in cameras:
            rel = Path("logs") / name / "images" / cam / f"{k:06d}.png"
            (Path(root) / rel).parent.mkdir(parents=True, exist_ok=True)
            img = (rng.random((size[1] // 4, size[0] // 4, 3)) * 255).astype(np.uint8)
            cv2.imwrite(str(Path(root) / rel), cv2.resize(img, size, interpolation=cv2.INTER_NEAREST))
            row.append(str(rel))
        rows.append(row)
    with open(drive / "frames.csv", "w", newline="") as f:
        wr = csv.writer(f)
        wr.writerow(["stamp", "frame", *cameras])
        wr.writerows(rows)
    meta = json.loads((drive / "meta.json").read_text())
    meta["cameras"] = _cameras_meta(cameras, size)
    meta["rig"] = "front" if len(cameras) == 1 else "surround"
    (drive / "meta.json").write_text(json.dumps(meta, indent=1))
    return drive


class OracleLocalizer:
    """Ground truth (interpolated at the stamp) + seeded Gaussian noise; ``delay_s`` simulates inference."""

    def __init__(self, drive_dir: str | Path, sigma_xy: float = 0.3, sigma_yaw: float = 0.005,
                 delay_s: float = 0.0, seed: int = 0):
        self.stamps, self.poses = ground_truth(Path(drive_dir))
        self.sigma_xy, self.sigma_yaw, self.delay_s, self.seed = sigma_xy, sigma_yaw, delay_s, seed
        self.calls = 0

    def localize(self, images: dict[str, np.ndarray], T_init: np.ndarray, stamp: float,
                 prior_cov: np.ndarray | None = None) -> VisualEstimate:
        if self.delay_s > 0:
            time.sleep(self.delay_s)  # stands in for model inference time
        self.calls += 1
        i = int(np.clip(np.searchsorted(self.stamps, stamp), 0, len(self.stamps) - 1))
        rng = np.random.default_rng([self.seed, int(round(stamp * 1e3))])
        noise = rng.normal(0, 1, 3) * [self.sigma_xy, self.sigma_xy, self.sigma_yaw]
        pose = self.poses[i] + noise
        cov = np.diag([self.sigma_xy ** 2, self.sigma_xy ** 2, self.sigma_yaw ** 2])
        return VisualEstimate(pose, cov, True, {"cost": 0.0, "num_points": 256.0, "iterations": 1.0})


def localizer_factory(name: str, setup: VehicleSetup, conf: dict) -> Localizer:
    """The service's localizer factory plus the oracle: ``localizer.kind: oracle`` answers with the ground truth
    of the vehicle's calibration drive (``localizer.oracle``: sigma_xy, sigma_yaw, delay_s), any other kind is
    the service's own (:func:`service.factories.default_localizer_factory`)."""
    if conf["localizer"]["kind"] != "oracle":
        return default_localizer_factory(name, setup, conf)
    if setup.drive_dir is None:
        raise ConfigError(f"vehicles.{name}.calibration: localizer.kind oracle needs a drive's meta.json")
    return OracleLocalizer(setup.drive_dir, **conf["localizer"]["oracle"])
