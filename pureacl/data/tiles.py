"""Web-Mercator map tiles: an XYZ slippy-map folder ``{z}/{x}/{y}.png`` or an MBTiles file.

Tiles are 256 px, x grows east and y grows south from (lon -180, lat 85.05) (MBTiles stores
rows in TMS order, y flipped: ``row = 2**z - 1 - y``). A global pixel coordinate
(:func:`pureacl.geometry.geodesy.latlon_to_global_px`) is continuous with pixel ``i`` covering
``[i, i + 1)``, so the centre of array pixel ``i`` is at ``i + 0.5``.

:class:`TileSource` cuts north-up patches of any size and resolution around any lat/lon; the
:class:`OrthoCamera` it returns maps the ENU frame of a given :class:`GeoOrigin` to patch
pixels. Every patch pixel centre is mapped exactly (ENU -> geodetic -> Mercator) and resampled
bilinearly with ``cv2.remap``.
"""

from __future__ import annotations

import functools
import math
import sqlite3
from pathlib import Path

import cv2
import numpy as np
import torch

from pureacl.errors import MapCoverageError
from pureacl.geometry import GeoOrigin, OrthoCamera, mercator_mpp
from pureacl.geometry.geodesy import TILE_SIZE, global_px_to_latlon, latlon_to_global_px

from .sample import read_rgb_uint8, resample_rgb, write_rgb_uint8


def _patch_grid(size_px: int, mpp: float, lat: float, lon: float,
                origin: GeoOrigin) -> tuple[OrthoCamera, np.ndarray, np.ndarray]:
    """Camera of a north-up patch centred on (lat, lon) and the lat/lon of its pixel centres.

    Returns:
        camera [], lat [S, S], lon [S, S] (float64).
    """
    e0, n0, _ = origin.to_enu(lat, lon)
    cam = OrthoCamera.centred(size_px, size_px, mpp, float(e0), float(n0), dtype=torch.float64)
    c = (size_px - 1) / 2
    u = (np.arange(size_px) - c) * mpp
    E, N = np.meshgrid(e0 + u, n0 - u)  # rows go south
    plat, plon, _ = origin.from_enu(E, N, np.zeros_like(E))
    return cam, plat, plon


class TileSource:
    """Read north-up patches from XYZ tiles at one zoom level.

    Args:
        path: folder holding ``{z}/{x}/{y}.png`` (or ``.jpg``), or an ``.mbtiles`` file.
        zoom: the zoom level to read.
        cache_size: number of decoded tiles kept (LRU).
    """

    def __init__(self, path: str | Path, zoom: int, cache_size: int = 256):
        self.path, self.zoom, self.cache_size = Path(path), int(zoom), int(cache_size)
        if not self.path.exists():
            raise FileNotFoundError(f"tile source not found: {self.path}")
        self._db = sqlite3.connect(f"file:{self.path}?mode=ro", uri=True, check_same_thread=False) \
            if self.path.is_file() else None

    # tiles ------------------------------------------------------------------------------------
    def _read_tile(self, x: int, y: int) -> np.ndarray | None:
        if self._db is not None:
            row = self._db.execute(
                "SELECT tile_data FROM tiles WHERE zoom_level=? AND tile_column=? AND tile_row=?",
                (self.zoom, x, (1 << self.zoom) - 1 - y)).fetchone()
            if row is None:
                return None
            bgr = cv2.imdecode(np.frombuffer(row[0], np.uint8), cv2.IMREAD_COLOR)
            return cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)
        for ext in ("png", "jpg", "jpeg"):
            f = self.path / str(self.zoom) / str(x) / f"{y}.{ext}"
            if f.exists():
                return read_rgb_uint8(f)
        return None

    def tile(self, x: int, y: int) -> np.ndarray | None:
        """[256, 256, 3] uint8 RGB tile, or None when missing."""
        return self._tiles(x, y)

    @functools.cached_property
    def _tiles(self):
        """``(x, y) -> tile``: the ``cache_size`` most recently used tiles kept (a missing tile too, as None)."""
        return functools.lru_cache(maxsize=self.cache_size)(self._checked_tile)

    def _checked_tile(self, x: int, y: int) -> np.ndarray | None:
        t = self._read_tile(x, y)
        if t is not None and t.shape[:2] != (TILE_SIZE, TILE_SIZE):
            raise ValueError(f"tile {self.zoom}/{x}/{y} is {t.shape[1]}x{t.shape[0]}, expected 256x256")
        return t

    def _tile_range(self, gx: np.ndarray, gy: np.ndarray) -> tuple[range, range]:
        """Tiles touched by bilinear sampling at global pixels gx, gy."""
        x0, x1 = math.floor((gx.min() - 1) / TILE_SIZE), math.floor((gx.max() + 1) / TILE_SIZE)
        y0, y1 = math.floor((gy.min() - 1) / TILE_SIZE), math.floor((gy.max() + 1) / TILE_SIZE)
        return range(x0, x1 + 1), range(y0, y1 + 1)

    def _missing(self, xs: range, ys: range) -> list[tuple[int, int]]:
        return [(x, y) for x in xs for y in ys if self.tile(x, y) is None]

    def covers(self, lat: float, lon: float, radius_m: float) -> bool:
        """Whether every tile within ``radius_m`` (a square) of (lat, lon) is present."""
        origin = GeoOrigin(lat, lon)
        lat_c, lon_c, _ = origin.from_enu(np.array([-radius_m, radius_m]), np.array([-radius_m, radius_m]))
        gx, gy = latlon_to_global_px(lat_c, lon_c, self.zoom)
        return not self._missing(*self._tile_range(gx, gy))

    # patches ----------------------------------------------------------------------------------
    def _patch_pixels(self, size_px: int, mpp: float, lat: float, lon: float,
                      origin: GeoOrigin) -> tuple[OrthoCamera, np.ndarray, np.ndarray]:
        """Camera of the patch and the global Mercator pixel (x [S, S], y [S, S]) of every patch pixel
        centre, mapped exactly (ENU -> geodetic -> Mercator); subclasses may map it faster."""
        cam, plat, plon = _patch_grid(size_px, mpp, lat, lon, origin)
        gx, gy = latlon_to_global_px(plat, plon, self.zoom)
        return cam, gx, gy

    def patch(self, lat: float, lon: float, size_px: int, mpp: float,
              origin: GeoOrigin | None = None, missing_fill: int | None = None) -> tuple[np.ndarray, OrthoCamera]:
        """A north-up patch centred on (lat, lon).

        Args:
            lat, lon: centre (degrees); size_px: S; mpp: metres per pixel.
            origin: ENU frame the returned camera refers to (default: the patch centre).
            missing_fill: None (default) raises on missing tiles; a grey value fills them instead
                (for overview plots, never for the model's input).
        Returns:
            uint8 [S, S, 3] RGB patch and its OrthoCamera (float64) mapping ENU(origin) to pixels.
        Raises:
            MapCoverageError: when tiles under the patch are missing.
        """
        origin = origin or GeoOrigin(lat, lon)
        cam, gx, gy = self._patch_pixels(size_px, mpp, lat, lon, origin)
        xs, ys = self._tile_range(gx, gy)
        missing = self._missing(xs, ys)
        if missing and missing_fill is None:
            raise MapCoverageError(f"{len(missing)} tile(s) missing at zoom {self.zoom} for a {size_px} px patch "
                                   f"at ({lat:.6f}, {lon:.6f}), e.g. {missing[:4]} in {self.path}")
        mosaic = np.zeros((len(ys) * TILE_SIZE, len(xs) * TILE_SIZE, 3), np.uint8)
        for j, y in enumerate(ys):
            for i, x in enumerate(xs):
                t = self.tile(x, y)
                mosaic[j * TILE_SIZE:(j + 1) * TILE_SIZE, i * TILE_SIZE:(i + 1) * TILE_SIZE] = (
                    missing_fill if t is None else t)
        scale = mpp / mercator_mpp(lat, self.zoom, 1)
        out = resample_rgb(mosaic, gx - xs.start * TILE_SIZE - 0.5, gy - ys.start * TILE_SIZE - 0.5, scale)
        return out, cam

    def close(self) -> None:
        if self._db is not None:
            self._db.close()
            self._db = None


def ortho_from_top_left(lat: float, lon: float, mpp: float, width: int, height: int) -> tuple[OrthoCamera, GeoOrigin]:
    """Camera and ENU origin of a north-up raster whose top-left pixel centre is at (lat, lon)."""
    origin = GeoOrigin(lat, lon)
    return OrthoCamera(torch.tensor([width, height, mpp, 0.0, 0.0, 0.0, 0.0], dtype=torch.float64)), origin


def write_xyz_tiles(image: np.ndarray, camera: OrthoCamera, origin: GeoOrigin, zoom: int,
                    folder: str | Path, fill: int = 0) -> list[tuple[int, int]]:
    """Cut a north-up raster into ``folder/{zoom}/{x}/{y}.png`` tiles.

    Args:
        image: [H, W, 3] uint8 RGB raster; camera: its OrthoCamera in the ENU frame of ``origin``.
        zoom: tile zoom level; fill: value of tile pixels outside the raster.
    Returns:
        the (x, y) of the tiles written.
    """
    cam = camera.to(torch.float64)
    w, h = (int(v) for v in cam.size.tolist())
    corners = cam.image2world(torch.tensor([[-0.5, -0.5], [w - 0.5, -0.5], [-0.5, h - 0.5], [w - 0.5, h - 0.5]],
                                           dtype=torch.float64)).numpy()
    clat, clon, _ = origin.from_enu(corners[:, 0], corners[:, 1])
    gx, gy = latlon_to_global_px(clat, clon, zoom)
    written = []
    centres = np.arange(TILE_SIZE) + 0.5
    for x in range(int(gx.min() // TILE_SIZE), int(gx.max() // TILE_SIZE) + 1):
        for y in range(int(gy.min() // TILE_SIZE), int(gy.max() // TILE_SIZE) + 1):
            GX, GY = np.meshgrid(x * TILE_SIZE + centres, y * TILE_SIZE + centres)
            tlat, tlon = global_px_to_latlon(GX, GY, zoom)
            enu = origin.to_enu(tlat, tlon)
            uv = cam.world2image(torch.from_numpy(enu[..., :2].reshape(-1, 2))).numpy().reshape(TILE_SIZE, TILE_SIZE, 2)
            tile = cv2.remap(image, uv[..., 0].astype(np.float32), uv[..., 1].astype(np.float32), cv2.INTER_LINEAR,
                             borderMode=cv2.BORDER_CONSTANT, borderValue=(fill, fill, fill))
            write_rgb_uint8(Path(folder) / str(zoom) / str(x) / f"{y}.png", tile)
            written.append((x, y))
    return written


def write_mbtiles(folder: str | Path, zoom: int, path: str | Path) -> int:
    """Pack the ``{zoom}/{x}/{y}.png`` tiles of an XYZ folder into an MBTiles file (TMS rows).

    Returns:
        the number of tiles written.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    db = sqlite3.connect(path)
    try:
        db.execute("CREATE TABLE IF NOT EXISTS metadata (name TEXT, value TEXT)")
        db.execute("CREATE TABLE IF NOT EXISTS tiles (zoom_level INTEGER, tile_column INTEGER, tile_row INTEGER, "
                   "tile_data BLOB, PRIMARY KEY (zoom_level, tile_column, tile_row))")
        db.executemany("INSERT INTO metadata VALUES (?, ?)", [("format", "png"), ("minzoom", str(zoom)),
                                                              ("maxzoom", str(zoom))])
        n = 0
        for f in sorted((Path(folder) / str(zoom)).glob("*/*.png")):
            x, y = int(f.parent.name), int(f.stem)
            db.execute("INSERT OR REPLACE INTO tiles VALUES (?, ?, ?, ?)",
                       (zoom, x, (1 << zoom) - 1 - y, f.read_bytes()))
            n += 1
        db.commit()
    finally:
        db.close()
    return n
