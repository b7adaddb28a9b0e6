"""A small synthetic drive in the drive-log format of docs/CONTRACTS.md (tests and benchmarks).

Not the simulator: no images, only the trajectory and its sensors. Ground truth is an exact
unicycle integrated at the odometry rate; odometry has a speed-scale error and a gyro bias
(drift), GPS has white noise plus a slowly varying (Gauss-Markov) bias.
"""

from __future__ import annotations

import csv
import json
from pathlib import Path

import numpy as np

from pureacl.geometry import GeoOrigin

__all__ = ["synth_conf", "write_synthetic_drive"]

synth_conf: dict = {
    "duration_s": 200.0, "rate_hz": 10.0, "odom_hz": 50.0, "gps_hz": 5.0, "gps_offset_s": 0.03,
    "speed": 10.0, "speed_amp": 2.0, "turn_amp": 0.12, "turn_period_s": 40.0,
    "odom_scale": 0.015, "gyro_bias": 0.0005, "sigma_v": 0.1, "sigma_w": 0.005,
    "gps_sigma": 3.0, "gps_bias_sigma": 2.0, "gps_bias_tau_s": 60.0,
    "origin": [48.137, 11.575, 520.0], "epoch": 1000.0, "seed": 0,
}


def _truth(conf: dict) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Stamps [L], speed [L], yaw rate [L] at the odometry rate and poses [L, 3] at those stamps."""
    dt = 1.0 / conf["odom_hz"]
    t = np.arange(0.0, conf["duration_s"] + 1e-9, dt)
    v = conf["speed"] + conf["speed_amp"] * np.sin(2 * np.pi * t / 53.0)
    w = conf["turn_amp"] * (np.sin(2 * np.pi * t / conf["turn_period_s"]) + 0.5 * np.sin(2 * np.pi * t / 17.0))
    pose = np.zeros((len(t), 3))
    pose[0] = [0.0, 0.0, 0.3]
    for i in range(1, len(t)):
        x, y, th = pose[i - 1]
        vv, ww = v[i - 1], w[i - 1]
        th1 = th + ww * dt
        if abs(ww) > 1e-9:
            x += vv / ww * (np.sin(th1) - np.sin(th))
            y += -vv / ww * (np.cos(th1) - np.cos(th))
        else:
            x, y = x + vv * dt * np.cos(th), y + vv * dt * np.sin(th)
        pose[i] = [x, y, th1]
    return t, v, w, pose


def _gps_bias(n: int, dt: float, conf: dict, rng: np.random.Generator) -> np.ndarray:
    a = np.exp(-dt / conf["gps_bias_tau_s"])
    b = np.zeros((n, 2))
    b[0] = rng.normal(0, conf["gps_bias_sigma"], 2)
    for i in range(1, n):
        b[i] = a * b[i - 1] + rng.normal(0, conf["gps_bias_sigma"] * np.sqrt(1 - a * a), 2)
    return b


def write_synthetic_drive(root: str | Path, name: str = "synth_0000", conf: dict | None = None) -> Path:
    """Write ``root/logs/<name>/{meta.json,gt.csv,gps.csv,odom.csv}``; returns the drive folder."""
    conf = {**synth_conf, **(conf or {})}
    rng = np.random.default_rng(conf["seed"])
    origin = GeoOrigin(*conf["origin"])
    out = Path(root) / "logs" / name
    out.mkdir(parents=True, exist_ok=True)
    t, v, w, pose = _truth(conf)
    ep = conf["epoch"]
    step = int(round(conf["odom_hz"] / conf["rate_hz"]))
    frames = np.arange(0, len(t), step)
    lat, lon, _ = origin.from_enu(pose[frames, 0], pose[frames, 1], 0.0)
    wrap = (pose[:, 2] + np.pi) % (2 * np.pi) - np.pi
    write_rows(out / "gt.csv", ["stamp", "frame", "x", "y", "yaw", "lat", "lon"],
           [[ep + t[i], k, pose[i, 0], pose[i, 1], wrap[i], la, lo]
            for k, (i, la, lo) in enumerate(zip(frames, lat, lon))])
    v_m = v * (1 + conf["odom_scale"]) + rng.normal(0, conf["sigma_v"], len(t))
    w_m = w + conf["gyro_bias"] + rng.normal(0, conf["sigma_w"], len(t))
    write_rows(out / "odom.csv", ["stamp", "v", "yaw_rate", "var_v", "var_yaw_rate"],
           [[ep + t[i], v_m[i], w_m[i], conf["sigma_v"] ** 2, conf["sigma_w"] ** 2] for i in range(len(t))])
    _write_gps(out, t, pose, origin, conf, rng)
    meta = {"origin": origin.to_dict(), "rate_hz": conf["rate_hz"], "epoch": ep, "noise": conf,
            "rig": "synthetic", "cameras": [], "tiles": None}
    (out / "meta.json").write_text(json.dumps(meta, indent=1))
    return out


def _write_gps(out: Path, t, pose, origin: GeoOrigin, conf: dict, rng) -> None:
    t_gps = np.arange(conf["gps_offset_s"], t[-1], 1.0 / conf["gps_hz"])
    x = np.interp(t_gps, t, pose[:, 0])
    y = np.interp(t_gps, t, pose[:, 1])
    bias = _gps_bias(len(t_gps), 1.0 / conf["gps_hz"], conf, rng)
    e = x + bias[:, 0] + rng.normal(0, conf["gps_sigma"], len(t_gps))
    n = y + bias[:, 1] + rng.normal(0, conf["gps_sigma"], len(t_gps))
    lat, lon, alt = origin.from_enu(e, n, 0.0)
    s2 = conf["gps_sigma"] ** 2
    write_rows(out / "gps.csv", ["stamp", "lat", "lon", "alt", "cov_ee", "cov_en", "cov_nn"],
           [[conf["epoch"] + ti, la, lo, al, s2, 0.0, s2] for ti, la, lo, al in zip(t_gps, lat, lon, alt)])


def write_rows(path: Path, header: list[str], rows) -> None:
    """A drive CSV: the header, then the rows (floats with 10 decimals)."""
    with open(path, "w", newline="") as f:
        wr = csv.writer(f)
        wr.writerow(header)
        for r in rows:
            wr.writerow([f"{x:.10f}" if isinstance(x, float) else x for x in r])


def main(argv: list[str] | None = None) -> int:
    """``python -m fusion.synthetic ROOT [--name N] [--duration S] [--seed K]``: write one drive."""
    import argparse

    ap = argparse.ArgumentParser(prog="python -m fusion.synthetic", description=main.__doc__)
    ap.add_argument("root")
    ap.add_argument("--name", default="synth_0000")
    ap.add_argument("--duration", type=float, default=synth_conf["duration_s"])
    ap.add_argument("--seed", type=int, default=synth_conf["seed"])
    a = ap.parse_args(argv)
    print(write_synthetic_drive(a.root, a.name, {"duration_s": a.duration, "seed": a.seed}))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
