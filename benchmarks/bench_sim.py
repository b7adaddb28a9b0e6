"""Simulator speed: town generation, satellite, and ground rendering frames/s at default and full size.

``.venv/bin/python -m benchmarks.bench_sim [--write]``; ``--write`` replaces the "## Simulator"
section of docs/BENCHMARKS.md with the results.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import re
import time
from pathlib import Path

import numpy as np
import torch

from benchmarks.docs import replace_section
from pureacl.sim.defaults import DEFAULT_CONF
from pureacl.sim.generate import TownAssets, drive_motion, plan_drives
from pureacl.sim.raycast import GroundRenderer
from pureacl.sim.rigs import make_rig
from pureacl.sim.traffic import make_traffic

DOC = Path(__file__).resolve().parents[1] / "docs" / "BENCHMARKS.md"


def timed(fn) -> tuple[float, object]:
    t0 = time.perf_counter()
    out = fn()
    return time.perf_counter() - t0, out


def bench_render(assets: TownAssets, rig_kind: str, size, frames: int) -> tuple[float, float]:
    """Frames/s of rendering ``frames`` consecutive frames of a drive (with traffic), and rays/s."""
    conf = DEFAULT_CONF
    spec = next(s for s in plan_drives(conf) if s.town == assets.id)
    traj = drive_motion(conf, assets, spec)
    scene = assets.scene(spec.season, spec.time_seed, 0.6)
    traffic = make_traffic(assets.town, traj, spec.time_seed, 30, 50, conf["drive"])
    rig = make_rig(rig_kind, size)
    r = GroundRenderer(rig.cameras, rig.T_cam2body)
    t = np.arange(frames) * 0.1
    st = traj.at(t)
    r.render(scene, traffic.at(0.0), (st["x"][0], st["y"][0], st["yaw"][0]))  # warm-up
    t0 = time.perf_counter()
    for i in range(frames):
        r.render(scene, traffic.at(float(t[i])), (st["x"][i], st["y"][i], st["yaw"][i]))
    dt = (time.perf_counter() - t0) / frames
    n_rays = sum(int(c.size[0]) * int(c.size[1]) for c in rig.cameras)
    return 1.0 / dt, n_rays / dt


def dataset_times() -> list[str]:
    """Generation times of the default datasets, read from their nohup logs (``data/sim_*.log``)."""
    out = []
    for name, cmd in (("sim_front", "--config sim_default"), ("sim_surround", "--config sim_surround")):
        log = DOC.parents[1] / "data" / f"{name}.log"
        ready = DOC.parents[1] / "data" / name / "DATA_READY"
        if not (log.exists() and ready.exists()):
            continue
        m = re.search(r"wrote \S+ in ([0-9.]+) s", log.read_text())
        info = json.loads(ready.read_text())
        if m:
            out.append(f"| dataset `pureacl sim {cmd} --out data/{name}` ({info['drives']} drives, "
                       f"{info['frames']} frames) | {float(m.group(1)) / 60:.1f} min |")
    return out


def write_section(text: str) -> None:
    replace_section("## Simulator\n", text, DOC)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=40)
    ap.add_argument("--write", action="store_true")
    args = ap.parse_args()
    torch.set_num_threads(1)
    load = os.getloadavg()[0]
    t_town, assets = timed(lambda: TownAssets(DEFAULT_CONF, 0))
    t_sat, _ = timed(assets.satellite)
    rows = [("town generation (400 m, 0.1 m/px raster, objects)", f"{t_town:.1f} s"),
            ("satellite (top render, degrade, JPEG; incl. one season albedo)", f"{t_sat:.1f} s")]
    cases = [("front", None, args.frames), ("front", "full", max(3, args.frames // 10)),
             ("surround", None, args.frames), ("surround", "full", 2)]
    for kind, size, n in cases:
        rig = make_rig(kind)
        sz = rig.full_size if size == "full" else None
        fps, rays = bench_render(assets, kind, sz, n)
        w, h = sz or (int(rig.cameras[0].size[0]), int(rig.cameras[0].size[1]))
        rows.append((f"render {kind} {len(rig.names)} x {w}x{h}", f"{fps:.2f} frames/s ({rays / 1e6:.2f} Mrays/s)"))
    lines = ["## Simulator (`benchmarks/bench_sim.py`)", "",
             f"`.venv/bin/python -m benchmarks.bench_sim --write` on {platform.machine()}, {os.cpu_count()} cores, "
             f"one thread, load average {load:.1f} at the start (other engineers' jobs share the 2 cores; "
             "treat as lower bounds of speed). Rendering includes per-frame traffic (30 cars, 50 pedestrians).",
             "", "| what | result |", "| --- | --- |"] + [f"| {a} | {b} |" for a, b in rows] + dataset_times() + [""]
    text = "\n".join(lines) + "\n"
    print(text)
    if args.write:
        write_section(text)


if __name__ == "__main__":
    main()
