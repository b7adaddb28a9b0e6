"""PureACL inside the service against the same model outside it, and image-in -> fused-pose-out latency.

Run: ``.venv/bin/python -m benchmarks.bench_service_path --threads 1 --frames 40 --rounds 3 [--write]``
(``--threads`` sets ``OMP_NUM_THREADS`` and ``localizer.threads`` of the service and the reference alike).

One run measures, in alternating rounds so that both see the same machine load:

- reference: ``FrameLocalizer.localize`` in this process on the drive's frames (decoded as the service
  decodes them), its satellite patch already cut: the benchmark's whole-frame figure;
- the patch cut alone (``SatellitePatches`` miss: the cost the service adds per frame);
- the service: ``pureacl serve`` as a child process on a loopback zenoh router, the drive replayed in
  lockstep; PureACL compute = ``pose_fused.timing_ms.localize`` (patch cut + model) and latency = image
  published -> its fused pose received, for the frames that ran PureACL.

Targets (issue #16): service compute within 15 % of the reference, latency median <= reference + 20 ms.
``--write`` replaces the "## Service path" section of docs/BENCHMARKS.md.
"""

from __future__ import annotations

import argparse
import os
import platform
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import yaml
import zenoh

from benchmarks.docs import replace_section
from pureacl.paths import data_dir
from service.config import load_service_config
from service.drive import events, find_drive
from service.echo import PoseCollector, query_json
from service.offline import camera_images
from service.protocol import Limits
from service.replay import replay_drive
from service.zconf import client_conf, make_zenoh_config

HEADING = "## Service path (`benchmarks/bench_service_path.py`)"


def _port() -> int:
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _drive() -> Path:
    return find_drive(data_dir() / "sim_front")


def reference(conf: dict, drive: Path, inits: dict[float, list[float]], threads: int
              ) -> tuple[list[float], list[float]]:
    """(whole-frame ms with the patch cut beforehand, patch-cut ms) on the frames the service localized,
    from the very priors it used (``pose_visual.init``): the same inputs, the same LM iterations."""
    import torch

    from service.server import build_map_localizer
    from service.vehicles import load_vehicle_setup

    torch.set_num_threads(threads)
    setup = load_vehicle_setup(conf["vehicles"]["car1"], conf)
    loc = build_map_localizer(setup, conf)
    evs = [e for e in events(drive) if e.kind == "frame" and e.stamp in inits]
    lim = Limits(conf["limits"]["max_payload_bytes"], conf["limits"]["max_image_side"])
    whole, cut = [], []
    for e in evs:
        ims = camera_images(e, lim)
        T = np.asarray(inits[e.stamp], float)
        t0 = time.perf_counter()
        loc.frame.patches.patch(float(T[0]), float(T[1]))  # a miss: the cut the service makes per frame
        cut.append(1e3 * (time.perf_counter() - t0))
        t0 = time.perf_counter()
        loc.localize(ims, T, e.stamp)  # the patch is cached now: the model's whole frame
        whole.append(1e3 * (time.perf_counter() - t0))
    return whole[1:], cut[1:]  # the first frame warms up


def service_round(drive: Path, frames: int, threads: int, tmp: Path
                  ) -> tuple[list[float], list[float], dict[float, list[float]]]:
    """(PureACL ms in the service, latency ms image-in -> fused-out, PureACL's prior by stamp) for one
    lockstep replay."""
    port = _port()
    ep = f"tcp/127.0.0.1:{port}"
    router = zenoh.open(make_zenoh_config(client_conf(listen=[ep], mode="router", multicast_scouting=False)))
    session = zenoh.open(make_zenoh_config(client_conf([ep], mode="client", multicast_scouting=False)))
    cfg = tmp / f"svc_{port}.yaml"
    cfg.write_text(yaml.safe_dump({
        "zenoh": client_conf([ep], mode="peer", multicast_scouting=False),
        "vehicles": {"car1": {"calibration": str(drive / "meta.json")}},
        "localizer": {"threads": threads}, "journal": {"path": ":memory:"}, "sync": {"odom_wait_s": 0.0}}))
    env = {**os.environ, "OMP_NUM_THREADS": str(threads)}
    proc = subprocess.Popen([sys.executable, "-m", "pureacl.cli", "serve", "--config", str(cfg), "--log-level",
                             "ERROR"], env=env)
    try:
        deadline = time.monotonic() + 120
        while query_json(session, "pureacl/v1/car1/status", "status", timeout=1.0) is None:
            if time.monotonic() > deadline or proc.poll() is not None:
                raise RuntimeError("service did not come up")
        with PoseCollector(session, vehicle="car1") as col, \
                PoseCollector(session, vehicle="car1", stream="pose/visual") as vis:
            st = replay_drive(drive, rate=0, session=session, lockstep=True, max_frames=frames, lockstep_timeout=300)
            col.wait(1, 10)
        inits = {v["stamp"]: v["init"] for v in vis.poses}
        ran = [p for p in col.poses if p.get("timing_ms", {}).get("localize", 0) > 0 and p["stamp"] in st.publish_times]
        comp = [p["timing_ms"]["localize"] for p in ran]
        lat = [1e3 * (p["_received"] - st.publish_times[p["stamp"]]) for p in ran]
    finally:
        proc.terminate()
        proc.wait(30)
        session.close()
        router.close()
    return comp[1:], lat[1:], inits


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--frames", type=int, default=40)
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--write", action="store_true")
    args = ap.parse_args(argv)
    drive = _drive()
    conf = load_service_config(update={"vehicles": {"car1": {"calibration": str(drive / "meta.json")}},
                                       "localizer": {"threads": args.threads}})
    load0 = os.getloadavg()[0]
    ref, cut, comp, lat = [], [], [], []
    with tempfile.TemporaryDirectory() as tmp:
        for r in range(args.rounds):
            s, lt, inits = service_round(drive, args.frames, args.threads, Path(tmp))
            w, c = reference(conf, drive, inits, args.threads)
            ref += w
            cut += c
            comp += s
            lat += lt
            print(f"round {r}: reference {statistics.median(w):.1f} ms, cut {statistics.median(c):.1f} ms, "
                  f"service PureACL {statistics.median(s):.1f} ms, latency {statistics.median(lt):.1f} ms "
                  f"(n={len(s)})", flush=True)
    res = {"ref": statistics.median(ref), "cut": statistics.median(cut), "comp": statistics.median(comp),
           "lat": statistics.median(lat), "lat_p95": float(np.percentile(lat, 95)), "n": len(comp),
           "load0": load0, "load1": os.getloadavg()[0]}
    res["ratio"] = res["comp"] / res["ref"]
    print(res)
    if args.write:
        _write(res, args)
    return 0


def _write(res: dict, args) -> None:
    ok1 = "met" if res["ratio"] <= 1.15 else "missed"
    ok2 = "met" if res["lat"] <= res["ref"] + 20 else "missed"
    text = f"""{HEADING}

`OMP_NUM_THREADS={args.threads} .venv/bin/python -m benchmarks.bench_service_path --threads {args.threads} --frames \
{args.frames} --rounds {args.rounds} --write`, {time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())}, \
{platform.machine()}, {os.cpu_count()} cores shared with other jobs (load average {res['load0']:.1f} at the start, \
{res['load1']:.1f} at the end: the absolute figures are upper bounds; the reference and the service alternate round by \
round, on the same frames from the same priors, so the ratio
compares like with like). Simulator drive `{_drive().name}` (1 camera, 320x96 px, 256 px patch at 0.32 m/px),
{res['n']} frames that ran PureACL; {args.threads} torch thread(s) in both.

| figure | median (ms) | target | |
| --- | --- | --- | --- |
| reference: `FrameLocalizer.localize`, patch already cut (the whole-frame figure) | {res['ref']:.1f} | | |
| patch cut alone (`XyzSource`, a cache miss) | {res['cut']:.1f} | | |
| PureACL compute in the service (`timing_ms.localize`: cut + model) | {res['comp']:.1f} | <= {1.15 * res['ref']:.1f} \
(reference + 15 %) | {ok1} ({100 * (res['ratio'] - 1):+.0f} %) |
| image published -> fused pose received (p95 {res['lat_p95']:.1f}) | {res['lat']:.1f} | <= {res['ref'] + 20:.1f} \
(reference + 20 ms) | {ok2} |
"""
    replace_section("## Service path ", text)


if __name__ == "__main__":
    raise SystemExit(main())
