"""``pureacl smooth LOG --out traj.tum [--kitti OUT] [--cov-out COV.jsonl] [--online]``.

Batch LM over a whole measurement log (its marginals with ``--cov-out``), or, with ``--online``, the
log replayed through the online engine with each frame's estimate as first published.

The parser needs nothing but argparse (``pureacl smooth --help`` imports no gtsam, scipy or torch);
:func:`run` imports the smoother.
"""

from __future__ import annotations

import argparse
import json


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("log", help="JSON-lines measurement log (docs/CONTRACTS.md 'Measurement log')")
    parser.add_argument("--out", required=True, help="TUM trajectory to write (stamp x y z qx qy qz qw)")
    parser.add_argument("--kitti", default=None, help="also write KITTI 3x4 poses here")
    parser.add_argument("--no-regate", action="store_true", help="do not re-test online-rejected measurements")
    parser.add_argument("--online", action="store_true",
                        help="replay through the online engine: each frame's estimate as first published")
    parser.add_argument("--cov-out", default=None,
                        help='JSON lines {"stamp", "cov": 3x3 (x, y, yaw) in map axes} for every written pose')
    parser.add_argument("--config", default=None, help="YAML overriding fusion.engine.default_conf")
    parser.add_argument("overrides", nargs="*", help="key=value engine overrides")


def run(args: argparse.Namespace) -> int:
    from fusion.engine import default_conf
    from fusion.smoother import read_log, replay_online, smooth_log, write_cov, write_kitti, write_tum
    from pureacl.config import load_config, merge_strict
    from pureacl.geometry.geodesy import GeoOrigin

    header, records = read_log(args.log)
    base = merge_strict(default_conf, header.get("conf") or {})   # the online run's settings, if logged
    conf = load_config(base, args.config, args.overrides)
    origin = GeoOrigin(**header["origin"])
    if args.online:
        stamps, poses, covs, eng = replay_online(records, origin, conf)
        info = {"frames": len(eng.stamps), "published": len(stamps), "online_stats": eng.stats()}
    else:
        stamps, poses, info = smooth_log(records, origin, conf, regate=not args.no_regate,
                                         marginals=args.cov_out is not None)
        covs = info.pop("cov_map", None)
    write_tum(args.out, stamps, poses)
    if args.cov_out:
        write_cov(args.cov_out, stamps, covs)
    if args.kitti:
        write_kitti(args.kitti, poses)
    print(json.dumps({k: v for k, v in info.items() if k != "online_stats"}), flush=True)
    extra = [p for p in (args.kitti, args.cov_out) if p]
    print(f"wrote {len(stamps)} poses to {args.out}" + (f" and {', '.join(extra)}" if extra else ""))
    return 0
