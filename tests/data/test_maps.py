"""Map sources: GeoTIFF in any CRS (synthetic rasters with known markers, the real orthophotos) and
an http(s) XYZ URL template against a local HTTP server on loopback (disk cache bounded)."""

from __future__ import annotations

import functools
import http.server
import os
import threading
from pathlib import Path

import numpy as np
import pytest
import torch

from pureacl.data.maps import GeoTiffSource, UrlTileSource, XyzSource, map_centre, open_map
from pureacl.data.tiles import MapCoverageError, TileSource, write_xyz_tiles
from pureacl.geometry import GeoOrigin, OrthoCamera
from pureacl.paths import orthophoto_dir

ORTHO = orthophoto_dir()
LAT0, LON0 = 48.137, 11.575


def _write_marked_geotiff(path: Path, crs: str, res=(0.25, 0.2), size=(800, 700), dtype="uint8", nodata_left=0):
    """A raster in ``crs`` with a bright disc at (LAT0, LON0) and a second one 20 m north of it."""
    import rasterio
    from rasterio.transform import from_origin
    from rasterio.warp import transform

    o = GeoOrigin(LAT0, LON0)
    lat_b, lon_b, _ = o.from_enu(0.0, 20.0)
    xs, ys = transform("EPSG:4326", crs, [LON0, float(lon_b)], [LAT0, float(lat_b)])
    w, h = size
    tf = from_origin(xs[0] - 0.5 * w * res[0], ys[0] + 0.4 * h * res[1], res[0], res[1])
    img = np.full((3, h, w), 40, np.float64)
    cols, rows = np.meshgrid(np.arange(w) + 0.5, np.arange(h) + 0.5)
    X, Y = tf @ (cols, rows)
    kx, ky = (74_400.0, 111_200.0) if crs == "EPSG:4326" else (1.0, 1.0)  # metres per CRS unit near 48 N
    for x, y, band in ((xs[0], ys[0], 0), (xs[1], ys[1], 1)):  # a red disc and a green one, 1.2 m radius
        img[band, np.hypot(kx * (X - x), ky * (Y - y)) < 1.2] = 250
    scale = 200 if dtype == "uint16" else 1
    mask = np.full((h, w), 255, np.uint8)
    mask[:, :nodata_left] = 0
    with rasterio.open(path, "w", driver="GTiff", width=w, height=h, count=3, dtype=dtype, crs=crs,
                       transform=tf) as ds:
        ds.write((img * scale).astype(dtype))
        if nodata_left:
            ds.write_mask(mask)
    return o


def _blob(patch: np.ndarray, band: int) -> np.ndarray:
    """(col, row) intensity-weighted centroid of the disc in one band."""
    w = np.clip(patch[..., band].astype(float) - 60, 0, None)
    r, c = np.nonzero(w)
    assert r.size > 0, f"no disc in band {band}"
    return np.array([np.average(c, weights=w[r, c]), np.average(r, weights=w[r, c])])


@pytest.mark.parametrize("crs,dtype", [("EPSG:32632", "uint8"), ("EPSG:31468", "uint16"), ("EPSG:4326", "uint8")])
def test_geotiff_patch_is_north_up_and_centred_in_any_crs(tmp_path, crs, dtype):
    res = (0.25, 0.2) if crs != "EPSG:4326" else (0.25 / 74_400, 0.2 / 111_200)  # degrees at 48 N
    o = _write_marked_geotiff(tmp_path / "m.tif", crs, res=res, dtype=dtype)
    src = open_map(tmp_path / "m.tif")
    assert isinstance(src, GeoTiffSource)
    S, mpp = 129, 0.5
    patch, cam = src.patch(LAT0, LON0, S, mpp, origin=o)
    assert patch.shape == (S, S, 3) and patch.dtype == np.uint8 and isinstance(cam, OrthoCamera)
    c = (S - 1) / 2
    a = _blob(patch, 0)
    np.testing.assert_allclose(a, [c, c], atol=0.6)
    b = _blob(patch, 1)  # 20 m north = 40 px up, same column
    np.testing.assert_allclose(b, [c, c - 20 / mpp], atol=0.6)
    uv = cam.world2image(torch.tensor([[0.0, 20.0]], dtype=torch.float64)).numpy()[0]
    np.testing.assert_allclose(uv, b, atol=0.6)
    with pytest.raises(MapCoverageError):
        src.patch(LAT0 + 0.01, LON0, S, mpp)
    src.close()


def test_geotiff_without_imagery_under_the_patch_is_a_coverage_error(tmp_path):
    _write_marked_geotiff(tmp_path / "m.tif", "EPSG:32632", nodata_left=300)
    src = GeoTiffSource(tmp_path / "m.tif")
    src.patch(LAT0, LON0, 64, 0.25)  # inside the imagery
    with pytest.raises(MapCoverageError, match="no imagery"):
        src.patch(LAT0, LON0, 256, 0.25)  # reaches into the masked band on the left


@pytest.mark.skipif(not ORTHO.is_dir(), reason=f"real orthophotos not found at {ORTHO}")
def test_real_orthophotos_in_their_own_crs():
    tifs = sorted(ORTHO.glob("*/*.tif"))
    assert len(tifs) >= 5
    for tif in tifs:
        src = open_map(tif)
        lat, lon = map_centre(src)
        patch, _ = src.patch(lat, lon, 256, 0.32)
        assert patch.shape == (256, 256, 3) and patch.dtype == np.uint8 and patch.std() > 5, tif.parent.name
        src.close()


class _Tiles(http.server.SimpleHTTPRequestHandler):
    hits: list[str] = []
    fail: set[str] = set()

    def do_GET(self):  # noqa: N802 - http.server's name
        type(self).hits.append(self.path)
        if self.path in type(self).fail:
            self.send_error(503)
            return
        super().do_GET()

    def log_message(self, *args):
        pass


@pytest.fixture
def tile_server(tmp_path):
    """An XYZ folder served over HTTP on 127.0.0.1 (fresh port), and that folder."""
    folder = tmp_path / "xyz"
    rng = np.random.default_rng(0)
    img = (rng.random((60, 60, 3)) * 255).astype(np.uint8).repeat(8, 0).repeat(8, 1)
    o = GeoOrigin(LAT0, LON0)
    cam = OrthoCamera.centred(480, 480, 0.3, 0.0, 0.0, dtype=torch.float64)
    write_xyz_tiles(img, cam, o, 19, folder)
    handler = type("Handler", (_Tiles,), {"hits": [], "fail": set()})
    server = http.server.ThreadingHTTPServer(("127.0.0.1", 0), functools.partial(handler, directory=str(folder)))
    t = threading.Thread(target=server.serve_forever, daemon=True)
    t.start()
    try:
        yield f"http://127.0.0.1:{server.server_address[1]}", folder, handler
    finally:
        server.shutdown()
        server.server_close()


def test_url_template_matches_the_folder_and_caches_on_disk(tile_server, tmp_path):
    base, folder, handler = tile_server
    url = base + "/{z}/{x}/{y}.png"
    src = open_map(url, zoom=19, cache_dir=tmp_path / "cache")
    assert isinstance(src, UrlTileSource)
    ref, ref_cam = XyzSource(folder, 19).patch(LAT0, LON0, 200, 0.3)
    got, cam = src.patch(LAT0, LON0, 200, 0.3)
    np.testing.assert_array_equal(got, ref)
    torch.testing.assert_close(cam.data, ref_cam.data)
    assert src.fetched > 0 and len(handler.hits) == src.fetched
    again = UrlTileSource(url, 19, tmp_path / "cache")  # a fresh process: served from the disk cache
    np.testing.assert_array_equal(again.patch(LAT0, LON0, 200, 0.3)[0], ref)
    assert again.fetched == 0
    with pytest.raises(MapCoverageError, match="missing"):  # 404 outside the folder
        src.patch(LAT0 + 0.01, LON0, 200, 0.3)


def test_fast_xyz_patch_matches_the_exact_per_pixel_cut(tile_server):
    """The coarse-grid geodesy of XyzSource cuts the same pixels as TileSource's per-pixel mapping."""
    _, folder, _ = tile_server
    assert isinstance(open_map(folder), XyzSource)  # zoom: the folder's highest level
    o = GeoOrigin(LAT0, LON0)
    for de, dn, mpp in ((0.0, 0.0, 0.3), (13.3, -7.1, 0.45), (-20.0, 25.0, 0.2)):
        lat, lon, _ = o.from_enu(de, dn)
        exact, cam_e = TileSource(folder, 19).patch(float(lat), float(lon), 128, mpp, origin=o)
        fast, cam_f = XyzSource(folder, 19).patch(float(lat), float(lon), 128, mpp, origin=o)
        torch.testing.assert_close(cam_f.data, cam_e.data)
        diff = np.abs(exact.astype(int) - fast)
        assert diff.max() <= 1 and np.mean(diff > 0) < 1e-3


def test_url_cache_is_bounded_and_failures_are_retried(tile_server, tmp_path):
    base, folder, handler = tile_server
    one_tile = max(f.stat().st_size for f in folder.rglob("*.png"))
    src = UrlTileSource(base + "/{z}/{x}/{y}.png", 19, tmp_path / "c", max_bytes=3 * one_tile)
    for de in range(0, 150, 30):
        lat, lon, _ = GeoOrigin(LAT0, LON0).from_enu(de - 60.0, 0.0)
        src.patch(float(lat), float(lon), 100, 0.3)
        assert src.disk_bytes() <= 3 * one_tile
    assert sum(f.stat().st_size for f in (tmp_path / "c").rglob("*.tile")) <= 3 * one_tile
    fresh = UrlTileSource(base + "/{z}/{x}/{y}.png", 19, tmp_path / "d")
    handler.fail.update(p for p in (f"/19/{x}/{y}.png" for x, y in _tiles_of(folder)))
    with pytest.raises(MapCoverageError, match="503"):
        fresh.patch(LAT0, LON0, 100, 0.3)
    handler.fail.clear()
    fresh.patch(LAT0, LON0, 100, 0.3)  # not cached as missing: the next patch fetches it


def _tiles_of(folder: Path) -> list[tuple[int, int]]:
    return [(int(f.parent.name), int(f.stem)) for f in (folder / "19").glob("*/*.png")]


def test_url_template_is_checked():
    with pytest.raises(ValueError):
        UrlTileSource("ftp://x/{z}/{x}/{y}.png", 19)
    with pytest.raises(ValueError):
        open_map("https://example.invalid/{z}/{x}/{y}.png")  # no zoom
