"""Memory per frame of one vehicle's processing (fusion + journal + bookkeeping), without zenoh.

``.venv/bin/python -m benchmarks.bench_service_memory [--frames 14000] [--write-docs]``

A synthetic drive at 10 Hz (camera, GPS, 50-Hz odometry) runs through the service's own
:class:`~service.core.VehicleProcessor` (built by :func:`service.server.build_processor`) with the
oracle localizer, so that the model's inference does not dominate the run time. Every 1000 frames
it records the process RSS and the Python heap (``tracemalloc``); the slopes say how much each
processed frame keeps: the per-frame history kept on purpose (the fused trajectory for the
``trajectory`` queryable, published stamps against duplicates) and anything else.
"""

from __future__ import annotations

import argparse
import tempfile
import time
import tracemalloc
from pathlib import Path

import numpy as np

from benchmarks.docs import replace_section
from pureacl.app.doubles import localizer_factory, write_test_drive
from service.drive_events import events
from service.factories import build_processor
from service.journal import Journal
from service.offline import camera_images, feed_sensor
from service.protocol import Limits
from service.settings import load_service_config
from service.vehicles import load_vehicle_setup

DOC = Path(__file__).resolve().parents[1] / "docs" / "BENCHMARKS.md"


def _rss_mb() -> float:
    return int(Path("/proc/self/statm").read_text().split()[1]) * 4096 / 1e6


def run(frames: int, every: int = 1000) -> dict:
    with tempfile.TemporaryDirectory() as td:
        tmp = Path(td)
        drive = write_test_drive(tmp / "logs", n_frames=frames, rate_hz=10.0)
        conf = load_service_config(update={"vehicles": {"car1": {"calibration": str(drive / "meta.json")}},
                                           "localizer": {"kind": "oracle"}})
        setup = load_vehicle_setup(conf["vehicles"]["car1"], conf)
        journal = Journal(str(tmp / "journal.sqlite"))
        proc = build_processor("car1", setup, conf, journal, localizer_factory)
        limits = Limits(conf["limits"]["max_payload_bytes"], conf["limits"]["max_image_side"])
        evs = list(events(drive, None))
        tracemalloc.start()
        rows, k, t0 = [], 0, time.perf_counter()
        for ev in evs:
            if not feed_sensor(proc, ev):
                proc.on_camera_set(ev.stamp, camera_images(ev, limits))
                k += 1
                if k % every == 0:
                    rows.append((k, _rss_mb(), tracemalloc.get_traced_memory()[0] / 1e6))
        tracemalloc.stop()
        journal.close()
    n, rss, heap = (np.array(c, float) for c in zip(*rows))
    half = len(n) // 2  # slopes over the second half: after caches (SQLite pages, allocator pools) fill
    return {"frames": frames, "seconds": time.perf_counter() - t0, "rows": rows,
            "rss_kb_per_frame": float(np.polyfit(n[half:], rss[half:], 1)[0] * 1e3),
            "heap_kb_per_frame": float(np.polyfit(n[half:], heap[half:], 1)[0] * 1e3)}


def section(res: dict, frames: int) -> str:
    rows = "\n".join(f"| {k} | {r:.1f} | {h:.2f} |" for k, r, h in res["rows"])
    per_h = 36000 * res["rss_kb_per_frame"] / 1e3
    return f"""## Service memory per frame (`benchmarks/bench_service_memory.py`)

`.venv/bin/python -m benchmarks.bench_service_memory --frames {frames} --write-docs`: one vehicle's
processing (fusion in fixed-lag mode, SQLite journal, bookkeeping) over a synthetic 10-Hz drive with
the oracle localizer, in process ({res['seconds']:.0f} s).

| frames processed | process RSS (MB) | Python heap (MB) |
| --- | --- | --- |
{rows}

Slopes over the second half: RSS {res['rss_kb_per_frame']:.2f} KB per frame, Python heap
{res['heap_kb_per_frame']:.2f} KB per frame. The Python part is the history kept on purpose (the
fused trajectory that the `trajectory` queryable returns, the published stamps that prevent
duplicate outputs after a restart); the rest is native (GTSAM, SQLite, the allocator). At 10 Hz
that is about {per_h:.0f} MB per hour of driving: fine for drives of hours; a service meant to
run for weeks should be restarted now and then (it resumes from its journal, nothing lost).
"""


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=14000)
    ap.add_argument("--write-docs", action="store_true")
    args = ap.parse_args(argv)
    if args.frames < 4000:
        ap.error("--frames: at least 4000 (RSS is sampled every 1000 frames; the slope uses the second half)")
    res = run(args.frames)
    text = section(res, args.frames)
    print(text)
    if args.write_docs:
        replace_section("## Service memory per frame", text, DOC)


if __name__ == "__main__":
    main()
