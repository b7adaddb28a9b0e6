"""``pureacl serve --config service.yaml [key=value ...]``: run the zenoh localization service."""

from __future__ import annotations

import argparse
import json
import logging
import signal
import sys
import threading

from pureacl.config import ConfigError

from .config import DEFAULT_CONFIG_PATH, load_service_config
from .server import run_service


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--config", default=str(DEFAULT_CONFIG_PATH), help="service YAML (default: shipped)")
    parser.add_argument("--mode", choices=["peer", "client", "router"], help="override zenoh.mode")
    parser.add_argument("--connect", action="append", help="zenoh endpoint to connect to (repeatable)")
    parser.add_argument("--listen", action="append", help="zenoh endpoint to listen on (repeatable)")
    parser.add_argument("--zenoh-config", help="pass-through zenoh JSON5 config (TLS, auth, ACL)")
    parser.add_argument("--status-out", help="write the final status JSON here on shutdown")
    parser.add_argument("--log-level", default="INFO")
    parser.add_argument("overrides", nargs="*", help="config overrides key=value (e.g. journal.path=j.sqlite)")


def run(args: argparse.Namespace) -> int:
    logging.basicConfig(level=args.log_level, format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    update: dict = {"zenoh": {}}
    for key, val in (("mode", args.mode), ("connect", args.connect), ("listen", args.listen),
                     ("config_file", args.zenoh_config)):
        if val:
            update["zenoh"][key] = val
    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    try:
        conf = load_service_config(args.config, args.overrides, update)
        status = run_service(conf, stop)
    except (ConfigError, FileNotFoundError) as e:  # a setup problem, not a crash: say what to fix
        print(f"pureacl serve: {e}", file=sys.stderr)
        return 2
    if args.status_out:
        with open(args.status_out, "w") as f:
            json.dump(status, f, indent=1)
    return 0
