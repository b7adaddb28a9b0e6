"""WGS84 geodetic <-> local ENU metres, and Web-Mercator (XYZ slippy-map) tile maths.

ENU uses the exact ellipsoidal route (geodetic -> ECEF -> rotate into the tangent frame at
the origin) in float64. The round trip is exact to floating point (< 1 µm); the local map
is a true tangent plane, so its z is the height above that plane (tests check a 10 km area).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

WGS84_A = 6378137.0
WGS84_F = 1.0 / 298.257223563
WGS84_E2 = WGS84_F * (2 - WGS84_F)
MERCATOR_M_PER_PX_Z0 = 156543.03392  # ground resolution at the equator, zoom 0, 256-px tiles
TILE_SIZE = 256


def geodetic_to_ecef(lat, lon, alt=0.0) -> np.ndarray:
    """Degrees, degrees, metres -> [..., 3] ECEF metres."""
    lat, lon, alt = np.radians(np.asarray(lat, float)), np.radians(np.asarray(lon, float)), np.asarray(alt, float)
    n = WGS84_A / np.sqrt(1 - WGS84_E2 * np.sin(lat) ** 2)
    x = (n + alt) * np.cos(lat) * np.cos(lon)
    y = (n + alt) * np.cos(lat) * np.sin(lon)
    z = (n * (1 - WGS84_E2) + alt) * np.sin(lat)
    return np.stack(np.broadcast_arrays(x, y, z), -1)


def ecef_to_geodetic(p: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """[..., 3] ECEF -> (lat, lon, alt) via Bowring's iteration (sub-mm after 4 steps)."""
    x, y, z = p[..., 0], p[..., 1], p[..., 2]
    lon = np.arctan2(y, x)
    r = np.hypot(x, y)
    lat = np.arctan2(z, r * (1 - WGS84_E2))
    for _ in range(6):
        n = WGS84_A / np.sqrt(1 - WGS84_E2 * np.sin(lat) ** 2)
        alt = r / np.cos(lat) - n
        lat = np.arctan2(z, r * (1 - WGS84_E2 * n / (n + alt)))
    n = WGS84_A / np.sqrt(1 - WGS84_E2 * np.sin(lat) ** 2)
    alt = r / np.cos(lat) - n
    return np.degrees(lat), np.degrees(lon), alt


@dataclass(frozen=True)
class GeoOrigin:
    """Anchor of a local ENU map frame."""

    lat: float
    lon: float
    alt: float = 0.0

    def _rotation(self) -> np.ndarray:
        """R_ecef2enu [3, 3]."""
        la, lo = math.radians(self.lat), math.radians(self.lon)
        return np.array([
            [-math.sin(lo), math.cos(lo), 0.0],
            [-math.sin(la) * math.cos(lo), -math.sin(la) * math.sin(lo), math.cos(la)],
            [math.cos(la) * math.cos(lo), math.cos(la) * math.sin(lo), math.sin(la)],
        ])

    def to_enu(self, lat, lon, alt=None) -> np.ndarray:
        """Geodetic degrees (and metres) -> [..., 3] ENU metres (alt defaults to the origin's)."""
        alt = self.alt if alt is None else alt
        d = geodetic_to_ecef(lat, lon, alt) - geodetic_to_ecef(self.lat, self.lon, self.alt)
        return d @ self._rotation().T

    def from_enu(self, e, n, u=0.0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """ENU metres -> (lat, lon, alt)."""
        enu = np.stack(np.broadcast_arrays(np.asarray(e, float), np.asarray(n, float), np.asarray(u, float)), -1)
        ecef = enu @ self._rotation() + geodetic_to_ecef(self.lat, self.lon, self.alt)
        return ecef_to_geodetic(ecef)

    def to_dict(self) -> dict:
        return {"lat": self.lat, "lon": self.lon, "alt": self.alt}


def mercator_mpp(lat: float, zoom: int, scale: int = 1) -> float:
    """Metres per pixel of Web-Mercator imagery: 156543.03392 * cos(lat) / 2**zoom / scale."""
    return MERCATOR_M_PER_PX_Z0 * math.cos(math.radians(lat)) / 2**zoom / scale


def latlon_to_global_px(lat, lon, zoom: int) -> tuple[np.ndarray, np.ndarray]:
    """Geodetic degrees -> global Web-Mercator pixel (x east, y south) at ``zoom``, 256-px tiles."""
    lat, lon = np.asarray(lat, float), np.asarray(lon, float)
    n = TILE_SIZE * 2.0**zoom
    x = (lon + 180.0) / 360.0 * n
    s = np.sin(np.radians(lat))
    y = (0.5 - np.log((1 + s) / (1 - s)) / (4 * np.pi)) * n
    return x, y


def global_px_to_latlon(x, y, zoom: int) -> tuple[np.ndarray, np.ndarray]:
    """Inverse of :func:`latlon_to_global_px`."""
    n = TILE_SIZE * 2.0**zoom
    lon = np.asarray(x, float) / n * 360.0 - 180.0
    lat = np.degrees(np.arctan(np.sinh(np.pi * (1 - 2 * np.asarray(y, float) / n))))
    return lat, lon
