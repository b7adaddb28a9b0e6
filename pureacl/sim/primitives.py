"""3-D primitives of the world, stored as structure-of-arrays in town ENU metres (z up).

Three shapes: yaw-rotated boxes, vertical cylinders and axis-aligned ellipsoids. Each carries
an RGB albedo, a ``kind`` (what it is, for texturing and masks) and a ``moving`` flag.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

# kinds (texturing / diagnostics)
BUILDING, ROOF_UNIT, CAR_BODY, CAR_CABIN, WALL, FENCE, SIGN, TRUNK, POLE, PED_BODY, CANOPY, HEAD = range(12)
KIND_NAMES = ["building", "roof_unit", "car_body", "car_cabin", "wall", "fence", "sign", "trunk", "pole",
              "pedestrian", "canopy", "head"]


def _empty(n: int) -> np.ndarray:
    return np.zeros((0, n), np.float64)


@dataclass
class Primitives:
    """Boxes ``[Nb, 7]`` (cx, cy, z0, z1, hx, hy, yaw), cylinders ``[Nc, 5]`` (cx, cy, z0, z1, r),
    ellipsoids ``[Ne, 6]`` (cx, cy, cz, rx, ry, rz); per shape ``*_rgb [N, 3]`` in [0, 1],
    ``*_kind [N]`` int, ``*_moving [N]`` bool and ``*_tex [N]`` float (texture seed)."""

    box: np.ndarray = field(default_factory=lambda: _empty(7))
    box_rgb: np.ndarray = field(default_factory=lambda: _empty(3))
    box_kind: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))
    box_moving: np.ndarray = field(default_factory=lambda: np.zeros(0, bool))
    box_tex: np.ndarray = field(default_factory=lambda: np.zeros(0))
    cyl: np.ndarray = field(default_factory=lambda: _empty(5))
    cyl_rgb: np.ndarray = field(default_factory=lambda: _empty(3))
    cyl_kind: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))
    cyl_moving: np.ndarray = field(default_factory=lambda: np.zeros(0, bool))
    cyl_tex: np.ndarray = field(default_factory=lambda: np.zeros(0))
    ell: np.ndarray = field(default_factory=lambda: _empty(6))
    ell_rgb: np.ndarray = field(default_factory=lambda: _empty(3))
    ell_kind: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))
    ell_moving: np.ndarray = field(default_factory=lambda: np.zeros(0, bool))
    ell_tex: np.ndarray = field(default_factory=lambda: np.zeros(0))

    SHAPES = ("box", "cyl", "ell")

    def __add__(self, other: Primitives) -> Primitives:
        out = Primitives()
        for s in self.SHAPES:
            for suffix in ("", "_rgb", "_kind", "_moving", "_tex"):
                k = s + suffix
                setattr(out, k, np.concatenate([getattr(self, k), getattr(other, k)]))
        return out

    def select(self, shape: str, idx: np.ndarray) -> Primitives:
        """Keep only ``idx`` of ``shape`` (others unchanged)."""
        out = Primitives(**{k: getattr(self, k) for k in self.__dataclass_fields__})
        for suffix in ("", "_rgb", "_kind", "_moving", "_tex"):
            setattr(out, shape + suffix, getattr(self, shape + suffix)[idx])
        return out

    def count(self) -> int:
        return len(self.box) + len(self.cyl) + len(self.ell)


class PrimitiveBuilder:
    """Accumulates primitives as Python lists and freezes them into :class:`Primitives`."""

    def __init__(self):
        self.rows = {s: [] for s in Primitives.SHAPES}

    def box(self, cx, cy, z0, z1, hx, hy, yaw, rgb, kind, moving=False, tex=0.0):
        self.rows["box"].append(([cx, cy, z0, z1, hx, hy, yaw], rgb, kind, moving, tex))

    def cyl(self, cx, cy, z0, z1, r, rgb, kind, moving=False, tex=0.0):
        self.rows["cyl"].append(([cx, cy, z0, z1, r], rgb, kind, moving, tex))

    def ell(self, cx, cy, cz, rx, ry, rz, rgb, kind, moving=False, tex=0.0):
        self.rows["ell"].append(([cx, cy, cz, rx, ry, rz], rgb, kind, moving, tex))

    def build(self) -> Primitives:
        out = Primitives()
        dims = {"box": 7, "cyl": 5, "ell": 6}
        for s, rows in self.rows.items():
            if not rows:
                continue
            setattr(out, s, np.array([r[0] for r in rows], np.float64).reshape(-1, dims[s]))
            setattr(out, s + "_rgb", np.array([r[1] for r in rows], np.float64).reshape(-1, 3))
            setattr(out, s + "_kind", np.array([r[2] for r in rows], np.int64))
            setattr(out, s + "_moving", np.array([r[3] for r in rows], bool))
            setattr(out, s + "_tex", np.array([r[4] for r in rows], np.float64))
        return out


def car(b: PrimitiveBuilder, x: float, y: float, yaw: float, rgb, moving: bool, rng: np.random.Generator) -> None:
    """A car (body + cabin) centred at (x, y) facing ``yaw``."""
    length, width = rng.uniform(3.9, 4.8), rng.uniform(1.7, 1.9)
    b.box(x, y, 0.0, rng.uniform(0.95, 1.1), length / 2, width / 2, yaw, rgb, CAR_BODY, moving, rng.random())
    back = -rng.uniform(0.2, 0.5)
    cx, cy = x + back * np.cos(yaw), y + back * np.sin(yaw)
    b.box(cx, cy, 0.9, rng.uniform(1.4, 1.55), length * 0.28, width * 0.45, yaw, rgb, CAR_CABIN, moving, rng.random())


def pedestrian(b: PrimitiveBuilder, x: float, y: float, rng: np.random.Generator) -> None:
    """A standing person: body cylinder plus head sphere."""
    h = rng.uniform(1.55, 1.9)
    cloth = rng.choice([[0.15, 0.15, 0.2], [0.5, 0.1, 0.1], [0.1, 0.25, 0.5], [0.6, 0.55, 0.4], [0.3, 0.3, 0.3]])
    b.cyl(x, y, 0.0, h - 0.25, rng.uniform(0.18, 0.26), cloth, PED_BODY, True, rng.random())
    b.ell(x, y, h - 0.12, 0.11, 0.11, 0.13, [0.8, 0.6, 0.5], HEAD, True, rng.random())
