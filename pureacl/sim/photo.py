"""Real aerial orthophotos as simulator ground planes: reading, masking and resampling into town ENU.

An orthophoto of the shared folder (``pureacl.paths.orthophoto_dir()``) is read with rasterio in
whatever CRS it comes in (EPSG:4326 with non-square pixels, Web-Mercator tiles with a ``.pgw``
world file, UTM, Dutch RD, Austrian MGI, World Mercator), 16-bit imagery is contrast-stretched,
and blank areas and burned-in overlays are masked. It is then resampled north-up onto the town
grid of :mod:`pureacl.sim.town` (pixel (i, j) centred at ``E = -L/2 + (j + 0.5) mpp``,
``N = L/2 - (i + 0.5) mpp``) of a local ENU frame whose origin is the centre of the image.

The local frame is the ellipsoidal orthographic projection on WGS 84 centred on the origin
(``+proj=ortho``), which is the local tangent plane: its (x, y) are the ENU east/north of a
point on the ellipsoid, the same as :meth:`pureacl.geometry.GeoOrigin.to_enu` up to millimetres
over a few hundred metres (``tests/sim/test_photo.py`` checks the round trip).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
import rasterio
from rasterio.crs import CRS
from rasterio.transform import from_origin
from rasterio.warp import Resampling, reproject, transform, transform_bounds

from ..geometry import GeoOrigin
from ..paths import orthophoto_dir

BLANK_LEVEL = 6  # a pixel whose channels are all <= this is blank (nodata, JPEG-blurred)
BLANK_OPEN_PX = 41  # blank areas are large: isolated dark pixels (shadows, tyres) stay valid


@dataclass(frozen=True)
class PlaceSpec:
    """One orthophoto of the shared folder and how to read it.

    ``overlays`` are ``(col0, row0, col1, row1)`` source-pixel rectangles of burned-in text or
    logos to mask; ``crs`` overrides a missing CRS (a PNG with only a world file).
    """

    name: str  # folder under the orthophoto root
    file: str
    place: str
    credit: str  # attribution as the license asks
    license: str
    crs: str | None = None
    stretch: bool = False  # 16-bit raw DN: percentile stretch to 8 bit
    gamma: float = 1.0  # tone curve applied to 8-bit values (< 1 brightens a dark image)
    overlays: tuple[tuple[int, int, int, int], ...] = ()


PLACES: dict[str, PlaceSpec] = {p.name: p for p in (
    PlaceSpec("apls-spacenet-paris", "RGB-PanSharpen_img1447.tif", "Paris suburbs (Val-d'Oise)",
              "SpaceNet (Maxar/DigitalGlobe WorldView-3), SpaceNet Partners, CC BY-SA 4.0", "CC BY-SA 4.0"),
    PlaceSpec("fair-utilities-kampala-oam", "DERIVED_mosaic_z21_x1238448-1238459_y1046528-1046535.png", "Kampala",
              "OpenAerialMap contributors (via hotosm/fAIr-utilities), CC BY 4.0", "CC BY 4.0", crs="EPSG:3857"),
    PlaceSpec("deeposlandia-inria-austin", "aerial_sample.tif", "Austin, Texas",
              "USGS orthoimagery (public domain), via the Inria Aerial Image Labeling dataset", "public domain"),
    PlaceSpec("deepforest-pdok-gorinchem", "test_tiled.tif", "Gorinchem, Netherlands",
              "Beeldmateriaal Nederland (PDOK Luchtfoto 25 cm, inferred), CC BY 4.0", "CC BY 4.0"),
    PlaceSpec("ramp-code-spacenet-vegas", "test_img.tif", "Las Vegas (west)",
              "SpaceNet (Maxar/DigitalGlobe WorldView-3), SpaceNet Partners, CC BY-SA 4.0", "CC BY-SA 4.0",
              stretch=True),
    PlaceSpec("weitsicht-vienna", "44_2_op_2023_30cm.tif", "Vienna (Schoenbrunn)",
              "Datenquelle: Stadt Wien - data.wien.gv.at (Orthofoto 2023, inferred), CC BY 4.0", "CC BY 4.0"),
    PlaceSpec("deepforest-oamtcd-manila", "5b90f92da0d7280005fab355_4310.tif", "Manila",
              "OpenAerialMap contributors via OAM-TCD (Restor/ETH), CC BY 4.0 (scene licence unchecked)",
              "CC BY 4.0"),
    PlaceSpec("apls-spacenet-vegas", "RGB-PanSharpen_AOI_2_Vegas_img0.tif", "North Las Vegas",
              "SpaceNet (Maxar/DigitalGlobe WorldView-3), SpaceNet Partners, CC BY-SA 4.0", "CC BY-SA 4.0",
              gamma=0.65, overlays=((600, 620, 720, 700),  # the black "Text" label near the centre
                        (0, 1165, 1300, 1300))),  # the "Imagery Courtesy of Maxar" banner and the logo
)}


@dataclass
class SourcePhoto:
    """An orthophoto as read: ``rgb [H, W, 3] uint8``, ``valid [H, W] bool``, its affine transform and CRS."""

    rgb: np.ndarray
    valid: np.ndarray
    transform: rasterio.Affine
    crs: CRS


@dataclass
class PhotoRaster:
    """An orthophoto on a town grid: ``rgb [n, n, 3] uint8``, ``valid [n, n] bool``, side ``size_m``."""

    origin: GeoOrigin
    size_m: float
    mpp: float
    rgb: np.ndarray
    valid: np.ndarray

    def enu_to_px(self, p: np.ndarray) -> np.ndarray:
        """[..., 2] ENU -> [..., 2] float raster (col, row)."""
        half = self.size_m / 2
        return np.stack([(p[..., 0] + half) / self.mpp - 0.5, (half - p[..., 1]) / self.mpp - 0.5], -1)

    def px_to_enu(self, uv: np.ndarray) -> np.ndarray:
        """[..., 2] raster (col, row) -> [..., 2] ENU."""
        half = self.size_m / 2
        return np.stack([-half + (uv[..., 0] + 0.5) * self.mpp, half - (uv[..., 1] + 0.5) * self.mpp], -1)


def place_path(spec: PlaceSpec, root: str | Path | None = None) -> Path:
    """The image file of ``spec`` under ``root`` (default :func:`pureacl.paths.orthophoto_dir`)."""
    return Path(root if root is not None else orthophoto_dir()) / spec.name / spec.file


def stretch16(bands: np.ndarray, valid: np.ndarray, lo: float = 0.5, hi: float = 99.5) -> np.ndarray:
    """Per-band percentile stretch of raw (e.g. 11-bit) DN to uint8 over the valid pixels.

    Args:
        bands: [C, H, W] integer; valid: [H, W] bool.
    Returns:
        [C, H, W] uint8 (``lo`` percentile -> 0, ``hi`` -> 255, a mild gamma lifts the shadows).
    """
    out = np.zeros(bands.shape, np.uint8)
    for c in range(bands.shape[0]):
        v = bands[c][valid].astype(np.float64)
        if v.size == 0:
            continue
        a, b = np.percentile(v, [lo, hi])
        x = np.clip((bands[c].astype(np.float64) - a) / max(b - a, 1e-9), 0, 1) ** (1 / 1.2)
        out[c] = np.round(x * 255).astype(np.uint8)
    return out


def blank_mask(rgb: np.ndarray, level: int = BLANK_LEVEL, open_px: int = BLANK_OPEN_PX) -> np.ndarray:
    """[H, W] bool: pixels of large near-black areas (nodata), ignoring small dark spots.

    Args:
        rgb: [H, W, 3] uint8.
    """
    raw = (rgb.max(-1) <= level).astype(np.uint8)
    k = cv2.getStructuringElement(cv2.MORPH_RECT, (open_px, open_px))
    return cv2.morphologyEx(raw, cv2.MORPH_OPEN, k).astype(bool)


def read_photo(spec: PlaceSpec, root: str | Path | None = None, window: tuple[int, int, int, int] | None = None
               ) -> SourcePhoto:
    """Read ``spec``'s image as 8-bit RGB with its validity mask, in its own CRS.

    Args:
        window: optional ``(col0, row0, col1, row1)`` source-pixel crop (for tests).
    """
    path = place_path(spec, root)
    with rasterio.open(path) as ds:
        win = None if window is None else rasterio.windows.Window(window[0], window[1], window[2] - window[0],
                                                                  window[3] - window[1])
        data = ds.read(window=win)
        tf = ds.transform if win is None else ds.window_transform(win)
        crs = ds.crs if ds.crs is not None else None
    if crs is None:
        if spec.crs is None:
            raise ValueError(f"{path} has no CRS and the place spec names none")
        crs = CRS.from_string(spec.crs)
    valid = np.ones(data.shape[1:], bool)
    if data.shape[0] == 4:
        valid &= data[3] > 0
    bands = data[:3]
    if spec.stretch or bands.dtype != np.uint8:
        valid &= bands.max(0) > 0
        bands = stretch16(bands, valid)
    rgb = np.ascontiguousarray(bands.transpose(1, 2, 0))
    valid &= ~blank_mask(rgb)
    if spec.gamma != 1.0:
        lut = np.round(255 * (np.arange(256) / 255) ** spec.gamma).astype(np.uint8)
        rgb = lut[rgb]
    c0, r0 = (0, 0) if window is None else window[:2]
    for a, b, c, d in spec.overlays:
        valid[max(b - r0, 0):max(d - r0, 0), max(a - c0, 0):max(c - c0, 0)] = False
    return SourcePhoto(rgb, valid, tf, crs)


def local_crs(origin: GeoOrigin) -> CRS:
    """The local tangent-plane (ENU east/north) CRS at ``origin``."""
    return CRS.from_proj4(f"+proj=ortho +lat_0={origin.lat:.9f} +lon_0={origin.lon:.9f} +datum=WGS84 "
                          "+x_0=0 +y_0=0 +units=m +no_defs")


def photo_origin(src: SourcePhoto) -> GeoOrigin:
    """The WGS 84 centre of the image's footprint (rounded to 1e-7 degrees), at altitude 0."""
    h, w = src.valid.shape
    return _footprint_centre(src.transform, src.crs, h, w)


def place_origin(spec: PlaceSpec, root: str | Path | None = None) -> GeoOrigin:
    """:func:`photo_origin` of a place from its georeference alone (no pixels are read)."""
    with rasterio.open(place_path(spec, root)) as ds:
        crs = ds.crs if ds.crs is not None else CRS.from_string(spec.crs)
        return _footprint_centre(ds.transform, crs, ds.height, ds.width)


def _footprint_centre(tf: rasterio.Affine, crs: CRS, h: int, w: int) -> GeoOrigin:
    x0, y0 = tf @ (0, 0)
    x1, y1 = tf @ (w, h)
    west, south, east, north = transform_bounds(crs, "EPSG:4326", min(x0, x1), min(y0, y1), max(x0, x1),
                                                max(y0, y1))
    return GeoOrigin(round((south + north) / 2, 7), round((west + east) / 2, 7), 0.0)


def _footprint_half(src: SourcePhoto, crs: CRS) -> float:
    h, w = src.valid.shape
    t = np.linspace(0, 1, 9)
    cols = np.concatenate([t * w, np.full(9, w), t[::-1] * w, np.zeros(9)])
    rows = np.concatenate([np.zeros(9), t * h, np.full(9, h), t[::-1] * h])
    xs, ys = src.transform @ (cols, rows)
    ex, ny = transform(src.crs, crs, list(xs), list(ys))
    return float(max(np.abs(ex).max(), np.abs(ny).max()))


def to_town_grid(src: SourcePhoto, mpp: float, margin_m: float = 0.0, origin: GeoOrigin | None = None,
                 multiple: int = 1) -> PhotoRaster:
    """Resample an orthophoto north-up onto a square town grid of ``mpp`` m/px around its centre.

    Pixels outside the footprint or masked in the source are invalid; their colour is a smooth
    continuation of the valid image (so ground views that look past the edge see no black).
    The side is a multiple of ``multiple`` pixels.
    """
    origin = origin or photo_origin(src)
    crs = local_crs(origin)
    half = _footprint_half(src, crs) + margin_m
    n = int(np.ceil(2 * half / mpp / multiple)) * multiple
    size = n * mpp
    dst_tf = from_origin(-size / 2, size / 2, mpp, mpp)
    rgb = np.zeros((3, n, n), np.uint8)
    reproject(np.ascontiguousarray(src.rgb.transpose(2, 0, 1)), rgb, src_transform=src.transform, src_crs=src.crs,
              dst_transform=dst_tf, dst_crs=crs, resampling=Resampling.bilinear)
    code = np.zeros((n, n), np.uint8)  # 0 outside the footprint, 1 masked, 3 valid
    reproject(src.valid.astype(np.uint8) * 2 + 1, code, src_transform=src.transform, src_crs=src.crs,
              dst_transform=dst_tf, dst_crs=crs, resampling=Resampling.nearest)
    valid = (code == 3).astype(np.uint8)
    edge = max(1, int(round(0.6 / mpp)))  # bilinear blends with the blank neighbours: drop a rim
    valid = cv2.erode(valid, np.ones((2 * edge + 1, 2 * edge + 1), np.uint8)).astype(bool)
    out = fill_invalid(np.ascontiguousarray(rgb.transpose(1, 2, 0)), valid)
    return PhotoRaster(origin, size, mpp, out, valid)


def fill_invalid(rgb: np.ndarray, valid: np.ndarray, coarse_px: int = 64) -> np.ndarray:
    """[H, W, 3] uint8 copy of ``rgb`` whose invalid pixels hold a smooth continuation of the valid ones."""
    h, w = valid.shape
    f = max(1, min(h, w) // coarse_px)
    small_v = cv2.resize(valid.astype(np.float32), (max(1, w // f), max(1, h // f)), interpolation=cv2.INTER_AREA)
    small_c = cv2.resize(rgb.astype(np.float32) * valid[..., None], (max(1, w // f), max(1, h // f)),
                         interpolation=cv2.INTER_AREA)
    mean = rgb[valid].mean(0) if valid.any() else np.full(3, 128.0)
    num, den = small_c, small_v
    for sigma in (1.0, 3.0, 9.0):
        num = num + cv2.GaussianBlur(small_c, (0, 0), sigma) * (den < 0.5)[..., None]
        den = den + cv2.GaussianBlur(small_v, (0, 0), sigma) * (den < 0.5)
    fill = np.where(den[..., None] > 1e-3, num / np.maximum(den, 1e-3)[..., None], mean)
    fill = cv2.GaussianBlur(fill.astype(np.float32), (0, 0), 1.5)
    big = cv2.resize(fill, (w, h), interpolation=cv2.INTER_LINEAR)
    return np.where(valid[..., None], rgb, np.clip(big, 0, 255).astype(np.uint8))


def drivable(valid: np.ndarray, mpp: float, half_m: float) -> np.ndarray:
    """[n, n] bool: raster points whose axis-aligned square of half side ``half_m`` is wholly valid."""
    r = int(np.ceil(half_m / mpp))
    inv = (~valid).astype(np.uint8)
    # a point is drivable when no invalid pixel lies within r in both axes: dilate the invalid set
    k = np.ones((1, 2 * r + 1), np.uint8)
    d = cv2.dilate(cv2.dilate(inv, k, borderType=cv2.BORDER_CONSTANT, borderValue=1), k.T,
                   borderType=cv2.BORDER_CONSTANT, borderValue=1)
    return d == 0
