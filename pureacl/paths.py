"""Where models, data and configs are looked for. Environment variables override defaults.

Nothing here names a machine: the data shared between checkouts is found through ``$PUREACL_SHARED_DATA``
(default ``../shared/data`` beside the repository, whatever the working directory), and each of its
folders can be pointed elsewhere on its own (``$PUREACL_KITTI_SAMPLE``, ``$PUREACL_ORTHOPHOTOS``).
"""

from __future__ import annotations

import os
from pathlib import Path

PACKAGE_DIR = Path(__file__).resolve().parent
CONFIG_DIR = PACKAGE_DIR / "configs"
WEIGHTS_DIR = PACKAGE_DIR / "weights"
REPO_DIR = PACKAGE_DIR.parent


def data_dir() -> Path:
    """Root for generated datasets: ``$PUREACL_DATA`` or ``./data``."""
    return Path(os.environ.get("PUREACL_DATA", "data")).resolve()


def shared_data_dir() -> Path:
    """Data shared between checkouts, never copied into the repository: ``$PUREACL_SHARED_DATA`` or
    ``../shared/data`` relative to the repository."""
    return Path(os.environ.get("PUREACL_SHARED_DATA", REPO_DIR.parent / "shared" / "data")).resolve()


def kitti_sample_dir() -> Path:
    """The real KITTI raw sample: ``$PUREACL_KITTI_SAMPLE`` or ``kitti_raw_sample`` of :func:`shared_data_dir`."""
    return Path(os.environ.get("PUREACL_KITTI_SAMPLE", shared_data_dir() / "kitti_raw_sample")).resolve()


def weights_dir() -> Path:
    """Shipped weights: ``$PUREACL_WEIGHTS`` or the package's ``weights/`` folder."""
    return Path(os.environ.get("PUREACL_WEIGHTS", WEIGHTS_DIR)).resolve()


def runs_dir() -> Path:
    """Training runs and results: ``$PUREACL_RUNS`` or ``./runs``."""
    return Path(os.environ.get("PUREACL_RUNS", "runs")).resolve()


def orthophoto_dir() -> Path:
    """Real aerial orthophotos: ``$PUREACL_ORTHOPHOTOS`` or ``orthophotos`` of :func:`shared_data_dir`."""
    return Path(os.environ.get("PUREACL_ORTHOPHOTOS", shared_data_dir() / "orthophotos")).resolve()
