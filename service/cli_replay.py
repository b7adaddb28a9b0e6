"""``pureacl replay DATASET [--rate 1.0]``: publish a recorded or simulated drive over zenoh."""

from __future__ import annotations

import argparse
import signal
import threading

from .replay import replay_drive
from .zconf import client_conf


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("dataset", help="a drive folder (with meta.json) or a dataset ROOT")
    parser.add_argument("--drive", help="drive name under ROOT/logs (default: the first)")
    parser.add_argument("--rate", type=float, default=1.0, help="speed-up over real time; 0 = as fast as possible")
    parser.add_argument("--vehicle", default="car1")
    parser.add_argument("--prefix", default="pureacl/v1")
    parser.add_argument("--encoding", default="jpeg", choices=["jpeg", "png", "rgb8"])
    parser.add_argument("--max-frames", type=int)
    parser.add_argument("--lockstep", action="store_true", help="wait for the service to handle each frame")
    parser.add_argument("--connect", action="append", help="zenoh endpoint (repeatable); none: multicast scouting")
    parser.add_argument("--mode", default="peer", choices=["peer", "client"])


def run(args: argparse.Namespace) -> int:
    stop = threading.Event()
    signal.signal(signal.SIGINT, lambda *_: stop.set())
    stats = replay_drive(args.dataset, args.drive, args.rate, client_conf(args.connect, args.mode), args.prefix,
                         args.vehicle, args.encoding, args.lockstep, args.max_frames, stop_event=stop)
    print(f"published {stats.frames} frames, {stats.gps} gps, {stats.odom} odom, "
          f"{stats.bytes / 1e6:.1f} MB in {stats.wall_s:.1f} s")
    return 0
