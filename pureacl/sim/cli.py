"""``pureacl sim``: generate a procedural cross-view dataset, or preview one."""

from __future__ import annotations

import argparse
import time

from ..config import load_config
from .defaults import DEFAULT_CONF


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--out", help="dataset root to write (resumable)")
    parser.add_argument("--config", help="YAML config (a path or a shipped name such as sim_default)")
    parser.add_argument("--towns", type=int, help="number of training towns (splits.train_towns)")
    parser.add_argument("--test-towns", type=int, help="cross-area test towns (splits.test_towns)")
    parser.add_argument("--frames-per-drive", type=int, help="frames of each train/test drive")
    parser.add_argument("--rig", choices=["front", "surround"], help="camera rig (front: KITTI layout, "
                        "surround: Ford layout)")
    parser.add_argument("--seed", type=int, help="master seed (one seed = one set of towns)")
    parser.add_argument("--size", help="per-camera output size WxH, or 'full'")
    parser.add_argument("--preview", metavar="DIR", help="write DIR/preview.png for a generated dataset")
    parser.add_argument("--drive", help="with --preview: the drive to show")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")
    parser.add_argument("overrides", nargs="*", help="config overrides key=value (e.g. splits.val_frames=0)")


def build_conf(args: argparse.Namespace) -> dict:
    """Defaults <- --config <- flags <- key=value overrides."""
    flags = []
    for flag, key in (("towns", "splits.train_towns"), ("test_towns", "splits.test_towns"),
                      ("frames_per_drive", "splits.frames_per_drive"), ("rig", "rig"), ("seed", "seed"),
                      ("size", "size")):
        v = getattr(args, flag, None)
        if v is not None:
            flags.append(f"{key}={v}")
    return load_config(DEFAULT_CONF, args.config, [*flags, *(args.overrides or [])])


def run(args: argparse.Namespace) -> int:
    if args.preview:
        from .preview import make_preview

        print(make_preview(args.preview, args.drive))
        return 0
    if not args.out:
        print("pureacl sim: --out DIR (or --preview DIR) is required")
        return 2
    from .generate import generate

    conf = build_conf(args)
    t0 = time.time()
    root = generate(conf, args.out, progress=not args.no_progress)
    print(f"wrote {root} in {time.time() - t0:.1f} s")
    return 0
