"""One seed = one town: ground material raster, road furniture and static 3-D objects.

The ground raster is north-up in town ENU metres: pixel (row i, col j) has its centre at
``E = -L/2 + (j + 0.5) * mpp``, ``N = L/2 - (i + 0.5) * mpp`` for a town of side L.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from . import primitives as P
from .noise import fbm
from .roads import SIDEWALK_W, RoadNetwork, arclength, make_network, polyline_normals

# ground materials
(GRASS, SOIL, GRAVEL, PLAZA, ASPHALT, ASPH_WORN, ASPH_PATCH, SIDEWALK, CURB, PAINT_W, PAINT_Y, MANHOLE,
 PARKING, CRACK, DRY_GRASS) = range(15)
N_MATERIALS = 15
OFFROAD = (GRASS, SOIL, GRAVEL, DRY_GRASS)
SHIFT = 3  # fractional bits for cv2 drawing

FACADES = np.array([[0.85, 0.80, 0.70], [0.92, 0.90, 0.86], [0.62, 0.62, 0.62], [0.62, 0.33, 0.25],
                    [0.82, 0.72, 0.50], [0.70, 0.74, 0.78], [0.55, 0.45, 0.38]])
ROOFS = np.array([[0.35, 0.35, 0.37], [0.55, 0.25, 0.18], [0.45, 0.38, 0.30], [0.70, 0.70, 0.70],
                  [0.25, 0.27, 0.28], [0.60, 0.58, 0.52]])
CAR_COLOURS = np.array([[0.9, 0.9, 0.9], [0.1, 0.1, 0.1], [0.55, 0.56, 0.58], [0.6, 0.08, 0.08],
                        [0.1, 0.2, 0.5], [0.8, 0.8, 0.75], [0.25, 0.3, 0.25], [0.75, 0.6, 0.2]])


@dataclass
class Town:
    """A generated town (see module docstring for the raster grid)."""

    seed: int
    size_m: float
    mpp: float
    material: np.ndarray  # [H, W] uint8
    noise: dict  # name -> [h, w] float32 coarse fields (0.4 m/px)
    roads: RoadNetwork
    static: P.Primitives
    parking_slots: np.ndarray  # [K, 3] x, y, yaw
    sidewalks: list  # polylines [K, 2] pedestrians walk along

    @property
    def shape(self) -> tuple[int, int]:
        return self.material.shape

    def enu_to_px(self, p: np.ndarray) -> np.ndarray:
        """[..., 2] ENU -> [..., 2] float raster (col, row) pixel coordinates."""
        half = self.size_m / 2
        return np.stack([(p[..., 0] + half) / self.mpp - 0.5, (half - p[..., 1]) / self.mpp - 0.5], -1)


class _Painter:
    """cv2 drawing in ENU metres on a raster of the town grid."""

    def __init__(self, raster: np.ndarray, size_m: float, mpp: float):
        self.r, self.size_m, self.mpp = raster, size_m, mpp

    def px(self, p: np.ndarray) -> np.ndarray:
        half = self.size_m / 2
        q = np.stack([(p[..., 0] + half) / self.mpp - 0.5, (half - p[..., 1]) / self.mpp - 0.5], -1)
        return np.round(q * (1 << SHIFT)).astype(np.int32)

    def line(self, pts: np.ndarray, width_m: float, value) -> None:
        if len(pts) >= 2:
            cv2.polylines(self.r, [self.px(pts)], False, value, max(1, int(round(width_m / self.mpp))),
                          cv2.LINE_8, SHIFT)

    def disc(self, c: np.ndarray, radius_m: float, value) -> None:
        r = int(round(radius_m / self.mpp * (1 << SHIFT)))
        cv2.circle(self.r, tuple(int(v) for v in self.px(np.asarray(c))), r, value, -1, cv2.LINE_8, SHIFT)

    def poly(self, pts: np.ndarray, value) -> None:
        cv2.fillPoly(self.r, [self.px(pts)], value, cv2.LINE_8, SHIFT)


def rect(cx: float, cy: float, hx: float, hy: float, yaw: float) -> np.ndarray:
    """[4, 2] corners of a rotated rectangle."""
    c, s = np.cos(yaw), np.sin(yaw)
    loc = np.array([[hx, hy], [-hx, hy], [-hx, -hy], [hx, -hy]])
    return np.stack([cx + c * loc[:, 0] - s * loc[:, 1], cy + s * loc[:, 0] + c * loc[:, 1]], 1)


def _trimmed(net: RoadNetwork, k: int, extra: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """Indices of a road's polyline outside its nodes' trim zones (+extra), and its arclength."""
    road = net.roads[k]
    s = arclength(road.pts)
    keep = (s > net.trim(road.a) + extra) & (s < s[-1] - net.trim(road.b) - extra)
    return np.nonzero(keep)[0], s


def _paint_background(rng: np.random.Generator, mat: np.ndarray, mpp: float) -> None:
    n1 = fbm(rng, mat.shape, 45.0 / mpp, 3)
    n2 = fbm(rng, mat.shape, 12.0 / mpp, 2)
    mat[:] = GRASS
    mat[n1 < 0.22] = SOIL
    mat[(n1 > 0.8)] = DRY_GRASS
    mat[(n2 > 0.82) & (n1 < 0.5)] = GRAVEL


def _paint_roads(p: _Painter, net: RoadNetwork) -> None:
    for road in net.roads:  # sidewalk band, then parking strips with curbs, then curb + asphalt
        p.line(road.pts, road.width + 2 * SIDEWALK_W, SIDEWALK)
    for i, c in enumerate(net.nodes):
        r = net.ring_radius if net.roundabout[i] else max(net.roads[k].width for k in net.adjacency[i]) / 2
        p.disc(c, r + SIDEWALK_W, SIDEWALK)
    for road in net.roads:
        nrm = polyline_normals(road.pts)
        for side, on in zip((1.0, -1.0), road.parking):
            if on:
                off = road.pts + side * nrm * (road.width / 2 + 1.25)
                p.line(off, 3.1, CURB)
                p.line(off, 2.5, PARKING)
    for road in net.roads:
        p.line(road.pts, road.width + 0.6, CURB)
    for i, c in enumerate(net.nodes):
        r = net.ring_radius if net.roundabout[i] else max(net.roads[k].width for k in net.adjacency[i]) / 2 + 1.5
        p.disc(c, r + 0.3, CURB)
    for road in net.roads:
        p.line(road.pts, road.width, ASPHALT)
    for i, c in enumerate(net.nodes):
        r = net.ring_radius if net.roundabout[i] else max(net.roads[k].width for k in net.adjacency[i]) / 2 + 1.5
        p.disc(c, r, ASPHALT)
        if net.roundabout[i]:
            p.disc(c, net.island_radius + 0.35, CURB)
            p.disc(c, net.island_radius, GRASS)


def _paint_wear(rng: np.random.Generator, p: _Painter, net: RoadNetwork) -> None:
    for road in net.roads:
        nrm = polyline_normals(road.pts)
        for _ in range(rng.poisson(len(road.pts) / 70)):
            k = rng.integers(len(road.pts))
            c = road.pts[k] + nrm[k] * rng.uniform(-0.4, 0.4) * road.width
            yaw = np.arctan2(-nrm[k, 0], nrm[k, 1]) + rng.normal(0, 0.3)
            kind = rng.random()
            if kind < 0.4:
                p.poly(rect(*c, rng.uniform(0.5, 2.5), rng.uniform(0.4, 1.5), yaw), ASPH_PATCH)
            elif kind < 0.6:
                p.poly(rect(*c, rng.uniform(3, 9), 0.35, yaw), ASPH_PATCH)
            elif kind < 0.8:
                p.poly(rect(*c, rng.uniform(1, 4), rng.uniform(0.8, 2), yaw), ASPH_WORN)
            else:
                walk = c + np.cumsum(rng.normal(0, 0.35, (rng.integers(6, 20), 2)), 0)
                p.line(walk, 0.05, CRACK)
        for _ in range(rng.poisson(len(road.pts) / 45)):  # manholes
            k = rng.integers(len(road.pts))
            c = road.pts[k] + nrm[k] * rng.uniform(-0.3, 0.3) * road.width
            p.disc(c, 0.4, CURB)
            p.disc(c, 0.33, MANHOLE)


def _dashes(p: _Painter, pts: np.ndarray, s: np.ndarray, on: float, off: float, width: float, value) -> None:
    phase = (s % (on + off)) < on
    start = None
    for i in range(len(pts) + 1):
        inside = i < len(pts) and phase[i]
        if inside and start is None:
            start = i
        elif not inside and start is not None:
            if i - start >= 2:
                p.line(pts[start:i], width, value)
            start = None


def _paint_markings(rng: np.random.Generator, p: _Painter, net: RoadNetwork) -> None:
    for k, road in enumerate(net.roads):
        idx, s = _trimmed(net, k)
        if len(idx) < 3:
            continue
        pts, nrm, ss = road.pts[idx], polyline_normals(road.pts)[idx], s[idx]
        for side in (1, -1):
            edge_off = road.width / 2 - 0.3
            if road.parking[(0 if side == 1 else 1)]:
                _dashes(p, pts + side * nrm * edge_off, ss, 1.0, 1.0, 0.15, PAINT_W)
            else:
                p.line(pts + side * nrm * edge_off, 0.15, PAINT_W)
        if road.lanes == 1:
            _dashes(p, pts, ss, 3.0, 6.0, 0.12, PAINT_W)
        else:
            p.line(pts + 0.12 * nrm, 0.12, PAINT_W)
            p.line(pts - 0.12 * nrm, 0.12, PAINT_W)
            for side in (1, -1):
                _dashes(p, pts + side * nrm * road.lane_w, ss, 3.0, 6.0, 0.12, PAINT_W)
        for end, node in ((0, road.a), (1, road.b)):
            _paint_node_approach(rng, p, net, k, end, node)


def _paint_node_approach(rng, p: _Painter, net: RoadNetwork, k: int, end: int, node: int) -> None:
    """Stop line, crosswalk and arrows where road k enters ``node`` (end 0: at road.a)."""
    road = net.roads[k]
    pts = road.pts if end == 1 else road.pts[::-1]  # travelling towards the node
    nrm = polyline_normals(pts)
    s_to_node = arclength(pts)[-1] - arclength(pts)
    trim = net.trim(node)

    def at(d: float):
        i = int(np.argmin(np.abs(s_to_node - d)))
        return pts[i], nrm[i]

    half = road.width / 2
    if net.roundabout[node]:
        c, n = at(trim)
        for t in np.arange(0.3, half, 0.9):
            p.line(np.array([c + n * t, c + n * min(t + 0.5, half - 0.2)]), 0.3, PAINT_W)
        return
    if rng.random() < 0.6:  # zebra crossing
        c, n = at(trim - 1.5)
        fwd = np.array([-n[1], n[0]])
        for t in np.arange(-half + 0.5, half - 0.3, 1.0):
            q = c + n * t
            p.line(np.array([q - fwd * 1.5, q + fwd * 1.5]), 0.5, PAINT_W)
    c, n = at(trim + 1.5)
    p.line(np.array([c + n * 0.1, c + n * (half - 0.3)]), 0.4, PAINT_W)  # stop line, right half
    if rng.random() < 0.5:
        for lane in range(road.lanes):
            c, n = at(trim + 9.0)
            q = c + n * (lane + 0.5) * road.lane_w
            fwd = np.array([-n[1], n[0]])
            p.line(np.array([q - fwd * 2.5, q + fwd * 0.8]), 0.3, PAINT_W)
            p.poly(np.array([q + fwd * 2.5, q + fwd * 0.8 + n * 0.6, q + fwd * 0.8 - n * 0.6]), PAINT_W)


def _parking_slots(p: _Painter, net: RoadNetwork) -> np.ndarray:
    slots = []
    for k, road in enumerate(net.roads):
        idx, s = _trimmed(net, k, extra=4.0)
        if len(idx) < 8:
            continue
        nrm = polyline_normals(road.pts)
        for side, on in zip((1.0, -1.0), road.parking):
            if not on:
                continue
            marks = np.arange(s[idx[0]], s[idx[-1]], 5.5)
            for a, b in zip(marks[:-1], marks[1:]):
                for d in (a,):
                    i = int(np.searchsorted(s, d))
                    q = road.pts[i] + side * nrm[i] * road.width / 2
                    p.line(np.array([q, q + side * nrm[i] * 2.4]), 0.12, PAINT_W)
                i = int(np.searchsorted(s, (a + b) / 2))
                c = road.pts[i] + side * nrm[i] * (road.width / 2 + 1.25)
                t = road.pts[min(i + 1, len(road.pts) - 1)] - road.pts[max(i - 1, 0)]
                slots.append([c[0], c[1], np.arctan2(t[1], t[0])])
    return np.array(slots).reshape(-1, 3)


class _Occupancy:
    """Coarse (0.5 m/px) mask of ground where nothing else may be placed."""

    RES = 0.5

    def __init__(self, material: np.ndarray, size_m: float, mpp: float):
        f = int(round(self.RES / mpp))
        h, w = material.shape[0] // f, material.shape[1] // f
        blocked = ~np.isin(material[: h * f, : w * f], OFFROAD)
        self.m = blocked.reshape(h, f, w, f).any(axis=(1, 3)).astype(np.uint8)
        self.p = _Painter(self.m, size_m, self.RES)
        self.size_m = size_m

    def free(self, poly: np.ndarray) -> bool:
        scratch = np.zeros_like(self.m)
        cv2.fillPoly(scratch, [self.p.px(poly)], 1, cv2.LINE_8, SHIFT)
        inside = scratch.astype(bool)
        lim = self.size_m / 2 - 3
        return inside.any() and not self.m[inside].any() and np.abs(poly).max() < lim

    def mark(self, poly: np.ndarray) -> None:
        self.p.poly(poly, 1)


def _buildings(rng, b: P.PrimitiveBuilder, occ: _Occupancy, paint: _Painter, conf: dict) -> None:
    placed, half = 0, occ.size_m / 2
    for _ in range(conf["building_tries"]):
        cx, cy = rng.uniform(-half, half, 2)
        hx, hy = rng.uniform(4, 13), rng.uniform(4, 11)
        yaw = rng.choice([0, np.pi / 2]) + rng.normal(0, 0.08)
        if not occ.free(rect(cx, cy, hx + 1.5, hy + 1.5, yaw)):
            continue
        if rng.random() < 0.3:
            margin = rng.uniform(3, 6)
            plaza = rect(cx, cy, hx + margin, hy + margin, yaw)
            scratch = np.zeros_like(paint.r)
            _Painter(scratch, paint.size_m, paint.mpp).poly(plaza, 1)
            paint.r[(scratch == 1) & np.isin(paint.r, OFFROAD)] = PLAZA
        occ.mark(rect(cx, cy, hx + 2.5, hy + 2.5, yaw))
        floors = int(rng.choice([1, 2, 2, 3, 3, 4, 5, 6, 8]))
        height = floors * 3.0 + rng.uniform(0.3, 1.2)
        facade = np.clip(FACADES[rng.integers(len(FACADES))] * rng.uniform(0.85, 1.1), 0, 1)
        b.box(cx, cy, 0.0, height, hx, hy, yaw, facade, P.BUILDING, tex=rng.uniform(0, 1000))
        if rng.random() < 0.5:
            for _ in range(rng.integers(1, 4)):
                ux, uy = rng.uniform(-0.6, 0.6) * hx, rng.uniform(-0.6, 0.6) * hy
                c, s = np.cos(yaw), np.sin(yaw)
                b.box(cx + c * ux - s * uy, cy + s * ux + c * uy, height, height + rng.uniform(0.8, 2.5),
                      rng.uniform(0.6, 2.0), rng.uniform(0.6, 2.0), yaw, [0.6, 0.6, 0.62], P.ROOF_UNIT)
        placed += 1
        if placed >= conf["max_buildings"]:
            break


def _tree(rng, b: P.PrimitiveBuilder, x: float, y: float) -> None:
    r = rng.uniform(1.6, 3.8)
    base = rng.uniform(1.8, 3.2)
    rz = r * rng.uniform(0.8, 1.3)
    b.cyl(x, y, 0.0, base + rz * 0.6, rng.uniform(0.12, 0.25), [0.30, 0.22, 0.15], P.TRUNK)
    b.ell(x, y, base + rz, r, r, rz, [0.2, 0.35, 0.12], P.CANOPY, tex=rng.uniform(0, 1000))


def _street_furniture(rng, b: P.PrimitiveBuilder, occ: _Occupancy, net: RoadNetwork, conf: dict) -> None:
    for k, road in enumerate(net.roads):
        idx, s = _trimmed(net, k, extra=2.0)
        if len(idx) < 5:
            continue
        nrm = polyline_normals(road.pts)
        if rng.random() < conf["tree_row_prob"]:
            side = rng.choice([-1.0, 1.0])
            for d in np.arange(s[idx[0]] + rng.uniform(0, 5), s[idx[-1]], rng.uniform(9, 15)):
                i = int(np.searchsorted(s, d))
                park = 2.5 if road.parking[int(side < 0)] else 0.0
                q = road.pts[i] + side * nrm[i] * (road.width / 2 + SIDEWALK_W - 0.9 + park)
                _tree(rng, b, *q)
        side = rng.choice([-1.0, 1.0])
        for d in np.arange(s[idx[0]] + 3, s[idx[-1]], rng.uniform(24, 34)):
            i = int(np.searchsorted(s, d))
            q = road.pts[i] + side * nrm[i] * (road.width / 2 + 0.7 + (2.5 if road.parking[int(side < 0)] else 0))
            b.cyl(*q, 0.0, rng.uniform(6, 8), 0.09, [0.4, 0.42, 0.45], P.POLE)
        if rng.random() < conf["wall_prob"]:
            side = rng.choice([-1.0, 1.0])
            fence = rng.random() < 0.5
            a0 = rng.uniform(s[idx[0]], s[idx[-1]])
            a1 = min(s[idx[-1]], a0 + rng.uniform(10, 40))
            h = rng.uniform(1.2, 1.8) if fence else rng.uniform(0.8, 2.2)
            for d in np.arange(a0, a1 - 2, 2.0):
                i, j = int(np.searchsorted(s, d)), int(np.searchsorted(s, d + 2.0))
                off = side * (road.width / 2 + SIDEWALK_W + 0.5 + (2.5 if road.parking[int(side < 0)] else 0))
                p0, p1 = road.pts[i] + nrm[i] * off, road.pts[j] + nrm[j] * off
                c, t = (p0 + p1) / 2, p1 - p0
                if fence:
                    b.box(*c, 0.0, h, np.linalg.norm(t) / 2 + 0.05, 0.03, np.arctan2(t[1], t[0]),
                          [0.25, 0.28, 0.25], P.FENCE)
                else:
                    b.box(*c, 0.0, h, np.linalg.norm(t) / 2 + 0.05, 0.12, np.arctan2(t[1], t[0]),
                          [0.7, 0.66, 0.6], P.WALL)
    for i, c in enumerate(net.nodes):  # sign poles at intersections
        if net.roundabout[i]:
            for _ in range(3):
                a = rng.uniform(0, 2 * np.pi)
                _tree(rng, b, c[0] + np.cos(a) * net.island_radius * 0.4, c[1] + np.sin(a) * net.island_radius * 0.4)
            continue
        r = max(net.roads[k].width for k in net.adjacency[i]) / 2 + SIDEWALK_W - 0.5
        for a in rng.uniform(0, 2 * np.pi, 2):
            q = c + (r + 1.5) * np.array([np.cos(a), np.sin(a)])
            b.cyl(*q, 0.0, 2.6, 0.05, [0.55, 0.55, 0.58], P.POLE)
            b.box(*q, 2.1, 2.75, 0.35, 0.04, a, [0.85, 0.15, 0.1], P.SIGN)
    half = occ.size_m / 2
    for _ in range(conf["park_trees"]):
        x, y = rng.uniform(-half, half, 2)
        if occ.free(rect(x, y, 2.0, 2.0, 0.0)):
            for _ in range(rng.integers(1, 5)):
                tx, ty = x + rng.normal(0, 3), y + rng.normal(0, 3)
                if occ.free(rect(tx, ty, 0.8, 0.8, 0.0)):
                    _tree(rng, b, tx, ty)
                    occ.mark(rect(tx, ty, 0.8, 0.8, 0.0))


def _sidewalk_paths(net: RoadNetwork) -> list:
    paths = []
    for k, road in enumerate(net.roads):
        idx, _ = _trimmed(net, k)
        if len(idx) < 10:
            continue
        nrm = polyline_normals(road.pts)[idx]
        for side, park in zip((1.0, -1.0), road.parking):
            paths.append(road.pts[idx] + side * nrm * (road.width / 2 + SIDEWALK_W / 2 + (2.5 if park else 0)))
    return paths


def make_town(seed: int, conf: dict) -> Town:
    """Generate town ``seed`` from the ``town`` config section."""
    rng = np.random.default_rng([seed, 7919])
    size, mpp = float(conf["size_m"]), float(conf["mpp"])
    n = int(round(size / mpp))
    net = make_network(rng, size, conf["roads"])
    mat = np.zeros((n, n), np.uint8)
    _paint_background(rng, mat, mpp)
    paint = _Painter(mat, size, mpp)
    _paint_roads(paint, net)
    _paint_wear(rng, paint, net)
    _paint_markings(rng, paint, net)
    slots = _parking_slots(paint, net)
    b = P.PrimitiveBuilder()
    occ = _Occupancy(mat, size, mpp)
    _buildings(rng, b, occ, paint, conf["objects"])
    _street_furniture(rng, b, occ, net, conf["objects"])
    coarse = (int(round(size / 0.4)),) * 2
    noise = {"large": fbm(rng, coarse, 50.0, 4), "mid": fbm(rng, coarse, 6.0, 3), "small": fbm(rng, coarse, 2.0, 2)}
    return Town(seed, size, mpp, mat, noise, net, b.build(), slots, _sidewalk_paths(net))


def parked_cars(town: Town, time_seed: int, occupancy: float) -> P.Primitives:
    """Cars in the parking bays at one time: each slot is taken with probability ``occupancy``.

    Slot ``k`` keeps the same car across times with probability 0.5 (seeded by the town).
    """
    keep = np.random.default_rng([town.seed, 31]).random(len(town.parking_slots)) < 0.5
    base = np.random.default_rng([town.seed, 37])
    rng = np.random.default_rng([town.seed, 41, time_seed])
    b = P.PrimitiveBuilder()
    taken_base = base.random(len(town.parking_slots)) < occupancy
    for k, (x, y, yaw) in enumerate(town.parking_slots):
        r = base if keep[k] else rng
        colour_idx, jitter = r.integers(len(CAR_COLOURS)), r.normal(0, 0.15, 2)
        taken = taken_base[k] if keep[k] else rng.random() < occupancy
        sub = np.random.default_rng([town.seed, 43, k] if keep[k] else [town.seed, 47, time_seed, k])
        if taken:
            P.car(b, x + jitter[0], y + jitter[1], yaw + (np.pi if sub.random() < 0.5 else 0.0),
                  CAR_COLOURS[colour_idx], False, sub)
    return b.build()
