"""Real-trajectory test cases in the drive-log format (docs/CONTRACTS.md "Drive logs"), numpy only.

``write_kitti_oxts_drive``: the 447 OXTS frames of the KITTI raw sample (drive 0009) are the ground
truth; odometry (speed-scale error, gyro bias, white noise) and GPS (white noise plus a Gauss-Markov
bias) are simulated from it. ``read_kitti_odometry``: KITTI odometry poses (ground truth or a SLAM
trajectory, camera frame) converted to the planar vehicle body frame.
"""

from __future__ import annotations

import json
from pathlib import Path

import gtsam
import numpy as np

from pureacl.geometry import GeoOrigin

from .synthetic import write_rows

__all__ = ["kitti_case_conf", "write_kitti_oxts_drive", "read_oxts_truth", "read_kitti_odometry",
           "camera_to_body_planar", "gauss_markov"]

kitti_case_conf: dict = {
    "odom_per_frame": 5,            # odometry readings per OXTS interval (~50 Hz)
    "odom_scale": 0.02, "gyro_bias_deg_s": 0.5, "sigma_v": 0.1, "sigma_w": 0.005,
    "gps_hz": 5.0, "gps_sigma": 3.0, "gps_bias_sigma": 1.5, "gps_bias_tau_s": 30.0,
    "seed": 0,
}


def read_oxts_truth(drive_dir: str | Path) -> tuple[np.ndarray, np.ndarray, GeoOrigin]:
    """(stamps [K] s, poses [K, 3] ENU x, y, yaw, origin at the first fix) of a KITTI raw drive's OXTS."""
    drive_dir = Path(drive_dir)
    files = sorted((drive_dir / "oxts" / "data").glob("*.txt"))
    ox = np.stack([np.loadtxt(f) for f in files])
    lines = [s for s in (drive_dir / "oxts" / "timestamps.txt").read_text().splitlines() if s.strip()]
    stamps = np.array([_seconds(s) for s in lines])
    origin = GeoOrigin(float(ox[0, 0]), float(ox[0, 1]), float(ox[0, 2]))
    enu = origin.to_enu(ox[:, 0], ox[:, 1], ox[:, 2])
    return stamps - stamps[0], np.stack([enu[:, 0], enu[:, 1], ox[:, 5]], -1), origin


def _seconds(text: str) -> float:
    """``2011-09-26 13:08:24.969505176`` -> seconds since midnight (only differences are used)."""
    hms = text.strip().split(" ")[1]
    h, m, s = hms.split(":")
    return int(h) * 3600 + int(m) * 60 + float(s)


def gauss_markov(n: int, dt: float, sigma: float, tau: float, rng: np.random.Generator, dim: int = 2
                 ) -> np.ndarray:
    """[n, dim] stationary first-order Gauss-Markov process (std ``sigma``, correlation time ``tau`` s)."""
    a = np.exp(-dt / tau)
    b = np.zeros((n, dim))
    b[0] = rng.normal(0, sigma, dim)
    for i in range(1, n):
        b[i] = a * b[i - 1] + rng.normal(0, sigma * np.sqrt(1 - a * a), dim)
    return b


def write_kitti_oxts_drive(sample_dir: str | Path, root: str | Path, conf: dict | None = None,
                           name: str = "kitti_0009_oxts") -> Path:
    """Write ``root/logs/<name>/`` from the KITTI raw sample's OXTS track (the truth) with simulated sensors.

    Odometry: between OXTS frames k, k+1 the truth twist ``Log(T_k^-1 T_k+1) / dt`` gives (v, w),
    reported ``odom_per_frame`` times per interval as ``v (1 + odom_scale) + n_v``, ``w + bias + n_w``.
    GPS at ``gps_hz``: the truth position (interpolated) + white ``gps_sigma`` + a Gauss-Markov bias
    (``gps_bias_sigma``, ``gps_bias_tau_s``), reported with ``gps_sigma``.
    """
    conf = {**kitti_case_conf, **(conf or {})}
    drive = next(Path(sample_dir).glob("*/*_sync"))
    t, pose, origin = read_oxts_truth(drive)
    rng = np.random.default_rng(conf["seed"])
    out = Path(root) / "logs" / name
    out.mkdir(parents=True, exist_ok=True)
    lat, lon, _ = origin.from_enu(pose[:, 0], pose[:, 1], 0.0)
    write_rows(out / "gt.csv", ["stamp", "frame", "x", "y", "yaw", "lat", "lon"],
           [[t[k], k, *pose[k], lat[k], lon[k]] for k in range(len(t))])
    bias = np.radians(conf["gyro_bias_deg_s"])
    rows = []
    for k in range(len(t) - 1):
        dt = t[k + 1] - t[k]
        xi = gtsam.Pose2.Logmap(gtsam.Pose2(*pose[k]).between(gtsam.Pose2(*pose[k + 1]))) / dt
        for j in range(conf["odom_per_frame"]):
            v = xi[0] * (1 + conf["odom_scale"]) + rng.normal(0, conf["sigma_v"])
            w = xi[2] + bias + rng.normal(0, conf["sigma_w"])
            rows.append([t[k] + j * dt / conf["odom_per_frame"], v, w, conf["sigma_v"] ** 2, conf["sigma_w"] ** 2])
    write_rows(out / "odom.csv", ["stamp", "v", "yaw_rate", "var_v", "var_yaw_rate"], rows)
    t_gps = np.arange(0.03, t[-1], 1.0 / conf["gps_hz"])
    b = gauss_markov(len(t_gps), 1.0 / conf["gps_hz"], conf["gps_bias_sigma"], conf["gps_bias_tau_s"], rng)
    e = np.interp(t_gps, t, pose[:, 0]) + b[:, 0] + rng.normal(0, conf["gps_sigma"], len(t_gps))
    n = np.interp(t_gps, t, pose[:, 1]) + b[:, 1] + rng.normal(0, conf["gps_sigma"], len(t_gps))
    glat, glon, galt = origin.from_enu(e, n, 0.0)
    s2 = conf["gps_sigma"] ** 2
    write_rows(out / "gps.csv", ["stamp", "lat", "lon", "alt", "cov_ee", "cov_en", "cov_nn"],
           [[ti, la, lo, al, s2, 0.0, s2] for ti, la, lo, al in zip(t_gps, glat, glon, galt)])
    meta = {"origin": origin.to_dict(), "rate_hz": 10.0, "epoch": 0.0, "case": conf, "source": str(drive.name),
            "rig": "none", "cameras": [], "tiles": None,
            "noise": {"gps": {"rate_hz": conf["gps_hz"], "white_sigma_m": conf["gps_sigma"],
                              "bias_sigma_m": conf["gps_bias_sigma"], "bias_tau_s": conf["gps_bias_tau_s"],
                              "report_sigma_m": conf["gps_sigma"]}}}
    (out / "meta.json").write_text(json.dumps(meta, indent=1))
    return out


def camera_to_body_planar(T_cam2world: np.ndarray) -> np.ndarray:
    """KITTI camera poses [N, 3, 4] (x right, y down, z forward; world = the first camera) -> planar
    body poses [N, 3] (x forward, y left, yaw CCW) in a world whose x is the first camera's forward axis.

    The body pose is ``T_body2w = C T_cam2world C^-1`` with the fixed axis change ``C`` (body x = camera z,
    body y = -camera x, body z = -camera y), then projected to the plane: position (x, y) and the yaw of
    the body x axis.
    """
    C = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])
    R = np.einsum("ij,njk,lk->nil", C, T_cam2world[:, :, :3], C)
    p = np.einsum("ij,nj->ni", C, T_cam2world[:, :, 3])
    return np.stack([p[:, 0], p[:, 1], np.arctan2(R[:, 1, 0], R[:, 0, 0])], -1)


def read_kitti_odometry(path: str | Path) -> np.ndarray:
    """A KITTI odometry pose file (one 3x4 row-major ``T_cam0_to_world`` per line) -> planar body poses [N, 3]."""
    a = np.loadtxt(path, ndmin=2).reshape(-1, 3, 4)
    return camera_to_body_planar(a)
