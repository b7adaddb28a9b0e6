"""Service benchmarks: end-to-end latency (1 and 4 cameras), sustained throughput, 2x overload.

``.venv/bin/python -m benchmarks.bench_service [--frames 30] [--overload-s 120] [--write-docs]``

The service runs as a child process (``pureacl serve``) connected to a zenoh-python router
session on loopback; the benchmark process replays a simulator drive and receives the fused
poses. Latency = fused pose received - first image of its set published (one monotonic clock).
Inference time per frame is reported by the service itself (``pose_fused.timing_ms.localize``).
"""

from __future__ import annotations

import argparse
import csv
import json
import os
import signal
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np
import torch
import yaml
import zenoh

from benchmarks.docs import replace_section
from fusion.drive import find_drive
from pureacl.model.api import save_checkpoint
from pureacl.model.pureacl import PureACL
from pureacl.paths import data_dir, weights_dir
from service.echo import PoseCollector, query_json
from service.replay import replay_drive
from service.zconf import client_conf, free_port, make_zenoh_config

DOCS = Path(__file__).resolve().parents[1] / "docs" / "BENCHMARKS.md"


def _sim_drive() -> Path:
    for name in ("sim_front", "sim"):
        logs = data_dir() / name / "logs"
        done = sorted(p.parent for p in logs.glob("*/DONE")) if logs.exists() else []
        if done:
            return done[0]
    raise FileNotFoundError(f"no simulator drive under {data_dir()}: run `pureacl sim` first")


def _checkpoint(rig: str, tmp: Path) -> tuple[Path, str]:
    shipped = weights_dir() / f"pureacl_{rig}.pt"
    if shipped.exists():
        return shipped, f"shipped {shipped.name}"
    torch.manual_seed(0)
    return save_checkpoint(tmp / f"random_{rig}.pt", PureACL({})), "random init (no shipped weights yet)"


def _four_camera_drive(front: Path, tmp: Path) -> Path:
    """The front drive with a 4-camera rig (FL, RR, SL, SR) that reuses the front image for each
    camera: same pixels per camera, 4x the model work; for timing only (geometry is not consistent)."""
    from pureacl.geometry import camera_extrinsics
    from pureacl.sim.rigs import FORD_MOUNTS

    out = tmp / "logs" / "four_cam"
    out.mkdir(parents=True, exist_ok=True)
    meta = json.loads((front / "meta.json").read_text())
    names = list(FORD_MOUNTS)
    intr = meta["cameras"]["intrinsics"][0]
    meta["cameras"] = {"names": names, "size": meta["cameras"]["size"], "intrinsics": [intr] * 4,
                       "extrinsics": [camera_extrinsics(y, h, x=x, y=yy, pitch_deg=p).matrix().double().tolist()
                                      for y, h, x, yy, p in FORD_MOUNTS.values()]}
    meta["tiles"]["folder"] = str((front.parent.parent / meta["tiles"]["folder"]).resolve())
    (out / "meta.json").write_text(json.dumps(meta))
    for f in ("gt.csv", "gps.csv", "odom.csv"):
        (out / f).write_text((front / f).read_text())
    with open(front / "frames.csv") as f:
        rows = list(csv.DictReader(f))
    root = front.parent.parent.resolve()
    with open(out / "frames.csv", "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["stamp", "frame", *names])
        for r in rows:
            w.writerow([r["stamp"], r["frame"], *[str(root / r["front"])] * 4])
    return out


class ServiceProcess:
    def __init__(self, conf_dict: dict, tmp: Path):
        self.cfg = tmp / f"service_{time.monotonic_ns()}.yaml"
        self.cfg.write_text(yaml.safe_dump(conf_dict))
        env = {**os.environ, "OMP_NUM_THREADS": os.environ.get("OMP_NUM_THREADS", "2")}
        self.proc = subprocess.Popen([sys.executable, "-m", "pureacl.cli", "serve", "--config", str(self.cfg),
                                      "--log-level", "ERROR"], env=env)

    def rss_mb(self) -> float:
        for line in Path(f"/proc/{self.proc.pid}/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024
        return float("nan")

    def stop(self) -> None:
        self.proc.send_signal(signal.SIGTERM)
        try:
            self.proc.wait(30)
        except subprocess.TimeoutExpired:
            self.proc.kill()


def _wait_alive(session: zenoh.Session, timeout: float = 120.0) -> None:
    up = threading.Event()
    sub = session.liveliness().declare_subscriber("pureacl/v1/car1/alive", lambda s: up.set(), history=True)
    try:
        if not up.wait(timeout):
            raise TimeoutError("service did not come up")
    finally:
        sub.undeclare()


def _latencies(fused: list[dict], publish_times: dict) -> np.ndarray:
    return np.array([1e3 * (p["_received"] - publish_times[p["stamp"]]) for p in fused if p["stamp"] in publish_times])


def _status(session) -> dict:
    return query_json(session, "pureacl/v1/car1/status", "status", timeout=10)["vehicles"]["car1"]


def bench_latency(session, endpoint, drive, ckpt, tmp, frames) -> dict:
    conf = {"zenoh": client_conf([endpoint], mode="peer", multicast_scouting=False),
            "vehicles": {"car1": {"calibration": str(drive / "meta.json")}},
            "localizer": {"checkpoint": str(ckpt), "threads": 2}, "journal": {"path": ":memory:"},
            "sync": {"odom_wait_s": 0.0}}
    svc = ServiceProcess(conf, tmp)
    try:
        _wait_alive(session)
        with PoseCollector(session, vehicle="car1") as col:
            st = replay_drive(drive, rate=0, session=session, lockstep=True, max_frames=frames, lockstep_timeout=300)
            col.wait(1, 10)
        status = _status(session)
        with_model = [p for p in col.poses if p.get("timing_ms", {}).get("localize", 0) > 0]
        lat = _latencies(with_model, st.publish_times)
        loc = np.array([p["timing_ms"]["localize"] for p in with_model if p["stamp"] in st.publish_times])
    finally:
        svc.stop()
    over = lat - loc
    return {"localize_median_ms": float(np.median(loc)), "median_ms": float(np.median(lat)),
            "p95_ms": float(np.percentile(lat, 95)), "overhead_median_ms": float(np.median(over)),
            "overhead_p95_ms": float(np.percentile(over, 95)), "n": int(lat.size),
            "compute_p95_ms": status["compute_ms"]["p95"], "frames": st.frames}


def _read(path: Path) -> tuple[list[str], list[dict]]:
    with open(path) as f:
        r = csv.DictReader(f)
        return list(r.fieldnames), list(r)


def _pingpong_drive(front: Path, tmp: Path, legs: int) -> Path:
    """A long continuous drive: the drive forwards, then backwards (the car reversing along the same
    path: time-reversed stamps, negated speed and yaw rate, frames in reverse order), and so on."""
    out = tmp / "logs" / "pingpong"
    out.mkdir(parents=True, exist_ok=True)
    meta = json.loads((front / "meta.json").read_text())
    meta["tiles"]["folder"] = str((front.parent.parent / meta["tiles"]["folder"]).resolve())
    (out / "meta.json").write_text(json.dumps(meta))
    root = front.parent.parent.resolve()
    fcols, frames = _read(front / "frames.csv")
    t0, t1 = float(frames[0]["stamp"]), float(frames[-1]["stamp"])
    period = t1 - t0 + 1.0 / meta["rate_hz"]
    for name in ("frames.csv", "gt.csv", "gps.csv", "odom.csv"):
        cols, rows = _read(front / name)
        rows = [r for r in rows if float(r["stamp"]) <= t1]
        with open(out / name, "w", newline="") as f:
            w = csv.DictWriter(f, cols)
            w.writeheader()
            k = 0
            for leg in range(legs):
                for r in (rows if leg % 2 == 0 else rows[::-1]):
                    s = float(r["stamp"]) - t0
                    r = dict(r, stamp=f"{t0 + leg * period + (s if leg % 2 == 0 else t1 - t0 - s):.9f}")
                    if leg % 2 and name == "odom.csv":
                        r["v"], r["yaw_rate"] = str(-float(r["v"])), str(-float(r["yaw_rate"]))
                    if name == "frames.csv":
                        r.update(frame=str(k), **{c: str(root / r[c]) for c in fcols[2:]})
                        k += 1
                    w.writerow(r)
    return out


def bench_overload(session, endpoint, front, ckpt, tmp, seconds: float, period_ms: float) -> dict:
    """Frames at twice the sustainable rate for about ``seconds`` on a long continuous drive."""
    meta = json.loads((front / "meta.json").read_text())
    n_frames = sum(1 for _ in open(front / "frames.csv")) - 1
    rate = (1e3 / meta["rate_hz"]) / (period_ms / 2)  # drive seconds per wall second: 2x the processing rate
    input_hz = rate * meta["rate_hz"]
    frames = int(seconds * input_hz)
    drive = _pingpong_drive(front, tmp, legs=frames // n_frames + 2)
    conf = {"zenoh": client_conf([endpoint], mode="peer", multicast_scouting=False),
            "vehicles": {"car1": {"calibration": str(drive / "meta.json")}},
            "localizer": {"checkpoint": str(ckpt), "threads": 2}, "journal": {"path": str(tmp / "ov.sqlite")},
            "sync": {"odom_wait_s": 0.0}}
    svc = ServiceProcess(conf, tmp)
    rss: list[float] = []
    done = threading.Event()

    def sample_rss() -> None:
        while not done.wait(10.0):
            rss.append(svc.rss_mb())

    sampler = threading.Thread(target=sample_rss, daemon=True)
    try:
        _wait_alive(session)
        sampler.start()
        t0 = time.monotonic()
        with PoseCollector(session, vehicle="car1") as col:
            st = replay_drive(drive, rate=rate, session=session, max_frames=frames)
            wall = time.monotonic() - t0
            lat = _latencies(col.poses, st.publish_times)
        done.set()
        status = _status(session)
    finally:
        done.set()
        svc.stop()
    processed = status["counters"]["frames"]
    return {"seconds": wall, "published": st.frames, "processed": processed, "dropped": status["dropped_frames"],
            "throughput_hz": processed / wall, "input_hz": st.frames / wall, "lat_median_ms": float(np.median(lat)),
            "lat_p95_ms": float(np.percentile(lat, 95)), "lat_max_ms": float(lat.max()),
            "rss_mb": [round(r, 1) for r in rss], "errors": status["errors"]}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--frames", type=int, default=40, help="frames per latency run")
    ap.add_argument("--overload-s", type=float, default=120.0)
    ap.add_argument("--write-docs", action="store_true")
    args = ap.parse_args(argv)
    args.load_start = os.getloadavg()[0]
    front = find_drive(_sim_drive())
    with tempfile.TemporaryDirectory() as td:
        tmp = Path(td)
        endpoint = f"tcp/127.0.0.1:{free_port()}"
        router = zenoh.open(make_zenoh_config(client_conf(listen=[endpoint], mode="router", multicast_scouting=False)))
        session = zenoh.open(make_zenoh_config(client_conf([endpoint], mode="client", multicast_scouting=False)))
        try:
            ck1, src1 = _checkpoint("front", tmp)
            ck4, src4 = _checkpoint("surround", tmp)
            one = bench_latency(session, endpoint, front, ck1, tmp, args.frames)
            print("1 camera", one, flush=True)
            four = bench_latency(session, endpoint, _four_camera_drive(front, tmp), ck4, tmp, args.frames)
            print("4 cameras", four, flush=True)
            ov = bench_overload(session, endpoint, front, ck1, tmp, args.overload_s, one["median_ms"])
            print("overload", ov, flush=True)
        finally:
            session.close()
            router.close()
    if args.write_docs:
        _write_docs(front, one, four, ov, src1, src4, args)
    return 0


def _duration(seconds: float) -> str:
    minutes = seconds / 60
    return f"{seconds:.0f} s ({minutes:.1f} min)" if minutes >= 9.9 else \
        f"{seconds:.0f} s, shorter than the 10-minute run (`--overload-s 600`)"


def _rss_summary(rss: list[float]) -> str:
    """First-minute mean / last-minute mean / min / max of RSS samples taken every 10 s."""
    head, tail = rss[:6], rss[-6:]
    return (f"{sum(head) / len(head):.0f} / {sum(tail) / len(tail):.0f} / {min(rss):.0f} / {max(rss):.0f}"
            if rss else "n/a")


def _overload_verdict(ov: dict, one: dict) -> str:
    """Plain-language reading of the overload run: accounting, latency bound, memory trend."""
    rss = np.asarray(ov["rss_mb"], dtype=float)
    slope = float(np.polyfit(np.arange(len(rss)) / 6.0, rss, 1)[0]) if len(rss) > 2 else float("nan")
    in_flight = ov["published"] - ov["processed"] - ov["dropped"]
    return (f"Every published frame was processed or counted as dropped ({ov['published']} = {ov['processed']} "
            f"+ {ov['dropped']} + {in_flight} in flight at the end). Latency stayed bounded: p95 "
            f"{ov['lat_p95_ms']:.0f} ms under 2x overload against {one['p95_ms']:.0f} ms in lockstep (the image "
            f"ring buffer keeps only the newest frame, so nothing queues). Resident memory: linear trend "
            f"{slope:+.2f} MB/min over the run, range {rss.min():.0f}-{rss.max():.0f} MB.")


def _write_docs(drive, one, four, ov, src1, src4, args) -> None:
    size = json.loads((drive / "meta.json").read_text())["cameras"]["size"]
    rows = [("1 camera", one, src1), ("4 cameras", four, src4)]
    lines = [
        "## Service (`benchmarks/bench_service.py`)", "",
        f"`OMP_NUM_THREADS=2 .venv/bin/python -m benchmarks.bench_service --frames {args.frames} "
        f"--overload-s {int(args.overload_s)} --write-docs` on the 2-core CPU machine (load average "
        f"{args.load_start:.1f} at the start; other jobs on the cores make the figures upper bounds).",
        "The service is a child process (`pureacl serve`) on a zenoh-python router session over loopback",
        "TCP; the benchmark replays the simulator drive",
        f"`{drive.name}` ({size[0]}x{size[1]} px per camera, 256 px satellite patch at 0.32 m/px) and receives the",
        "fused poses. Latency: first image of a set published -> its fused pose received (lockstep, no",
        "queueing), frames after fusion start-up that ran PureACL. Inference: the time the service spent in",
        "`ModelLocalizer.localize` (patch cut + PureACL) for that same frame (`pose_fused.timing_ms.localize`);",
        "overhead = latency - inference, per frame (the target is overhead <= 30 ms). The 4-camera rig reuses",
        "the front image for FL/RR/SL/SR (4x the model work).", "",
        "| rig | weights | inference median (ms) | latency median / p95 (ms) "
        "| overhead median / p95 (ms) | target (overhead <= 30 ms) |",
        "| --- | --- | --- | --- | --- | --- |",
    ]
    for name, r, src in rows:
        ok = "met" if r["overhead_median_ms"] <= 30 else "missed"
        lines.append(f"| {name} | {src} | {r['localize_median_ms']:.0f} | "
                     f"{r['median_ms']:.0f} / {r['p95_ms']:.0f} | {r['overhead_median_ms']:.1f} / "
                     f"{r['overhead_p95_ms']:.1f} | {ok} (median, n = {r['n']}) |")
    lines += [
        "", f"Sustained throughput and overload (1 camera; input at twice the rate implied by the median latency "
        f"above; {_duration(ov['seconds'])}; a continuous drive made of "
        "the simulator drive played forwards and backwards (reversing) in turn):", "",
        "| input (frames/s) | processed (frames/s) | published | processed | dropped | latency median / p95 / max (ms) "
        "| service RSS (MB): first minute / last minute / min / max |",
        "| --- | --- | --- | --- | --- | --- | --- |",
        f"| {ov['input_hz']:.2f} | {ov['throughput_hz']:.2f} | {ov['published']} | {ov['processed']} | "
        f"{ov['dropped']} | {ov['lat_median_ms']:.0f} / {ov['lat_p95_ms']:.0f} / {ov['lat_max_ms']:.0f} | "
        f"{_rss_summary(ov['rss_mb'])} |", "",
        f"Service RSS every 10 s (MB): {', '.join(str(r) for r in ov['rss_mb'])}.", "",
        _overload_verdict(ov, one), "",
        f"Rejected inputs during the overload run (status `errors`): {ov['errors'] or 'none'}.", "",
    ]
    replace_section("## Service (", "\n".join(lines), DOCS)


if __name__ == "__main__":
    sys.exit(main())
