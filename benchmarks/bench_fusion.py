"""Fusion update cost on a long synthetic drive: full iSAM2 vs the fixed-lag smoother.

Run: ``OMP_NUM_THREADS=1 .venv/bin/python -m benchmarks.bench_fusion [--frames 10000] [--lag 10]``.
Per call it times (a) the iSAM2 / fixed-lag ``update`` alone and (b) the whole engine call
(gating marginals included); memory is the process RSS sampled every 500 frames. It also times
a GPS prior as a built-in ``PoseTranslationPrior2D`` against an equivalent Python ``CustomFactor``.
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from functools import partial

import gtsam
import numpy as np

from fusion.backend import Backend
from fusion.drift import _events, _feed, drift_conf, simulate_visual
from fusion.drive import read_drive
from fusion.engine import FusionEngine
from fusion.synthetic import write_synthetic_drive


def _rss_mb() -> float:
    with open("/proc/self/statm") as f:
        pages = int(f.read().split()[1])
    return pages * 4096 / 2**20


class _Times:
    """Preallocated (wall, cpu) ms rows, so the benchmark's own bookkeeping does not grow the RSS."""

    def __init__(self, n: int):
        self.a, self.n = np.zeros((n, 2)), 0

    def add(self, wall: float, cpu: float) -> None:
        self.a[self.n] = wall, cpu
        self.n += 1

    def array(self) -> np.ndarray:
        return self.a[: self.n]


def _timed_backend(n: int):
    """Patch Backend.update to record its wall and thread-CPU time (ms)."""
    times = _Times(n)
    orig = Backend.update

    def update(self, *a, **k):
        t, c = time.perf_counter(), time.thread_time()
        orig(self, *a, **k)
        times.add((time.perf_counter() - t) * 1e3, (time.thread_time() - c) * 1e3)

    Backend.update = update
    return times, lambda: setattr(Backend, "update", orig)


def run_mode(drive, visual, conf: dict) -> dict:
    events = _events(drive, visual, 0.3)
    upd, restore = _timed_backend(len(events))
    calls, rss = _Times(len(events)), []
    eng = FusionEngine(conf, drive.origin)
    try:
        for ev in events:
            t, cpu = time.perf_counter(), time.thread_time()
            _feed(eng, ev[3], ev[4])
            if ev[3] != "odom":
                calls.add((time.perf_counter() - t) * 1e3, (time.thread_time() - cpu) * 1e3)
            eng.decisions()                 # drained, as the service does
            if ev[3] == "frame" and ev[2] % 500 == 0:
                rss.append(round(_rss_mb(), 1))
    finally:
        restore()
    u, c = upd.array(), calls.array()
    half = len(u) // 2
    pct = lambda a, q: round(float(np.percentile(a, q)), 3)  # noqa: E731
    return {"updates": len(u),
            "update_wall_ms": {"median": pct(u[:, 0], 50), "p99": pct(u[:, 0], 99), "max": pct(u[:, 0], 100)},
            "update_cpu_ms": {"median": pct(u[:, 1], 50), "p99": pct(u[:, 1], 99), "max": pct(u[:, 1], 100)},
            "update_wall_median_ms_first_last_half": [pct(u[:half, 0], 50), pct(u[half:, 0], 50)],
            "call_wall_ms": {"median": pct(c[:, 0], 50), "p99": pct(c[:, 0], 99)},
            "call_cpu_ms": {"median": pct(c[:, 1], 50), "p99": pct(c[:, 1], 99)},
            "rss_mb_every_500_frames": rss, "stats": {k: v for k, v in eng.stats().items() if "rejected" in k}}


def _gps_error(measured, this: gtsam.CustomFactor, values: gtsam.Values, H):
    p = values.atPose2(this.keys()[0])
    if H is not None:
        c, s = np.cos(p.theta()), np.sin(p.theta())
        H[0] = np.array([[c, -s, 0.0], [s, c, 0.0]])
    return np.array([p.x(), p.y()]) - measured


def custom_vs_builtin(n: int = 2000) -> dict:
    """Per-update cost of an iSAM2 chain with GPS as built-in vs CustomFactor (ms, median)."""
    out = {}
    for kind in ("builtin", "custom"):
        isam = gtsam.ISAM2()
        noise2, noise3 = gtsam.noiseModel.Isotropic.Sigma(2, 3.0), gtsam.noiseModel.Isotropic.Sigma(3, 0.1)
        times = []
        for i in range(n):
            g, v = gtsam.NonlinearFactorGraph(), gtsam.Values()
            v.insert(i, gtsam.Pose2(i * 1.0, 0.0, 0.0))
            if i == 0:
                g.add(gtsam.PriorFactorPose2(0, gtsam.Pose2(), noise3))
            else:
                g.add(gtsam.BetweenFactorPose2(i - 1, i, gtsam.Pose2(1.0, 0.0, 0.0), noise3))
            z = np.array([i * 1.0, 0.5])
            if kind == "builtin":
                g.add(gtsam.PoseTranslationPrior2D(i, z, noise2))
            else:
                g.add(gtsam.CustomFactor(noise2, [i], partial(_gps_error, z)))
            t = time.perf_counter()
            isam.update(g, v)
            times.append((time.perf_counter() - t) * 1e3)
        out[kind] = float(np.median(times))
    out["ratio"] = out["custom"] / out["builtin"]
    return out


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--frames", type=int, default=10000)
    ap.add_argument("--lag", type=float, default=10.0)
    ap.add_argument("--modes", default="fixed_lag,full")
    ap.add_argument("--relin-threshold", type=float, default=None)
    ap.add_argument("--relin-skip", type=int, default=None)
    ap.add_argument("--no-custom", action="store_true", help="skip the CustomFactor comparison")
    ap.add_argument("--no-trajectory", action="store_true", help="keep_trajectory=False (no per-frame history)")
    ap.add_argument("--json", default=None)
    a = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        drive = read_drive(write_synthetic_drive(tmp, conf={"duration_s": (a.frames - 1) / 10.0, "seed": 2}))
    visual = simulate_visual(drive, drift_conf["visual"])
    res = {"frames": len(drive.gt_stamp), "rate_hz": 10, "visual_per_frame": 1, "gps_hz": 5}
    for mode in a.modes.split(","):
        conf = {"mode": mode, "lag_s": a.lag, "record": False, "store_graph": mode == "full", "isam2": {},
                "keep_trajectory": not a.no_trajectory}
        if a.relin_threshold is not None:
            conf["isam2"]["relinearize_threshold"] = a.relin_threshold
        if a.relin_skip is not None:
            conf["isam2"]["relinearize_skip"] = a.relin_skip
        res[mode] = run_mode(drive, visual, conf)
        print(mode, json.dumps(res[mode]), flush=True)
    if not a.no_custom:
        res["gps_factor_custom_vs_builtin"] = custom_vs_builtin()
        print(json.dumps(res["gps_factor_custom_vs_builtin"]))
    if a.json:
        with open(a.json, "w") as f:
            json.dump(res, f, indent=1)


if __name__ == "__main__":
    main()
