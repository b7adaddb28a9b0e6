"""Satellite map sources behind one interface: XYZ folder, MBTiles, GeoTIFF/COG, http(s) XYZ URL.

Every source cuts north-up patches around a lat/lon at any size and resolution, like
:meth:`pureacl.data.tiles.TileSource.patch`:

``patch(lat, lon, size_px, mpp, origin=None) -> (uint8 [S, S, 3] RGB, OrthoCamera)``

where the camera maps ENU metres of ``origin`` (default: the patch centre) to patch pixels, and
:class:`pureacl.data.tiles.MapCoverageError` is raised when the source does not cover the patch.

- :class:`~pureacl.data.tiles.TileSource`: an XYZ folder ``{z}/{x}/{y}.png`` or an ``.mbtiles`` file.
- :class:`GeoTiffSource`: a GeoTIFF or Cloud-Optimized GeoTIFF in **any** CRS, read with rasterio.
  Patch pixel centres are mapped ENU -> WGS84 -> the raster's CRS -> raster pixels on a coarse grid
  (exact at its nodes, bilinear in between: the projection is smooth over a patch), and resampled
  bilinearly (low-passed first when the patch is coarser than the raster). Non-square pixels and
  rotated geotransforms are handled by the affine transform; 16-bit rasters are stretched to 8 bit
  (2-98 % percentiles, once per file); the raster's mask (nodata, alpha, internal mask) marks
  pixels without imagery.
- :class:`UrlTileSource`: an ``http(s)://…/{z}/{x}/{y}.png`` template (``{-y}`` for TMS rows) with a
  bounded on-disk cache (least recently used files evicted past ``max_bytes``).

:func:`open_map` picks the source from a path or URL.
"""

from __future__ import annotations

import hashlib
import math
import os
import threading
import urllib.error
import urllib.request
from pathlib import Path
from typing import Protocol

import cv2
import numpy as np
import torch

from pureacl.geometry import GeoOrigin, OrthoCamera
from pureacl.geometry.geodesy import latlon_to_global_px

from .sample import resample_rgb
from .tiles import MapCoverageError, TileSource

GEOTIFF_SUFFIXES = (".tif", ".tiff", ".gtiff", ".cog")
DEFAULT_CACHE_BYTES = 512 << 20
MAX_TILE_BYTES = 8 << 20


class MapSource(Protocol):
    def patch(self, lat: float, lon: float, size_px: int, mpp: float, origin: GeoOrigin | None = None
              ) -> tuple[np.ndarray, OrthoCamera]:
        """North-up uint8 [S, S, 3] RGB patch centred on (lat, lon) and its OrthoCamera in ``origin``'s ENU."""

    def close(self) -> None:
        """Release files and connections."""


def is_url(source: str | Path) -> bool:
    return str(source).startswith(("http://", "https://"))


def open_map(source: str | Path, zoom: int | None = None, cache_dir: str | Path | None = None,
             cache_max_bytes: int = DEFAULT_CACHE_BYTES, timeout_s: float = 10.0) -> MapSource:
    """The map source for a path or URL.

    Args:
        source: XYZ folder, ``.mbtiles`` file, GeoTIFF/COG file, or ``http(s)://`` URL template.
        zoom: tile zoom level (XYZ, MBTiles, URL); None picks the highest level present (XYZ folder,
            MBTiles); required for URLs. Ignored for GeoTIFFs.
        cache_dir, cache_max_bytes, timeout_s: the URL source's disk cache and request timeout.
    Raises:
        FileNotFoundError: no such file or folder; ValueError: a zoom cannot be found or is missing.
    """
    if is_url(source):
        if zoom is None:
            raise ValueError(f"a tile URL template needs a zoom level (tiles.zoom): {source}")
        return UrlTileSource(str(source), int(zoom), cache_dir, cache_max_bytes, timeout_s)
    path = Path(source)
    if not path.exists():
        raise FileNotFoundError(f"map source not found: {path}")
    if path.is_file() and path.suffix.lower() in GEOTIFF_SUFFIXES:
        return GeoTiffSource(path)
    return XyzSource(path, zoom if zoom is not None else highest_zoom(path))


def highest_zoom(path: str | Path) -> int:
    """The highest zoom level of an XYZ folder (numeric sub-folders) or MBTiles file."""
    path = Path(path)
    if path.is_file():
        import sqlite3

        db = sqlite3.connect(f"file:{path}?mode=ro", uri=True)
        try:
            row = db.execute("SELECT MAX(zoom_level) FROM tiles").fetchone()
        finally:
            db.close()
        if row is None or row[0] is None:
            raise ValueError(f"{path} holds no tiles")
        return int(row[0])
    levels = [int(d.name) for d in path.iterdir() if d.is_dir() and d.name.isdigit()]
    if not levels:
        raise ValueError(f"{path} has no zoom-level folders ({{z}}/{{x}}/{{y}}.png); set tiles.zoom")
    return max(levels)


def map_centre(source: MapSource) -> tuple[float, float] | None:
    """(lat, lon) of a source's centre when it has a natural one (GeoTIFF footprint), else None."""
    centre = getattr(source, "centre", None)
    return centre() if callable(centre) else None


# patch geometry --------------------------------------------------------------------------------
def _upsample(coarse: np.ndarray, size: int, nodes: np.ndarray) -> np.ndarray:
    """[G, G] values at pixel indices ``nodes`` (rows and columns) -> [size, size], bilinearly.

    Written with indexing and broadcasting, not a matrix product: tiny BLAS calls in a process whose
    cores are busy (torch, zenoh, other jobs) can cost tens of milliseconds with threaded BLAS.
    """
    i = np.arange(size, dtype=float)
    j = np.clip(np.searchsorted(nodes, i, side="right") - 1, 0, len(nodes) - 2)
    t = (i - nodes[j]) / (nodes[j + 1] - nodes[j])
    rows = (1 - t)[:, None] * coarse[j] + t[:, None] * coarse[j + 1]  # [size, G]
    return (1 - t)[None, :] * rows[:, j] + t[None, :] * rows[:, j + 1]


def _coarse_grid(size_px: int, mpp: float, lat: float, lon: float, origin: GeoOrigin, g: int = 9
                 ) -> tuple[OrthoCamera, np.ndarray, np.ndarray, np.ndarray]:
    """Camera of the north-up patch and lat/lon [g, g] at the pixel indices ``nodes`` [g] (rows, cols)."""
    e0, n0, _ = origin.to_enu(lat, lon)
    cam = OrthoCamera.centred(size_px, size_px, mpp, float(e0), float(n0), dtype=torch.float64)
    nodes = np.linspace(0.0, size_px - 1.0, g)
    u = (nodes - (size_px - 1) / 2) * mpp
    E, N = np.meshgrid(e0 + u, n0 - u)  # rows go south
    plat, plon, _ = origin.from_enu(E, N, np.zeros_like(E))
    return cam, nodes, plat, plon


class _CoarseGridPatches:
    """Patch pixels of Web-Mercator tiles with the exact geodesy evaluated on a coarse grid only.

    :meth:`TileSource.patch` maps every one of the S x S pixel centres ENU -> geodetic -> Mercator;
    over a patch (tens of metres) that mapping is smooth to far below a pixel, so here it is evaluated
    at 9 x 9 nodes and interpolated bilinearly in between (the same pixels to well under 0.01 px, ~8x
    less time: the patch cut no longer rivals the model's own time on the serving path). Everything
    else (tiles, coverage, the one resampler) is :meth:`TileSource.patch`'s.
    """

    zoom: int

    def _patch_pixels(self, size_px: int, mpp: float, lat: float, lon: float,
                      origin: GeoOrigin) -> tuple[OrthoCamera, np.ndarray, np.ndarray]:
        cam, nodes, plat, plon = _coarse_grid(size_px, mpp, lat, lon, origin)
        cgx, cgy = latlon_to_global_px(plat, plon, self.zoom)
        return cam, _upsample(cgx, size_px, nodes), _upsample(cgy, size_px, nodes)


class XyzSource(_CoarseGridPatches, TileSource):
    """An XYZ folder or MBTiles file (:class:`~pureacl.data.tiles.TileSource`) with the fast patch cut."""


class GeoTiffSource:
    """North-up patches from a GeoTIFF/COG in any CRS (see the module docstring).

    Args:
        path: the raster; bands 1-3 are RGB (one band: grey), further bands are ignored.
        max_invalid: largest share of patch pixels without imagery before ``MapCoverageError``.
        preload_bytes: rasters up to this size (8-bit RGB) are decoded into memory once, so a patch is
            an array slice; larger ones (COGs of a city) are read window by window.
    """

    def __init__(self, path: str | Path, max_invalid: float = 0.005, preload_bytes: int = 256 << 20):
        import rasterio

        self.path = Path(path)
        self.ds = rasterio.open(self.path)
        if self.ds.crs is None:
            self.ds.close()
            raise ValueError(f"{self.path} has no coordinate reference system (CRS)")
        self.max_invalid = float(max_invalid)
        self.bands = [1, 2, 3] if self.ds.count >= 3 else [1]
        self._lock = threading.Lock()  # rasterio datasets are not thread-safe
        self._stretch = self._stretch_of() if self.ds.dtypes[0] != "uint8" else None
        self._full: tuple[np.ndarray, np.ndarray] | None = None
        if self.ds.width * self.ds.height * 3 <= preload_bytes:
            self._full = (self._to_rgb8(self.ds.read(self.bands)), self.ds.read_masks(1))

    def _stretch_of(self) -> tuple[np.ndarray, np.ndarray]:
        """Per-band (low, high) of the 2-98 % percentiles of valid pixels (an overview read)."""
        scale = max(1, max(self.ds.width, self.ds.height) // 1024)
        shape = (len(self.bands), max(1, self.ds.height // scale), max(1, self.ds.width // scale))
        a = self.ds.read(self.bands, out_shape=shape).astype(np.float64)
        valid = self.ds.read_masks(1, out_shape=shape[1:]) > 0
        valid &= a.max(0) > 0
        lo = np.array([np.percentile(b[valid], 2) if valid.any() else 0.0 for b in a])
        hi = np.array([np.percentile(b[valid], 98) if valid.any() else 1.0 for b in a])
        return lo, np.maximum(hi, lo + 1e-6)

    def centre(self) -> tuple[float, float]:
        """(lat, lon) of the raster's centre pixel."""
        from rasterio.warp import transform

        x, y = self.ds.xy(self.ds.height / 2 - 0.5, self.ds.width / 2 - 0.5)
        lon, lat = transform(self.ds.crs, "EPSG:4326", [x], [y])
        return float(lat[0]), float(lon[0])

    def _pixels(self, plat: np.ndarray, plon: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Raster (col, row) of the pixel centres at lat/lon (pixel i's centre at i, cv2's convention)."""
        from rasterio.warp import transform

        xs, ys = transform("EPSG:4326", self.ds.crs, plon.ravel().tolist(), plat.ravel().tolist())
        inv = ~self.ds.transform
        col, row = inv @ (np.asarray(xs), np.asarray(ys))
        return np.asarray(col).reshape(plat.shape) - 0.5, np.asarray(row).reshape(plat.shape) - 0.5

    def patch(self, lat: float, lon: float, size_px: int, mpp: float, origin: GeoOrigin | None = None
              ) -> tuple[np.ndarray, OrthoCamera]:
        """A north-up patch centred on (lat, lon); see :meth:`pureacl.data.tiles.TileSource.patch`.

        Returns:
            uint8 [S, S, 3] RGB and its OrthoCamera (float64) in the ENU frame of ``origin``.
        Raises:
            MapCoverageError: the patch leaves the raster or covers pixels without imagery.
        """
        from rasterio.windows import Window

        origin = origin or GeoOrigin(lat, lon)
        cam, nodes, plat, plon = _coarse_grid(size_px, mpp, lat, lon, origin)
        ccol, crow = self._pixels(plat, plon)
        col, row = _upsample(ccol, size_px, nodes), _upsample(crow, size_px, nodes)  # [S, S]
        c0, c1 = math.floor(col.min()) - 2, math.ceil(col.max()) + 3
        r0, r1 = math.floor(row.min()) - 2, math.ceil(row.max()) + 3
        if col.min() < -0.5 or row.min() < -0.5 or col.max() > self.ds.width - 0.5 or row.max() > self.ds.height - 0.5:
            raise MapCoverageError(f"a {size_px} px patch at {mpp} m/px around ({lat:.6f}, {lon:.6f}) leaves "
                                   f"{self.path.name} ({self.ds.width}x{self.ds.height} px, {self.ds.crs})")
        c0, r0 = max(c0, 0), max(r0, 0)
        c1, r1 = min(c1, self.ds.width), min(r1, self.ds.height)
        if self._full is not None:
            img, mask = self._full[0][r0:r1, c0:c1], self._full[1][r0:r1, c0:c1]
        else:
            win = Window(c0, r0, c1 - c0, r1 - r0)
            with self._lock:
                bands = self.ds.read(self.bands, window=win)
                mask = self.ds.read_masks(1, window=win)
            img = self._to_rgb8(bands)
        # source pixels per patch pixel along each patch axis (the larger one sets the low-pass)
        sx = math.hypot(float(np.diff(ccol, axis=1).mean()), float(np.diff(crow, axis=1).mean())) / np.diff(nodes)[0]
        sy = math.hypot(float(np.diff(ccol, axis=0).mean()), float(np.diff(crow, axis=0).mean())) / np.diff(nodes)[0]
        map_x, map_y = (col - c0).astype(np.float32), (row - r0).astype(np.float32)
        out = resample_rgb(np.ascontiguousarray(img), map_x, map_y, max(sx, sy))
        valid = cv2.remap(mask, map_x, map_y, cv2.INTER_NEAREST, borderMode=cv2.BORDER_CONSTANT, borderValue=0)
        invalid = float(np.mean(valid == 0))
        if invalid > self.max_invalid:
            raise MapCoverageError(f"{100 * invalid:.1f} % of a {size_px} px patch around ({lat:.6f}, {lon:.6f}) "
                                   f"has no imagery in {self.path.name}")
        return out, cam

    def _to_rgb8(self, bands: np.ndarray) -> np.ndarray:
        """[B, h, w] raster bands -> uint8 [h, w, 3] RGB (16-bit and float rasters stretched)."""
        a = bands.astype(np.float32) if self._stretch is not None else bands
        if self._stretch is not None:
            lo, hi = self._stretch
            a = np.clip((a - lo[:, None, None].astype(np.float32)) /
                        (hi - lo)[:, None, None].astype(np.float32) * 255.0, 0, 255).astype(np.uint8)
        img = np.ascontiguousarray(np.moveaxis(a, 0, -1))
        return np.repeat(img, 3, axis=2) if img.shape[2] == 1 else img

    def close(self) -> None:
        self.ds.close()


class UrlTileSource(_CoarseGridPatches, TileSource):
    """XYZ tiles from an ``http(s)`` URL template, with a bounded on-disk cache.

    Args:
        template: e.g. ``https://tiles.example.com/{z}/{x}/{y}.png`` (``{-y}``: TMS row ``2**z - 1 - y``).
        zoom: the zoom level to read.
        cache_dir: where fetched tiles are kept (default ``$XDG_CACHE_HOME`` or ``~/.cache``,
            ``pureacl/tiles/<hash of the template>``).
        max_bytes: bound of the disk cache; past it the least recently used tiles are deleted.
        timeout_s: per request.
    A tile the server answers 404 (or 204) for is missing (``MapCoverageError`` when a patch needs it);
    any other failure (refused connection, timeout, 5xx, a body that is not an image) raises
    ``MapCoverageError`` and is not cached, so that a later patch tries again.
    """

    def __init__(self, template: str, zoom: int, cache_dir: str | Path | None = None,
                 max_bytes: int = DEFAULT_CACHE_BYTES, timeout_s: float = 10.0, cache_size: int = 256):
        if not is_url(template) or "{z}" not in template or "{x}" not in template or \
                ("{y}" not in template and "{-y}" not in template):
            raise ValueError(f"tile URL template needs http(s):// and {{z}}, {{x}}, {{y}} (or {{-y}}): {template}")
        self.template, self.path, self.zoom, self.cache_size = template, template, int(zoom), int(cache_size)
        self.timeout_s, self.max_bytes = float(timeout_s), int(max_bytes)
        self.cache_dir = Path(cache_dir) if cache_dir else _default_cache_dir(template)
        self.cache_dir.mkdir(parents=True, exist_ok=True)
        self._db = None
        self.fetched = 0  # tiles fetched over the network (diagnostics, tests)
        self._disk_bytes = sum(f.stat().st_size for f in self.cache_dir.rglob("*.tile"))

    def url(self, x: int, y: int) -> str:
        return (self.template.replace("{z}", str(self.zoom)).replace("{x}", str(x))
                .replace("{-y}", str((1 << self.zoom) - 1 - y)).replace("{y}", str(y)))

    def _read_tile(self, x: int, y: int) -> np.ndarray | None:
        f = self.cache_dir / str(self.zoom) / str(x) / f"{y}.tile"
        if f.exists():
            os.utime(f)  # recently used
            return _decode_tile(f.read_bytes(), str(f))
        data = self._fetch(x, y)
        if data is None:
            return None
        tile = _decode_tile(data, self.url(x, y))
        self._store(f, data)
        return tile

    def _fetch(self, x: int, y: int) -> bytes | None:
        url = self.url(x, y)
        req = urllib.request.Request(url, headers={"User-Agent": "pureacl-tiles/1"})
        try:
            with urllib.request.urlopen(req, timeout=self.timeout_s) as resp:
                if resp.status == 204:
                    return None
                data = resp.read(MAX_TILE_BYTES + 1)
        except urllib.error.HTTPError as e:
            if e.code == 404:
                return None
            raise MapCoverageError(f"tile server answered HTTP {e.code} for {url}") from None
        except (urllib.error.URLError, OSError) as e:  # refused, unreachable, timed out
            raise MapCoverageError(f"tile server unreachable for {url}: {e}") from None
        if len(data) > MAX_TILE_BYTES:
            raise MapCoverageError(f"tile {url} is larger than {MAX_TILE_BYTES} bytes")
        self.fetched += 1
        return data

    def _store(self, f: Path, data: bytes) -> None:
        f.parent.mkdir(parents=True, exist_ok=True)
        tmp = f.with_suffix(f".tmp{os.getpid()}")
        tmp.write_bytes(data)
        tmp.replace(f)  # atomic: a reader never sees half a tile
        self._disk_bytes += len(data)
        if self._disk_bytes > self.max_bytes:
            self._evict()

    def _evict(self) -> None:
        """Delete the least recently used tiles until the cache holds at most 90 % of ``max_bytes``."""
        files = sorted(self.cache_dir.rglob("*.tile"), key=lambda p: p.stat().st_mtime)
        total = sum(p.stat().st_size for p in files)
        for p in files:
            if total <= 0.9 * self.max_bytes:
                break
            size = p.stat().st_size
            p.unlink(missing_ok=True)
            total -= size
        self._disk_bytes = total

    def disk_bytes(self) -> int:
        """Bytes the disk cache holds now."""
        return self._disk_bytes


def _decode_tile(data: bytes, where: str) -> np.ndarray:
    bgr = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_COLOR)
    if bgr is None:
        raise MapCoverageError(f"tile {where} is not an image")
    return cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)


def _default_cache_dir(template: str) -> Path:
    base = Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache")
    return base / "pureacl" / "tiles" / hashlib.sha1(template.encode()).hexdigest()[:12]
