"""Vectorised ray casting of ground cameras against the ground plane and the 3-D primitives.

All rays of a camera are cast at once (numpy). Primitives are culled per ray with their
bounding spheres (one matrix product), intersected pairwise by shape, and the nearest hit per
ray wins. Frames: map = town ENU (z up); the body origin is on the ground (see conventions).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from ..geometry import Camera, Pose3
from ..geometry.ops import pixel_rays_body
from . import primitives as P
from .noise import hash01
from .render import SKY_HORIZON, SKY_TOP, Scene, roof_colour, sample_raster

EPS_T = 1e-3
HAZE_M = 450.0


@dataclass
class RenderOutput:
    """Per-camera images and diagnostic masks, all ``[N, H, W, ...]`` (N cameras)."""

    images: np.ndarray  # uint8 [N, H, W, 3]
    offground: np.ndarray  # bool [N, H, W]: pixel shows an off-ground object (static or moving)
    moving: np.ndarray  # bool [N, H, W]: pixel shows a moving car or pedestrian
    ground: np.ndarray  # bool [N, H, W]: pixel shows the ground plane
    depth: np.ndarray  # float32 [N, H, W] ray length in metres (inf for sky)


@dataclass
class _Hits:
    t: np.ndarray
    ray: np.ndarray
    rgb: np.ndarray  # [M, 3] albedo
    normal: np.ndarray  # [M, 3] map frame
    moving: np.ndarray  # [M] bool


def _spheres(prims: P.Primitives) -> tuple[np.ndarray, np.ndarray]:
    """Bounding spheres: centres [K, 3] and radii [K] over boxes, cylinders, ellipsoids."""
    b, c, e = prims.box, prims.cyl, prims.ell
    centres = np.concatenate([
        np.stack([b[:, 0], b[:, 1], (b[:, 2] + b[:, 3]) / 2], 1),
        np.stack([c[:, 0], c[:, 1], (c[:, 2] + c[:, 3]) / 2], 1),
        e[:, :3]]).reshape(-1, 3)
    radii = np.concatenate([
        np.sqrt(b[:, 4] ** 2 + b[:, 5] ** 2 + ((b[:, 3] - b[:, 2]) / 2) ** 2),
        np.sqrt(c[:, 4] ** 2 + ((c[:, 3] - c[:, 2]) / 2) ** 2),
        e[:, 3:6].max(1) if len(e) else np.zeros(0)])
    return centres, radii


class GroundRenderer:
    """Renders a rig of pinhole cameras at body poses in a :class:`Scene`.

    Args:
        cameras: one single :class:`Camera` per rig camera (its size is the output size).
        T_cam2body: one :class:`Pose3` per camera.
        max_range_m: rays stop here (haze beyond).
        haze_m: distance scale of the aerial perspective (None: no haze, for exact colour checks).
    """

    def __init__(self, cameras: list[Camera], T_cam2body: list[Pose3], max_range_m: float = 150.0,
                 chunk_rays: int = 65536, haze_m: float | None = HAZE_M):
        self.cameras, self.T_cam2body = cameras, T_cam2body
        self.haze_m = haze_m
        self.max_range, self.chunk = float(max_range_m), int(chunk_rays)
        self.sizes, self.rays_body, self.origins_body, self.axes_body, self.half_fov = [], [], [], [], []
        for cam, T in zip(cameras, T_cam2body):
            w, h = (int(v) for v in cam.size.tolist())
            vv, uu = torch.meshgrid(torch.arange(h, dtype=torch.float64), torch.arange(w, dtype=torch.float64),
                                    indexing="ij")
            p2D = torch.stack([uu.reshape(-1), vv.reshape(-1)], -1)
            rays = pixel_rays_body(cam.to(torch.float64), T.to(torch.float64), p2D)
            self.sizes.append((w, h))
            self.rays_body.append(rays.numpy())
            self.origins_body.append(T.t.to(torch.float64).numpy())
            axis = T.R[:, 2].to(torch.float64).numpy()
            self.axes_body.append(axis)
            self.half_fov.append(float(np.arccos(np.clip((rays.numpy() @ axis).min(), -1, 1))))

    def render(self, scene: Scene, moving: P.Primitives, pose: tuple[float, float, float]) -> RenderOutput:
        """Render every camera at body pose ``(x, y, yaw)`` (``T_body2map``)."""
        x, y, yaw = pose
        c, s = np.cos(yaw), np.sin(yaw)
        # body FRD -> map ENU: planar (x fwd, y left) rotated by yaw; z up = -z down
        R = np.array([[c, s, 0.0], [s, -c, 0.0], [0.0, 0.0, -1.0]])
        static = _select(scene.static, _in_range(scene.static, np.array([x, y]), self.max_range))
        prims = static + moving
        outs = []
        for rays_b, o_b, axis_b, fov, (w, h) in zip(self.rays_body, self.origins_body, self.axes_body,
                                                     self.half_fov, self.sizes):
            O = np.array([x, y, 0.0]) + R @ o_b
            D = rays_b @ R.T
            visible = _select(prims, _in_view(prims, O, R @ axis_b, fov))
            parts = [self._cast(scene, visible, O, D[i:i + self.chunk]) for i in range(0, len(D), self.chunk)]
            img, off, mov, gnd, dep = (np.concatenate(p) for p in zip(*parts))
            outs.append((img.reshape(h, w, 3), off.reshape(h, w), mov.reshape(h, w), gnd.reshape(h, w),
                         dep.reshape(h, w)))
        return RenderOutput(*(np.stack(p) for p in zip(*outs)))

    def _cast(self, scene: Scene, prims: P.Primitives, O: np.ndarray, D: np.ndarray):
        cen, rad = _spheres(prims)
        n = len(D)
        # ground plane
        down = -D[:, 2]
        t_ground = np.where(down > 1e-4, O[2] / np.maximum(down, 1e-4), np.inf)
        t_ground[t_ground > self.max_range] = np.inf
        hits = _candidates_and_hits(prims, cen, rad, O, D, scene)
        best_t, best = np.full(n, np.inf), np.full(n, -1)
        if len(hits.t):
            order = np.lexsort((hits.t, hits.ray))
            first = np.unique(hits.ray[order], return_index=True)[1]
            sel = order[first]
            best_t[hits.ray[sel]] = hits.t[sel]
            best[hits.ray[sel]] = sel
        obj = best_t < t_ground
        ground = ~obj & np.isfinite(t_ground)
        time = scene.time
        light = time.brightness * np.array(time.tint)
        elev = np.clip(D[:, 2] * 2.5, 0, 1)[:, None]
        rgb = (SKY_HORIZON * (1 - elev) + SKY_TOP * elev) * light
        depth = np.full(n, np.inf, np.float32)
        if ground.any():
            tg = t_ground[ground]
            p = O[None] + tg[:, None] * D[ground]
            col = sample_raster(scene.albedo, scene.town, p[:, 0], p[:, 1])
            rgb[ground] = _haze(col, tg, light, self.haze_m)
            depth[ground] = tg
        if obj.any():
            k = best[obj]
            lam = 0.58 + 0.5 * np.clip(hits.normal[k] @ time.sun_dir, 0, None)
            col = hits.rgb[k] * lam[:, None] * light
            rgb[obj] = _haze(col, best_t[obj], light, self.haze_m)
            depth[obj] = best_t[obj]
        moving_px = np.zeros(n, bool)
        moving_px[obj] = hits.moving[best[obj]]
        img = np.clip(rgb * 255, 0, 255).astype(np.uint8)
        return img, obj, moving_px, ground, depth


def _haze(col: np.ndarray, t: np.ndarray, light: np.ndarray, haze_m: float | None) -> np.ndarray:
    if haze_m is None:
        return col
    f = np.exp(-t / haze_m)[:, None]
    return col * f + (1 - f) * SKY_HORIZON * light


def _in_range(prims: P.Primitives, xy: np.ndarray, max_range: float) -> np.ndarray:
    """[K] whether a primitive's bounding sphere comes within ``max_range`` (horizontally) of ``xy``."""
    cen, rad = _spheres(prims)
    return np.linalg.norm(cen[:, :2] - xy, axis=1) - rad < max_range


def _in_view(prims: P.Primitives, O: np.ndarray, axis: np.ndarray, half_fov: float) -> np.ndarray:
    """[K] whether a primitive's bounding sphere may meet a ray within ``half_fov`` of ``axis`` from ``O``."""
    cen, rad = _spheres(prims)
    rel = cen - O
    dist = np.linalg.norm(rel, axis=1)
    ang = np.arccos(np.clip((rel @ axis) / np.maximum(dist, 1e-9), -1, 1))
    ang_r = np.arcsin(np.clip(rad / np.maximum(dist, 1e-9), 0, 1))
    return (dist <= rad) | (ang - ang_r < half_fov + 1e-3)


def _select(prims: P.Primitives, keep: np.ndarray) -> P.Primitives:
    """The primitives flagged in ``keep`` (boxes, then cylinders, then ellipsoids)."""
    nb, nc = len(prims.box), len(prims.cyl)
    return (prims.select("box", np.nonzero(keep[:nb])[0])
            .select("cyl", np.nonzero(keep[nb:nb + nc])[0])
            .select("ell", np.nonzero(keep[nb + nc:])[0]))


def _candidates_and_hits(prims: P.Primitives, cen, rad, O, D, scene: Scene) -> _Hits:
    """Cone-cull (ray, primitive) pairs with bounding spheres, then intersect each shape."""
    rel = cen - O
    dist = np.linalg.norm(rel, axis=1)
    inside = dist <= rad * 1.001
    cos_thr = np.where(inside, -2.0, np.sqrt(np.clip(1 - (rad / np.maximum(dist, 1e-9)) ** 2, 0, 1)))
    u = rel / np.maximum(dist, 1e-9)[:, None]
    mask = (u.astype(np.float32) @ D.T.astype(np.float32)) > (cos_thr[:, None] - 1e-4)  # [K, R]
    k_idx, r_idx = np.nonzero(mask)
    nb, nc = len(prims.box), len(prims.cyl)
    out = []
    for lo, hi, fn in ((0, nb, _hit_boxes), (nb, nb + nc, _hit_cyls), (nb + nc, len(cen), _hit_ells)):
        sel = (k_idx >= lo) & (k_idx < hi)
        if sel.any():
            out.append(fn(prims, k_idx[sel] - lo, r_idx[sel], O, D, scene))
    if not out:
        z = np.zeros(0)
        return _Hits(z, z.astype(np.int64), np.zeros((0, 3)), np.zeros((0, 3)), z.astype(bool))
    return _Hits(*(np.concatenate(v) for v in zip(*[(h.t, h.ray, h.rgb, h.normal, h.moving) for h in out])))


def _hit_boxes(prims: P.Primitives, k, r, O, D, scene: Scene) -> _Hits:
    b = prims.box[k]
    c, s = np.cos(b[:, 6]), np.sin(b[:, 6])
    hz = (b[:, 3] - b[:, 2]) / 2
    o = O[None] - np.stack([b[:, 0], b[:, 1], b[:, 2] + hz], 1)
    d = D[r]
    ol = np.stack([c * o[:, 0] + s * o[:, 1], -s * o[:, 0] + c * o[:, 1], o[:, 2]], 1)
    dl = np.stack([c * d[:, 0] + s * d[:, 1], -s * d[:, 0] + c * d[:, 1], d[:, 2]], 1)
    half = np.stack([b[:, 4], b[:, 5], hz], 1)
    dl = np.where(np.abs(dl) < 1e-12, 1e-12, dl)
    t1, t2 = (-half - ol) / dl, (half - ol) / dl
    tn, tf = np.minimum(t1, t2), np.maximum(t1, t2)
    axis = tn.argmax(1)
    t_near, t_far = tn.max(1), tf.min(1)
    ok = (t_near <= t_far) & (t_near > EPS_T)
    p = ol + t_near[:, None] * dl  # local hit point
    kind = prims.box_kind[k]
    tex = prims.box_tex[k]
    ok &= _fence_mask(kind, axis, p, half)
    sign = -np.sign(dl[np.arange(len(k)), axis])
    nl = np.zeros_like(ol)
    nl[np.arange(len(k)), axis] = sign
    normal = np.stack([c * nl[:, 0] - s * nl[:, 1], s * nl[:, 0] + c * nl[:, 1], nl[:, 2]], 1)
    rgb = _box_albedo(prims.box_rgb[k], kind, tex, axis, p, half)
    return _Hits(t_near[ok], r[ok], rgb[ok], normal[ok], prims.box_moving[k][ok])


def _fence_mask(kind, axis, p, half) -> np.ndarray:
    """Fences are see-through between bars and rails."""
    fence = kind == P.FENCE
    along = p[:, 0] + half[:, 0]
    z = p[:, 2] + half[:, 2]
    solid = ((along % 0.14) < 0.04) | (z < 0.12) | (z > 2 * half[:, 2] - 0.08)
    return ~fence | solid


def _box_albedo(rgb, kind, tex, axis, p, half) -> np.ndarray:
    """Facade windows and doors, roofs, car glass and tyres, wall courses."""
    rgb = rgb.copy()
    z = p[:, 2] + half[:, 2]
    along = np.where(axis == 0, p[:, 1] + half[:, 1], p[:, 0] + half[:, 0])
    side = axis != 2
    bld = (kind == P.BUILDING)
    if bld.any():
        spacing = 2.2 + (tex * 13.7) % 1.4
        fl = z % 3.0
        win = bld & side & (fl > 0.9) & (fl < 2.3) & ((along % spacing) > 0.55) & ((along % spacing) < spacing - 0.55)
        face_len = np.where(axis == 0, 2 * half[:, 1], 2 * half[:, 0])
        door_at = 1.5 + (tex * 7.31) % np.maximum(face_len - 3.0, 0.1)
        door = bld & side & (z < 2.3) & (np.abs(along - door_at) < 0.65)
        glass = np.array([0.14, 0.17, 0.22]) + 0.15 * hash01(np.floor(along / spacing), np.floor(z / 3.0),
                                                             seed=7)[:, None]
        rgb = np.where(win[:, None], glass, rgb)
        rgb = np.where(door[:, None], np.array([0.28, 0.18, 0.1]), rgb)
        ledge = bld & side & (fl < 0.12) & (z > 1)
        rgb = np.where(ledge[:, None], rgb * 0.8, rgb)
        roof = bld & ~side
        if roof.any():
            rgb[roof] = np.stack([roof_colour(t) for t in tex[roof]])
    tyre = (kind == P.CAR_BODY) & (z < 0.38)
    rgb = np.where(tyre[:, None], np.array([0.05, 0.05, 0.05]), rgb)
    glass = (kind == P.CAR_CABIN) & side & (z > 0.08)
    rgb = np.where(glass[:, None], np.array([0.08, 0.1, 0.13]), rgb)
    course = (kind == P.WALL) & ((z % 0.3) < 0.03)
    return np.where(course[:, None], rgb * 0.75, rgb)


def _hit_cyls(prims: P.Primitives, k, r, O, D, scene: Scene) -> _Hits:
    cy = prims.cyl[k]
    d = D[r]
    ox, oy = O[0] - cy[:, 0], O[1] - cy[:, 1]
    a = d[:, 0] ** 2 + d[:, 1] ** 2
    bq = 2 * (ox * d[:, 0] + oy * d[:, 1])
    cq = ox**2 + oy**2 - cy[:, 4] ** 2
    disc = bq**2 - 4 * a * cq
    t_side = np.where(disc >= 0, (-bq - np.sqrt(np.maximum(disc, 0))) / (2 * np.maximum(a, 1e-12)), np.inf)
    z_side = O[2] + t_side * d[:, 2]
    t_side = np.where((t_side > EPS_T) & (z_side >= cy[:, 2]) & (z_side <= cy[:, 3]), t_side, np.inf)
    t_cap = np.where(d[:, 2] < -1e-9, (cy[:, 3] - O[2]) / np.minimum(d[:, 2], -1e-9), np.inf)
    cap_xy = (ox + t_cap * d[:, 0]) ** 2 + (oy + t_cap * d[:, 1]) ** 2
    t_cap = np.where((t_cap > EPS_T) & (cap_xy <= cy[:, 4] ** 2) & (O[2] > cy[:, 3]), t_cap, np.inf)
    t = np.minimum(t_side, t_cap)
    ok = np.isfinite(t)
    hx, hy = ox + t * d[:, 0], oy + t * d[:, 1]
    on_cap = t_cap <= t_side
    nrm = np.stack([hx / cy[:, 4], hy / cy[:, 4], np.zeros_like(hx)], 1)
    nrm[on_cap] = [0.0, 0.0, 1.0]
    z = O[2] + t * d[:, 2] - cy[:, 2]
    kind = prims.cyl_kind[k]
    rgb = prims.cyl_rgb[k].copy()
    legs = (kind == P.PED_BODY) & (z < 0.85)
    rgb = np.where(legs[:, None], rgb * 0.55 + 0.05, rgb)
    bark = kind == P.TRUNK
    if bark.any():
        ang = np.arctan2(hy, hx)
        rgb = np.where(bark[:, None], rgb * (0.75 + 0.5 * hash01(np.floor(ang * 3), np.floor(z * 4), seed=3))[:, None],
                       rgb)
    return _Hits(t[ok], r[ok], rgb[ok], nrm[ok], prims.cyl_moving[k][ok])


def _hit_ells(prims: P.Primitives, k, r, O, D, scene: Scene) -> _Hits:
    e = prims.ell[k]
    rad = e[:, 3:6]
    o = (O[None] - e[:, :3]) / rad
    d = D[r] / rad
    a = (d * d).sum(1)
    bq = 2 * (o * d).sum(1)
    cq = (o * o).sum(1) - 1
    disc = bq**2 - 4 * a * cq
    t = np.where(disc >= 0, (-bq - np.sqrt(np.maximum(disc, 0))) / (2 * a), np.inf)
    ok = np.isfinite(t) & (t > EPS_T)
    q = o + t[:, None] * d  # unit-sphere hit
    q = np.where(ok[:, None], q, 1.0)
    nrm = q / rad
    nrm /= np.linalg.norm(nrm, axis=1, keepdims=True) + 1e-12
    kind = prims.ell_kind[k]
    rgb = prims.ell_rgb[k].copy()
    can = kind == P.CANOPY
    if can.any():
        hp = q * rad
        leaf_hash = hash01(np.floor(hp[:, 0] / 0.3), np.floor(hp[:, 1] / 0.3), np.floor(hp[:, 2] / 0.3),
                           seed=11)
        canopy_rgb = np.array(scene.time.canopy_rgb)
        rgb = np.where(can[:, None], canopy_rgb * (0.65 + 0.6 * leaf_hash)[:, None], rgb)
        ok &= ~can | (leaf_hash < max(scene.time.leaf_cover, 0.25))
    hair = (kind == P.HEAD) & (q[:, 2] > 0.3)
    rgb = np.where(hair[:, None], np.array([0.15, 0.1, 0.07]), rgb)
    return _Hits(t[ok], r[ok], rgb[ok], nrm[ok], prims.ell_moving[k][ok])
