"""Where models, data and configs are looked for. Environment variables override defaults."""

from __future__ import annotations

import os
from pathlib import Path

PACKAGE_DIR = Path(__file__).resolve().parent
CONFIG_DIR = PACKAGE_DIR / "configs"
WEIGHTS_DIR = PACKAGE_DIR / "weights"


def data_dir() -> Path:
    """Root for generated datasets: ``$PUREACL_DATA`` or ``./data``."""
    return Path(os.environ.get("PUREACL_DATA", "data")).resolve()


def kitti_sample_dir() -> Path:
    """The real KITTI raw sample: ``$PUREACL_KITTI_SAMPLE`` or ``../shared/data/kitti_raw_sample``."""
    return Path(os.environ.get("PUREACL_KITTI_SAMPLE", "../shared/data/kitti_raw_sample")).resolve()


def weights_dir() -> Path:
    """Shipped weights: ``$PUREACL_WEIGHTS`` or the package's ``weights/`` folder."""
    return Path(os.environ.get("PUREACL_WEIGHTS", WEIGHTS_DIR)).resolve()


def runs_dir() -> Path:
    """Training runs and results: ``$PUREACL_RUNS`` or ``./runs``."""
    return Path(os.environ.get("PUREACL_RUNS", "runs")).resolve()


def orthophoto_dir() -> Path:
    """Real aerial orthophotos (never copied into the repository): ``$PUREACL_ORTHOPHOTOS`` or
    ``../shared/data/orthophotos``."""
    return Path(os.environ.get("PUREACL_ORTHOPHOTOS", "../shared/data/orthophotos")).resolve()
