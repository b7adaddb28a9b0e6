"""Shared fixtures of the data tests: a smooth colour pattern defined in map metres."""

import numpy as np
import pytest


def _pattern(E, N) -> np.ndarray:
    """[..., 3] float RGB in [27.5, 227.5] of map points (E, N) metres: periods 12 m, 9 m, 15 m."""
    E, N = np.asarray(E, float), np.asarray(N, float)
    return np.stack([127.5 + 100 * np.sin(2 * np.pi * E / 12), 127.5 + 100 * np.sin(2 * np.pi * N / 9),
                     127.5 + 100 * np.cos(2 * np.pi * (E + N) / 15)], -1)


@pytest.fixture(scope="session")
def pattern():
    return _pattern


@pytest.fixture(scope="session")
def pattern_tile():
    """Make an [S, S, 3] uint8 north-up tile of the pattern relative to its centre pixel."""
    def make(size: int, mpp: float) -> np.ndarray:
        c = (size - 1) / 2
        u = (np.arange(size) - c) * mpp
        E, N = np.meshgrid(u, -u)
        return np.round(_pattern(E, N)).astype(np.uint8)
    return make
