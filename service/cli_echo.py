"""``pureacl echo [--tum OUT]``: print or record fused poses."""

from __future__ import annotations

import argparse
import signal
import threading

from .echo import collect_poses, write_tum
from .zconf import client_conf


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--tum", help="write the received poses as a TUM trajectory")
    parser.add_argument("--vehicle", default="*", help="vehicle name or * for all")
    parser.add_argument("--prefix", default="pureacl/v1")
    parser.add_argument("--visual", action="store_true", help="raw PureACL estimates (pose/visual) instead")
    parser.add_argument("--count", type=int, help="stop after this many poses")
    parser.add_argument("--timeout", type=float, help="stop after this many seconds")
    parser.add_argument("--quiet", action="store_true")
    parser.add_argument("--connect", action="append", help="zenoh endpoint (repeatable); none: multicast scouting")
    parser.add_argument("--mode", default="peer", choices=["peer", "client"])


def _print(p: dict) -> None:
    extra = f" accepted={p['accepted']}" if "accepted" in p else ""
    print(f"{p['vehicle']} {p['stamp']:.3f} x={p['x']:.2f} y={p['y']:.2f} yaw={p['yaw']:.4f}{extra}", flush=True)


def run(args: argparse.Namespace) -> int:
    stop = threading.Event()
    signal.signal(signal.SIGINT, lambda *_: stop.set())
    poses = collect_poses(client_conf(args.connect, args.mode), args.count, args.timeout, args.prefix, args.vehicle,
                          "pose/visual" if args.visual else "pose/fused", stop, None if args.quiet else _print)
    if args.tum:
        write_tum(args.tum, poses)
        print(f"wrote {len(poses)} poses to {args.tum}")
    return 0
