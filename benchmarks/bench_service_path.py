"""PureACL inside the service against the same model outside it, and image-in -> fused-pose-out latency.

Run: ``.venv/bin/python -m benchmarks.bench_service_path --threads 1 --frames 40 --rounds 3 [--write]``
(``--threads`` sets ``OMP_NUM_THREADS`` and ``localizer.threads`` of the service and the reference alike).

One run measures, in alternating rounds so that both see the same machine load:

- reference: ``FrameLocalizer.localize`` in this process on the drive's frames (decoded as the service
  decodes them), its satellite patch already cut: the benchmark's whole-frame figure;
- the patch cut alone (``SatellitePatches`` miss: the cost the service adds per frame);
- the service: ``pureacl serve`` as a child process on a loopback zenoh router, the drive replayed in
  lockstep; PureACL compute = ``pose_fused.timing_ms.model`` (the call without its patch cut, as the
  reference) beside ``timing_ms.localize`` (patch cut + model), and latency = image published -> its fused
  pose received, for the frames that ran PureACL.

The reference runs the uncertainty model the service ran for each frame (the tracking model where
``quality.tracking_uncertainty`` says so, from a prior covariance inside its range).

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
from fusion.drive import find_drive
from pureacl.paths import data_dir
from service.drive_events import events
from service.echo import PoseCollector, query_json
from service.offline import camera_images
from service.protocol import Limits
from service.replay import replay_drive
from service.settings import load_service_config
from service.zconf import client_conf, free_port, make_zenoh_config

HEADING = "## Service path (`benchmarks/bench_service_path.py`)"
NOTES = """
Where the in-service time went (profiled 2026-12-18 on this 2-core machine, shared with other jobs), and what changed:

- **Patch cut.** `TileSource.patch` maps all 65,536 pixel centres ENU -> geodetic -> Mercator for every
  frame: 28 ms per 256 px patch at load 6 (56 ms at load 10), a third of the model's own time, and its
  numpy matrix products went through threaded OpenBLAS, which under load cost tens of ms more. The
  service's maps (`pureacl.data.maps.XyzSource`, also behind URL templates) evaluate that mapping on a
  9 x 9 grid and interpolate (no BLAS): 3.4 ms at load 6, the same pixels within one grey level
  (`tests/data/test_maps.py`). GeoTIFFs small enough are decoded once, so a patch is an array slice.
- **Torch threads against everything else.** With 2 intra-op threads on the 2 shared cores one frame
  took from 73 ms to over 5 s, depending on what else ran that minute (`--threads 2`, one round at load
  5.8: reference 3760 ms, bench_model 522 ms, the service 100 ms); OpenMP's barriers wait for a thread
  the scheduler has parked. With 1 thread the same frames take 74-160 ms. `localizer.threads` now
  defaults to 1; give PureACL more only on cores nothing else needs.
- **zenoh's threads.** With 1 torch thread, opening a zenoh session (peer, loopback) and closing it
  changed a frame by under 3 % (159 / 158 / 155 ms, then 74 / 73 / 72 ms at 2 threads in a quiet
  minute): no measurable contention. Subscriber callbacks only check headers and enqueue; the
  vehicle's worker thread runs PureACL.
- **Copies.** Image -> tensor and the JPEG decode of a 320x96 frame take well under 1 ms each (a
  1242x375 frame: about 1 ms); nothing to gain there.
- **What remains between image and pose** is about 12 ms median: fusion and the journal (about 4 ms,
  `compute_ms` - `timing_ms.localize`), the decode, two zenoh hops on loopback and the worker's wake-up.
- Absolute figures here are about twice the idle-core ones (bench_model: 52.5 ms on an idle core);
  the service's PureACL time came out below the reference's in every round, which is load, not a
  different computation (both time the same `FrameLocalizer.localize` call on the same inputs). A rerun
  on a quiet machine is needed for idle figures; the ratio is what this run shows.
"""


def _drive() -> Path:
    return find_drive(data_dir() / "sim_front")


TRACKING_PRIOR_COV = np.diag([0.05, 0.05, 1e-4])  # inside every tracking model's range: its branch runs


def reference(conf: dict, drive: Path, inits: dict[float, tuple[list[float], bool]], threads: int
              ) -> tuple[list[float], list[float]]:
    """(whole-frame ms with the patch cut beforehand, patch-cut ms) on the frames the service localized,
    from the very priors it used (``pose_visual.init``): the same inputs, the same LM iterations."""
    import torch

    from service.factories import build_map_localizer
    from service.vehicles import load_vehicle_setup

    torch.set_num_threads(threads)
    setup = load_vehicle_setup(conf["vehicles"]["car1"], conf)
    loc = build_map_localizer(setup, conf)
    evs = [e for e in events(drive) if e.kind == "frame" and e.stamp in inits]
    lim = Limits(conf["limits"]["max_payload_bytes"], conf["limits"]["max_image_side"])
    whole, cut = [], []
    for e in evs:
        ims = camera_images(e, lim)
        init, tracking = inits[e.stamp]
        T = np.asarray(init, float)
        t0 = time.perf_counter()
        loc.frame.patches.patch(float(T[0]), float(T[1]))  # a miss: the cut the service makes per frame
        cut.append(1e3 * (time.perf_counter() - t0))
        t0 = time.perf_counter()
        loc.localize(ims, T, e.stamp, prior_cov=TRACKING_PRIOR_COV if tracking else None)  # the patch is cached
        whole.append(1e3 * (time.perf_counter() - t0))
    return whole[1:], cut[1:]  # the first frame warms up


def service_round(drive: Path, frames: int, threads: int, tmp: Path
                  ) -> tuple[list[float], list[float], list[float], dict, float]:
    """(PureACL ms in the service without the patch cut, the same with it, latency ms image-in -> fused-out,
    PureACL's prior and whether it ran the tracking model by stamp, median ms of the whole camera-set
    processing (``status.compute_ms``: PureACL + fusion + journal)) for one lockstep replay."""
    port = free_port()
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
        inits = {v["stamp"]: (v["init"], bool(v["quality"].get("tracking_uncertainty", 0.0))) for v in vis.poses}
        status = query_json(session, "pureacl/v1/car1/status", "status", timeout=10)["vehicles"]["car1"]
        ran = [p for p in col.poses if p.get("timing_ms", {}).get("localize", 0) > 0 and p["stamp"] in st.publish_times]
        comp = [p["timing_ms"]["localize"] for p in ran]
        model = [p["timing_ms"]["model"] for p in ran]
        lat = [1e3 * (p["_received"] - st.publish_times[p["stamp"]]) for p in ran]
    finally:
        proc.terminate()
        proc.wait(30)
        session.close()
        router.close()
    return model[1:], comp[1:], lat[1:], inits, status["compute_ms"]["median"]


def bench_model_frame(threads: int, tmp: Path) -> dict:
    """``benchmarks.bench_model``'s front-camera figures (best of its repeats) in a child process, now."""
    import json

    out = tmp / f"bm_{time.monotonic_ns()}.json"
    ckpt = Path(__file__).resolve().parents[1] / "pureacl" / "weights" / "pureacl_front.pt"
    subprocess.run([sys.executable, "-m", "benchmarks.bench_model", "--threads", str(threads), "--runs", "1",
                    "--repeats", "9", "--json", str(out), "--checkpoint", str(ckpt)], check=True,
                   env={**os.environ, "OMP_NUM_THREADS": str(threads)}, capture_output=True)
    return json.loads(out.read_text())["front"]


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
    ref, cut, comp, call, lat, whole, bm = [], [], [], [], [], [], []
    with tempfile.TemporaryDirectory() as tmp:
        for r in range(args.rounds):
            s, sc, lt, inits, wm = service_round(drive, args.frames, args.threads, Path(tmp))
            whole.append(wm)
            bm.append(bench_model_frame(args.threads, Path(tmp))["frame_ms"])
            w, c = reference(conf, drive, inits, args.threads)
            ref += w
            cut += c
            comp += s
            call += sc
            lat += lt
            print(f"round {r}: reference {statistics.median(w):.1f} ms, cut {statistics.median(c):.1f} ms, "
                  f"service PureACL {statistics.median(s):.1f} ms, latency {statistics.median(lt):.1f} ms "
                  f"(n={len(s)}), bench_model whole frame {bm[-1]:.1f} ms", flush=True)
    res = {"ref": statistics.median(ref), "cut": statistics.median(cut), "comp": statistics.median(comp),
           "call": statistics.median(call),
           "lat": statistics.median(lat), "lat_p95": float(np.percentile(lat, 95)), "n": len(comp),
           "load0": load0, "load1": os.getloadavg()[0], "set": statistics.median(whole),
           "bm": statistics.median(bm)}
    res["ratio"] = res["comp"] / res["ref"]
    res["ratio_bm"] = res["comp"] / res["bm"]
    print(res)
    if args.write:
        _write(res, args)
    return 0


def _write(res: dict, args) -> None:
    ok1 = "met" if res["ratio"] <= 1.15 else "missed"
    ok2 = "met" if res["lat"] <= res["ref"] + 20 else "missed"
    ok3 = "met" if res["ratio_bm"] <= 1.15 else "missed"
    ok4 = "met" if res["lat"] <= res["bm"] + 20 else "missed"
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
| `benchmarks.bench_model` whole frame (front, shipped weights; best of 9, median over the rounds) | \
{res['bm']:.1f} | | |
| reference: `FrameLocalizer.localize` in this process on the service's frames and priors, patch already cut \
| {res['ref']:.1f} | | |
| patch cut alone (`XyzSource`, a cache miss) | {res['cut']:.1f} | | |
| PureACL call in the service, patch cut included (`timing_ms.localize`) | {res['call']:.1f} | | |
| PureACL compute in the service, without the cut (`timing_ms.model`) | {res['comp']:.1f} | <= {1.15 * res['ref']:.1f} \
(reference + 15 %) | {ok1} ({100 * (res['ratio'] - 1):+.0f} %); against bench_model: {ok3} \
({100 * (res['ratio_bm'] - 1):+.0f} %) |
| whole camera set in the service (`status.compute_ms`: PureACL + fusion + journal) | {res['set']:.1f} | | |
| image published -> fused pose received (p95 {res['lat_p95']:.1f}) | {res['lat']:.1f} | <= {res['ref'] + 20:.1f} \
(reference + 20 ms) | {ok2}; bench_model + 20 ms = {res['bm'] + 20:.1f}: {ok4} |
""" + NOTES
    replace_section("## Service path ", text)


if __name__ == "__main__":
    raise SystemExit(main())
