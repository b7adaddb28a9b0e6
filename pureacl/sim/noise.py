"""Seeded procedural noise for textures: multi-scale value noise and cheap coordinate hashes."""

from __future__ import annotations

import cv2
import numpy as np


def value_noise(rng: np.random.Generator, shape: tuple[int, int], cell_px: float) -> np.ndarray:
    """Smooth noise in [0, 1] with features of about ``cell_px`` pixels.

    Args:
        rng: generator; shape: (H, W) of the output; cell_px: lattice spacing in pixels.
    Returns:
        [H, W] float32.
    """
    h, w = shape
    gh, gw = max(2, int(np.ceil(h / cell_px)) + 2), max(2, int(np.ceil(w / cell_px)) + 2)
    lattice = rng.random((gh, gw), dtype=np.float32)
    big = cv2.resize(lattice, (int(round(gw * cell_px)), int(round(gh * cell_px))), interpolation=cv2.INTER_CUBIC)
    return np.clip(big[:h, :w], 0.0, 1.0)


def fbm(rng: np.random.Generator, shape: tuple[int, int], cell_px: float, octaves: int = 4,
        gain: float = 0.5) -> np.ndarray:
    """Fractal sum of :func:`value_noise` octaves (halving cell size), normalised to [0, 1].

    Returns:
        [H, W] float32.
    """
    out = np.zeros(shape, np.float32)
    amp, total = 1.0, 0.0
    for o in range(octaves):
        cell = cell_px / 2**o
        if cell < 1.0:
            out += amp * rng.random(shape, dtype=np.float32)
        else:
            out += amp * value_noise(rng, shape, cell)
        total += amp
        amp *= gain
    out /= total
    lo, hi = np.percentile(out[:: max(1, shape[0] // 64), :: max(1, shape[1] // 64)], [1, 99])
    return np.clip((out - lo) / max(hi - lo, 1e-6), 0.0, 1.0)


def hash01(*coords: np.ndarray, seed: int = 0) -> np.ndarray:
    """Deterministic pseudo-random value in [0, 1) for integer lattice coordinates (same shape)."""
    h = np.uint32(2166136261 ^ (seed * 16777619 & 0xFFFFFFFF))
    acc = np.full(np.shape(coords[0]), h, dtype=np.uint32)
    with np.errstate(over="ignore"):
        for c in coords:
            q = np.nan_to_num(np.asarray(c, np.float64), nan=0, posinf=0, neginf=0)
            acc = (acc ^ q.astype(np.int64).astype(np.uint32)) * np.uint32(16777619)
            acc ^= acc >> np.uint32(13)
            acc *= np.uint32(0x5BD1E995)
            acc ^= acc >> np.uint32(15)
    return acc.astype(np.float32) / np.float32(2**32)
