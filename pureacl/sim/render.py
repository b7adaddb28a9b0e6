"""Rendering: the orthographic satellite top view and vectorised ray casting of ground cameras.

Ground views are rendered by casting one ray per pixel against the ground plane (sampling the
drive-time albedo raster bilinearly) and against every nearby box, vertical cylinder and
ellipsoid; the nearest hit wins. Rays that hit nothing above the horizon see the sky.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from . import primitives as P
from .noise import hash01
from .seasons import TimeOfCapture
from .town import ROOFS, Town, _Painter, rect

SKY_TOP = np.array([0.38, 0.55, 0.85])
SKY_HORIZON = np.array([0.78, 0.84, 0.92])


@dataclass
class Scene:
    """What one capture time looks like: ground albedo raster, lighting and primitives."""

    town: Town
    albedo: np.ndarray  # [H, W, 3] uint8 (shadows baked in)
    time: TimeOfCapture
    static: P.Primitives


# --------------------------------------------------------------------------------------------
# satellite


def satellite_top(scene: Scene, parked: P.Primitives) -> np.ndarray:
    """Orthographic top render on the town grid: ground, then objects by increasing top height.

    Returns:
        [H, W, 3] uint8 north-up raster (same grid as the ground albedo).
    """
    town, time = scene.town, scene.time
    img = scene.albedo.copy()
    paint = _Painter(img, town.size_m, town.mpp)
    prims = scene.static + parked
    light = time.brightness * np.array(time.tint)
    sun = time.sun_dir
    items = []  # (top height, draw fn)
    for (cx, cy, _z0, z1, hx, hy, yaw), rgb, kind, tex in zip(prims.box, prims.box_rgb, prims.box_kind, prims.box_tex):
        items.append((z1, _box_top_fn(paint, cx, cy, hx, hy, yaw, rgb, kind, tex, light)))
    for (cx, cy, _z0, z1, r), rgb, kind in zip(prims.cyl, prims.cyl_rgb, prims.cyl_kind):
        if kind == P.POLE:
            items.append((z1, _disc_fn(paint, cx, cy, max(r, 0.12), rgb * light * 0.8)))
    canopy = np.array(time.canopy_rgb)
    for (cx, cy, cz, rx, _ry, rz), kind, tex in zip(prims.ell, prims.ell_kind, prims.ell_tex):
        if kind == P.CANOPY:
            items.append((cz + rz, ("canopy", cx, cy, rx, tex)))
    items.sort(key=lambda it: it[0])
    canopies = [it[1] for it in items if isinstance(it[1], tuple)]
    for _, fn in items:
        if not isinstance(fn, tuple):
            fn()
    _draw_canopies(img, town, canopies, canopy * light, time.leaf_cover, sun)
    return img


def _box_top_fn(paint, cx, cy, hx, hy, yaw, rgb, kind, tex, light):
    def draw():
        if kind == P.BUILDING:
            roof = roof_colour(tex) * light
            paint.poly(rect(cx, cy, hx, hy, yaw), _u8(roof * 1.12))
            paint.poly(rect(cx, cy, hx - 0.45, hy - 0.45, yaw), _u8(roof))
        elif kind in (P.CAR_BODY,):
            paint.poly(rect(cx, cy, hx, hy, yaw), _u8(rgb * light))
        elif kind == P.CAR_CABIN:
            paint.poly(rect(cx, cy, hx, hy, yaw), _u8(rgb * light * 0.9))
            c, s = np.cos(yaw), np.sin(yaw)
            paint.poly(rect(cx + c * hx * 0.8, cy + s * hx * 0.8, hx * 0.25, hy * 0.9, yaw), _u8([0.1, 0.12, 0.15]))
        else:
            paint.poly(rect(cx, cy, hx, hy, yaw), _u8(rgb * light * 0.95))
    return draw


def roof_colour(tex: float) -> np.ndarray:
    """[3] roof albedo of a building with texture seed ``tex``."""
    return ROOFS[int(tex * 7919) % len(ROOFS)]


def _disc_fn(paint, cx, cy, r, rgb):
    return lambda: paint.disc(np.array([cx, cy]), r, _u8(rgb))


def _u8(rgb) -> tuple:
    return tuple(int(v) for v in np.clip(np.asarray(rgb) * 255, 0, 255))


def _draw_canopies(img: np.ndarray, town: Town, canopies: list, rgb: np.ndarray, leaf: float,
                   sun: np.ndarray) -> None:
    """Blend tree crowns (alpha = leaf cover, clumpy texture, lit towards the sun)."""
    for _, cx, cy, r, tex in canopies:
        u0, v0 = town.enu_to_px(np.array([cx - r, cy + r]))
        u1, v1 = town.enu_to_px(np.array([cx + r, cy - r]))
        j0, i0 = max(int(u0), 0), max(int(v0), 0)
        j1, i1 = min(int(u1) + 2, img.shape[1]), min(int(v1) + 2, img.shape[0])
        if j1 <= j0 or i1 <= i0:
            continue
        jj, ii = np.meshgrid(np.arange(j0, j1), np.arange(i0, i1))
        e = -town.size_m / 2 + (jj + 0.5) * town.mpp - cx
        n = town.size_m / 2 - (ii + 0.5) * town.mpp - cy
        d2 = (e**2 + n**2) / r**2
        inside = d2 < 1
        if not inside.any():
            continue
        nz = np.sqrt(np.clip(1 - d2, 0, 1))
        shade = 0.55 + 0.45 * np.clip((e / r * sun[0] + n / r * sun[1] + nz * sun[2]), 0, 1)
        clump = hash01(np.floor(e / 0.45), np.floor(n / 0.45), seed=int(tex))
        alpha = np.clip(leaf * 1.3 - 0.6 * clump * (1 - leaf), 0, 1) * inside
        alpha = np.where(clump < leaf * 1.1, alpha, alpha * 0.3)
        col = rgb[None, None] * (shade * (0.8 + 0.4 * clump))[..., None]
        patch = img[i0:i1, j0:j1].astype(np.float32) / 255
        if leaf < 0.5:  # bare branches: dark twigs over the ground
            col = np.array([0.25, 0.2, 0.15]) * (0.7 + 0.6 * clump)[..., None]
        out = patch * (1 - alpha[..., None]) + col * alpha[..., None]
        img[i0:i1, j0:j1] = np.clip(out * 255, 0, 255).astype(np.uint8)


def sample_raster(raster: np.ndarray, town: Town, e: np.ndarray, n: np.ndarray) -> np.ndarray:
    """Bilinear lookup of a town-grid raster at ENU points.

    Args:
        raster: [H, W, C] uint8; e, n: [M] east/north metres.
    Returns:
        [M, C] float32 in [0, 1] (edge-clamped).
    """
    h, w = raster.shape[:2]
    u = (e + town.size_m / 2) / town.mpp - 0.5
    v = (town.size_m / 2 - n) / town.mpp - 0.5
    u = np.clip(u, 0, w - 1.001)
    v = np.clip(v, 0, h - 1.001)
    j, i = u.astype(np.int64), v.astype(np.int64)
    fu, fv = (u - j)[:, None].astype(np.float32), (v - i)[:, None].astype(np.float32)
    flat = raster.reshape(h * w, -1)
    idx = i * w + j
    c00, c01 = flat[idx].astype(np.float32), flat[idx + 1].astype(np.float32)
    c10, c11 = flat[idx + w].astype(np.float32), flat[idx + w + 1].astype(np.float32)
    top = c00 + (c01 - c00) * fu
    bot = c10 + (c11 - c10) * fu
    return (top + (bot - top) * fv) / 255.0


def degrade_satellite(top: np.ndarray, town: Town, conf: dict, rng: np.random.Generator) -> np.ndarray:
    """Sensor look of the satellite raster: blur to the tile resolution, haze and contrast."""
    sat_mpp = conf["_mpp"]
    sigma = np.hypot(0.5 * sat_mpp / town.mpp, conf["blur_sigma_px"] * sat_mpp / town.mpp)
    out = cv2.GaussianBlur(top, (0, 0), sigma).astype(np.float32) / 255
    haze = np.array([0.62, 0.66, 0.72]) * rng.uniform(0.05, 0.12)
    out = out * rng.uniform(0.85, 0.95) + haze
    return np.clip(out * 255, 0, 255).astype(np.uint8)


def jpeg(img: np.ndarray, quality: int) -> np.ndarray:
    """JPEG round trip of an RGB uint8 image."""
    ok, buf = cv2.imencode(".jpg", img[..., ::-1], [cv2.IMWRITE_JPEG_QUALITY, int(quality)])
    return cv2.imdecode(buf, cv2.IMREAD_COLOR)[..., ::-1].copy()
