"""Season and lighting of one time (satellite time or drive time), and the ground albedo it gives.

A time is a season name (palette, leaf cover, sun) plus a brightness/tint jitter. The ground
albedo raster of a time bakes in that time's cast shadows.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from . import primitives as P
from . import town as T

# base colours per material (linear-ish RGB in [0, 1]) and texture amplitudes (large, mid, small, grain)
_BASE = {
    T.GRASS: ([0.30, 0.45, 0.18], (0.25, 0.25, 0.2, 0.25)),
    T.SOIL: ([0.45, 0.36, 0.26], (0.2, 0.2, 0.2, 0.2)),
    T.GRAVEL: ([0.58, 0.56, 0.52], (0.1, 0.15, 0.2, 0.45)),
    T.PLAZA: ([0.66, 0.62, 0.56], (0.08, 0.08, 0.1, 0.1)),
    T.ASPHALT: ([0.30, 0.30, 0.31], (0.12, 0.12, 0.1, 0.18)),
    T.ASPH_WORN: ([0.40, 0.40, 0.40], (0.1, 0.1, 0.1, 0.2)),
    T.ASPH_PATCH: ([0.18, 0.18, 0.19], (0.05, 0.05, 0.1, 0.1)),
    T.SIDEWALK: ([0.58, 0.57, 0.55], (0.08, 0.1, 0.08, 0.12)),
    T.CURB: ([0.72, 0.72, 0.70], (0.05, 0.05, 0.05, 0.1)),
    T.PAINT_W: ([0.90, 0.90, 0.88], (0.1, 0.15, 0.1, 0.08)),
    T.PAINT_Y: ([0.85, 0.72, 0.20], (0.1, 0.15, 0.1, 0.08)),
    T.MANHOLE: ([0.20, 0.19, 0.18], (0.0, 0.0, 0.1, 0.3)),
    T.PARKING: ([0.36, 0.35, 0.35], (0.1, 0.1, 0.1, 0.2)),
    T.CRACK: ([0.10, 0.10, 0.10], (0.0, 0.0, 0.0, 0.1)),
    T.DRY_GRASS: ([0.52, 0.50, 0.28], (0.2, 0.25, 0.2, 0.25)),
}

SEASONS = {
    # grass tint, canopy colour, leaf cover, sun elevation (deg), brightness
    "summer": dict(grass=[1.0, 1.0, 1.0], canopy=[0.20, 0.36, 0.12], leaf=1.0, sun_elev=58.0, bright=1.05),
    "spring": dict(grass=[0.9, 1.1, 0.9], canopy=[0.35, 0.52, 0.20], leaf=0.85, sun_elev=45.0, bright=1.0),
    "autumn": dict(grass=[1.25, 1.0, 0.8], canopy=[0.60, 0.38, 0.12], leaf=0.7, sun_elev=30.0, bright=0.9),
    "winter": dict(grass=[1.2, 0.95, 0.95], canopy=[0.33, 0.27, 0.20], leaf=0.2, sun_elev=18.0, bright=0.8),
}


@dataclass(frozen=True)
class TimeOfCapture:
    """Lighting of one capture time."""

    season: str
    sun_azimuth: float  # radians, direction towards the sun, CCW from east
    sun_elevation: float  # radians
    brightness: float
    tint: tuple[float, float, float]
    leaf_cover: float
    canopy_rgb: tuple[float, float, float]

    @property
    def sun_dir(self) -> np.ndarray:
        """[3] unit vector towards the sun in ENU."""
        ce = np.cos(self.sun_elevation)
        return np.array([ce * np.cos(self.sun_azimuth), ce * np.sin(self.sun_azimuth), np.sin(self.sun_elevation)])


def make_time(rng: np.random.Generator, season: str) -> TimeOfCapture:
    s = SEASONS[season]
    return TimeOfCapture(season, float(rng.uniform(-np.pi, np.pi)),
                         float(np.radians(s["sun_elev"] + rng.uniform(-8, 8))),
                         float(s["bright"] * rng.uniform(0.92, 1.08)),
                         tuple(float(v) for v in rng.uniform(0.95, 1.05, 3)), float(s["leaf"]),
                         tuple(float(v) for v in s["canopy"]))


def _palette(time: TimeOfCapture) -> tuple[np.ndarray, np.ndarray]:
    pal = np.zeros((T.N_MATERIALS, 3), np.float32)
    amp = np.zeros((T.N_MATERIALS, 4), np.float32)
    g = np.array(SEASONS[time.season]["grass"], np.float32)
    for m, (rgb, a) in _BASE.items():
        pal[m] = np.array(rgb) * (g if m in (T.GRASS, T.DRY_GRASS) else 1.0)
        amp[m] = a
    return pal, amp


def shadow_raster(town: T.Town, prims: P.Primitives, time: TimeOfCapture) -> np.ndarray:
    """[H, W] uint8 shadow strength (255 = full shadow) cast by ``prims`` under ``time``'s sun."""
    sh = np.zeros(town.shape, np.uint8)
    paint = T._Painter(sh, town.size_m, town.mpp)
    # horizontal shadow offset per metre of height, away from the sun
    away = -time.sun_dir[:2] / np.cos(time.sun_elevation) / np.tan(time.sun_elevation)
    strength = int(255 * time.leaf_cover * 0.8)
    for (cx, cy, cz, rx, _, _rz), kind in zip(prims.ell, prims.ell_kind):
        c = np.array([cx, cy]) + away * cz
        if kind == P.CANOPY and strength > 0:
            paint.disc(c, rx * 1.05, strength)
    for cx, cy, _z0, z1, r in prims.cyl:
        base = np.array([cx, cy])
        paint.line(np.array([base, base + away * z1]), max(2 * r, 0.15), 200)
    for (cx, cy, z0, z1, hx, hy, yaw), kind in zip(prims.box, prims.box_kind):
        foot = T.rect(cx, cy, hx, hy, yaw)
        pts = np.concatenate([foot + away * z0, foot + away * z1])
        hull = cv2.convexHull(paint.px(pts).reshape(-1, 1, 2))
        val = 120 if kind == P.FENCE else 235
        cv2.fillConvexPoly(sh, hull, val, cv2.LINE_8, T.SHIFT)
    return cv2.GaussianBlur(sh, (0, 0), 1.2)


def ground_albedo(town: T.Town, time: TimeOfCapture, shadows: np.ndarray | None, grain_seed: int,
                  chunk: int = 500) -> np.ndarray:
    """[H, W, 3] uint8 ground colour of ``town`` at ``time`` (lit, with ``shadows`` baked in)."""
    pal, amp = _palette(time)
    h, w = town.shape
    out = np.empty((h, w, 3), np.uint8)
    coarse = {k: cv2.resize(v, (w, h), interpolation=cv2.INTER_LINEAR) for k, v in town.noise.items()}
    rng = np.random.default_rng([town.seed, 53, grain_seed])
    light = time.brightness * np.array(time.tint, np.float32)
    for r0 in range(0, h, chunk):
        r1 = min(h, r0 + chunk)
        m = town.material[r0:r1]
        nl, nm, ns = (coarse[k][r0:r1, :, None] - 0.5 for k in ("large", "mid", "small"))
        grain = rng.random((r1 - r0, w, 1), dtype=np.float32) - 0.5
        a = amp[m]
        mod = 1 + 2 * (a[..., 0:1] * nl + a[..., 1:2] * nm + a[..., 2:3] * ns) + a[..., 3:4] * grain
        col = pal[m] * mod
        paint = np.isin(m, (T.PAINT_W, T.PAINT_Y))[..., None]
        faded = np.clip(ns * 2.5 + 0.7, 0, 1)  # paint wear: blend with asphalt
        col = np.where(paint, faded * col + (1 - faded) * pal[T.ASPHALT], col)
        jj = np.arange(w)[None, :]
        ii = np.arange(r0, r1)[:, None]
        joints = ((ii % 4 == 0) | (jj % 4 == 0))[..., None] & np.isin(m, (T.SIDEWALK, T.PLAZA))[..., None]
        col = np.where(joints, col * 0.82, col)
        if shadows is not None:
            col = col * (1 - 0.55 * shadows[r0:r1, :, None].astype(np.float32) / 255)
        out[r0:r1] = np.clip(col * light * 255, 0, 255).astype(np.uint8)
    return out
