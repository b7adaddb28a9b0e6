"""Shared pytest options: the same suite runs on CPU (default) or ``--device cuda``."""

from pathlib import Path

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
