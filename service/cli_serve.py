"""``pureacl serve --config service.yaml [key=value ...]``: run the zenoh localization service.

``pureacl serve --map PATH_OR_URL --calibration FILE`` serves one vehicle (``--vehicle``, default
``car1``) without writing a config: the map is an XYZ folder, ``.mbtiles``, GeoTIFF/COG or an
``http(s)`` XYZ URL template (``--zoom``), the calibration a camera YAML (README "Your own vehicle").
"""

from __future__ import annotations

import argparse
import json
import logging
import signal
import sys
import threading

from pureacl.errors import ConfigError

from .factories import LocalizerFactory
from .server import run_service
from .settings import DEFAULT_CONFIG_PATH, load_service_config


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--config", default=str(DEFAULT_CONFIG_PATH), help="service YAML (default: shipped)")
    parser.add_argument("--mode", choices=["peer", "client", "router"], help="override zenoh.mode")
    parser.add_argument("--connect", action="append", help="zenoh endpoint to connect to (repeatable)")
    parser.add_argument("--listen", action="append", help="zenoh endpoint to listen on (repeatable)")
    parser.add_argument("--zenoh-config", help="pass-through zenoh JSON5 config (TLS, auth, ACL)")
    parser.add_argument("--map", help="one vehicle's map: XYZ folder, .mbtiles, GeoTIFF/COG or http(s) URL template "
                                      "(replaces the config's vehicles; needs --calibration)")
    parser.add_argument("--calibration", help="that vehicle's camera calibration YAML (cameras, optional origin)")
    parser.add_argument("--vehicle", default="car1", help="that vehicle's name (default car1)")
    parser.add_argument("--zoom", type=int, help="tile zoom of --map (URL templates need it)")
    parser.add_argument("--origin", help="ENU origin LAT,LON[,ALT] of that vehicle (default: the calibration's, "
                                         "else a GeoTIFF map's centre)")
    parser.add_argument("--status-out", help="write the final status JSON here on shutdown")
    parser.add_argument("--log-level", default="INFO")
    parser.add_argument("overrides", nargs="*", help="config overrides key=value (e.g. journal.path=j.sqlite)")


def run(args: argparse.Namespace, localizer_factory: LocalizerFactory | None = None) -> int:
    """Serve until SIGINT or SIGTERM; ``localizer_factory``: the caller's localizers (default: PureACL only)."""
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
        conf = load_service_config(args.config, args.overrides, update, vehicles=one_vehicle(args))
        status = run_service(conf, stop, localizer_factory=localizer_factory)
    except (ConfigError, FileNotFoundError) as e:  # a setup problem, not a crash: say what to fix
        print(f"pureacl serve: {e}", file=sys.stderr)
        return 2
    if args.status_out:
        with open(args.status_out, "w") as f:
            json.dump(status, f, indent=1)
    return 0


def one_vehicle(args: argparse.Namespace) -> dict | None:
    """``{name: section}`` from ``--map``/``--calibration``/``--origin``/``--zoom``, or None without them."""
    if not (args.map or args.calibration):
        return None
    if not (args.map and args.calibration):
        raise ConfigError("--map and --calibration go together (the map source and the camera calibration YAML)")
    section: dict = {"calibration": args.calibration, "tiles": {"source": args.map, "zoom": args.zoom}}
    if args.origin:
        try:
            parts = [float(v) for v in args.origin.split(",")]
        except ValueError:
            parts = []
        if len(parts) not in (2, 3):
            raise ConfigError(f"--origin must be LAT,LON[,ALT] in degrees (and metres), got {args.origin!r}")
        section["origin"] = {"lat": parts[0], "lon": parts[1], "alt": parts[2] if len(parts) == 3 else 0.0}
    return {args.vehicle: section}
