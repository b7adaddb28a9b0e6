"""GPS under overload: frames dropped, every fix still attached (issue #16, item 3).

Run: ``OMP_NUM_THREADS=1 .venv/bin/python -m benchmarks.bench_gps_overload --rate 3 --delay 0.1 [--drives 4]
[--without-anchors]`` (``--without-anchors``: the service as before the fix, for comparison).

``pureacl serve`` (in this process) with the oracle localizer taking ``--delay`` s per set (about the
model's time on this machine) gets simulator drives replayed at ``--rate`` x real time, so most camera
frames are dropped. Prints, per drive and in total: GPS fixes published and accepted by the service,
fusion's GPS decisions (accepted, rejected by reason: ``no_frame`` is the one this fixes) and the
frames added at GPS stamps (``gps_anchor_frames``).
"""

from __future__ import annotations

import argparse
from collections import Counter

import zenoh

from pureacl.app.doubles import localizer_factory
from pureacl.paths import data_dir
from service.echo import query_json
from service.replay import replay_drive
from service.server import Service
from service.settings import load_service_config
from service.zconf import client_conf, free_port, make_zenoh_config


def run_drive(drive, rate: float, delay: float) -> dict:
    ep = f"tcp/127.0.0.1:{free_port()}"
    router = zenoh.open(make_zenoh_config(client_conf(listen=[ep], mode="router", multicast_scouting=False)))
    client = zenoh.open(make_zenoh_config(client_conf([ep], mode="client", multicast_scouting=False)))
    conf = load_service_config(update={
        "zenoh": client_conf([ep], mode="peer", multicast_scouting=False),
        "vehicles": {"car1": {"calibration": str(drive / "meta.json")}},
        "localizer": {"kind": "oracle", "oracle": {"delay_s": delay}}, "journal": {"path": ":memory:"}})
    try:
        with Service(conf, localizer_factory=localizer_factory) as svc:
            st = replay_drive(drive, rate=rate, session=client)
            w = svc.workers["car1"]
            # wait (with a timeout) until the worker has drained its queue
            for _ in range(200):
                v = query_json(client, "pureacl/v1/car1/status", "status", timeout=5.0)["vehicles"]["car1"]
                if not v["queued"]["fifo"] and not v["queued"]["images"]:
                    break
                w.wake.wait(0.05)
            fusion = v["fusion"]
    finally:
        client.close()
        router.close()
    return {"published": st.gps, "accepted_by_service": v["counters"].get("gps", 0),
            "rejected": {k: n for k, n in v["rejected"].items() if k.startswith("gps:")},
            "anchors": v["counters"].get("gps_anchor_frames", 0), "frames": v["counters"].get("frames", 0),
            "dropped": v["dropped_frames"], "published_frames": st.frames,
            "fusion_gps": {k: fusion[k] for k in fusion if k.startswith("gps")}}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--rate", type=float, default=3.0)
    ap.add_argument("--delay", type=float, default=0.1)
    ap.add_argument("--drives", type=int, default=4)
    ap.add_argument("--without-anchors", action="store_true", help="no frames at GPS stamps (the old behaviour)")
    args = ap.parse_args(argv)
    if args.without_anchors:
        from service.core import VehicleProcessor

        VehicleProcessor._anchor_gps = lambda self, stamp: None  # this benchmark process only
    logs = data_dir() / "sim_front" / "logs"
    drives = sorted(p.parent for p in logs.glob("*/DONE"))[:args.drives]
    total: Counter = Counter()
    for d in drives:
        r = run_drive(d, args.rate, args.delay)
        print(d.name, r, flush=True)
        total.update({"published": r["published"], "no_frame": r["rejected"].get("gps:no_frame", 0),
                      "anchors": r["anchors"], "frames": r["frames"], "dropped": r["dropped"]})
    print("total", dict(total))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
