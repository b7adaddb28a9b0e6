"""Shared pytest options: the same suite runs on CPU (default) or ``--device cuda``."""

from pathlib import Path

import numpy as np
import pytest
import torch

from pureacl.paths import weights_dir


def pytest_addoption(parser):
    parser.addoption("--device", default="cpu", help="torch device for model tests (cpu or cuda)")


@pytest.fixture(scope="session")
def device(request) -> torch.device:
    name = request.config.getoption("--device")
    if name.startswith("cuda") and not torch.cuda.is_available():
        pytest.skip("CUDA requested but not available")
    return torch.device(name)


@pytest.fixture(scope="session")
def shipped_front() -> Path:
    """The shipped front-camera weights; the repository must carry them (no random stand-in)."""
    path = weights_dir() / "pureacl_front.pt"
    assert path.exists(), f"the shipped weights {path} are missing: restore them from git"
    return path


def _write_one_frame_kitti(root: Path, W: int, H: int, seed: int) -> list[list[float]]:
    """A one-frame KITTI-layout split ``test`` with random images and a 512-px tile under ``root``;
    returns K (focal W/2, centred)."""
    from pureacl.data.kitti import KittiLayoutWriter, write_split
    from pureacl.geometry import camera_extrinsics

    K = [[W / 2, 0, (W - 1) / 2], [0, W / 2, (H - 1) / 2], [0, 0, 1]]
    rng = np.random.default_rng(seed)
    with KittiLayoutWriter(root, "2011_09_26", "2011_09_26_drive_0001_sync", K, (W, H),
                           camera_extrinsics(0.0, 1.65), 1.65) as w:
        oxts = [49.0, 8.4, 110.0, 0, 0, 0.3] + [0.0] * 17 + [0.1, 0.1, 4, 10, 5, 5, 6]
        w.add_frame(0, rng.integers(0, 255, (H, W, 3), dtype=np.uint8), oxts, 1.3e9,
                    rng.integers(0, 255, (512, 512, 3), dtype=np.uint8))
    write_split(root, "test", ["2011_09_26/2011_09_26_drive_0001_sync/0000000000.png"])
    return K


@pytest.fixture(scope="session")
def one_frame_kitti():
    """``write(root, W, H, seed) -> K``: a one-frame KITTI-layout dataset (see :func:`_write_one_frame_kitti`)."""
    return _write_one_frame_kitti
