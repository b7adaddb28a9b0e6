"""The command line shared by the per-split analysis scripts (signed_errors, calibration_check)."""

from __future__ import annotations

import argparse


def checkpoint_split_parser(doc: str) -> argparse.ArgumentParser:
    """``CHECKPOINT DATASET --layout kitti|ford [--split test2] [--max-frames N]``, described by
    the first line of ``doc``."""
    ap = argparse.ArgumentParser(description=doc.splitlines()[0])
    ap.add_argument("checkpoint")
    ap.add_argument("dataset")
    ap.add_argument("--layout", choices=("kitti", "ford"), required=True)
    ap.add_argument("--split", default="test2")
    ap.add_argument("--max-frames", type=int, default=None)
    return ap
