"""Orthophoto reading, georeferencing into town ENU, masks and the 16-bit stretch (pureacl.sim.photo)."""

import numpy as np
import pytest
import rasterio
from rasterio.transform import from_origin
from rasterio.warp import transform

from pureacl.geometry import GeoOrigin
from pureacl.paths import orthophoto_dir
from pureacl.sim.photo import (
    PLACES,
    PlaceSpec,
    blank_mask,
    drivable,
    place_path,
    read_photo,
    stretch16,
    to_town_grid,
)


def write_tif(path, data: np.ndarray, crs: str, tf) -> None:
    """data [C, H, W]."""
    path.parent.mkdir(parents=True, exist_ok=True)
    with rasterio.open(path, "w", driver="GTiff", width=data.shape[2], height=data.shape[1], count=data.shape[0],
                       dtype=data.dtype, crs=crs, transform=tf) as ds:
        ds.write(data)


def textured(h: int, w: int, seed: int = 0) -> np.ndarray:
    return np.random.default_rng(seed).integers(40, 200, (3, h, w)).astype(np.uint8)


# One synthetic image per CRS kind of the shared folder: (crs, top-left x, y, pixel size x, y).
CRS_CASES = {
    "wgs84_nonsquare": ("EPSG:4326", 2.2811814, 48.9827709, 2.7e-6, 2.7e-6),  # 0.197 m E x 0.300 m N
    "web_mercator": ("EPSG:3857", 3628312.86, 39135.72, 0.0746, 0.0746),
    "utm14n": ("EPSG:26914", 617100.0, 3344400.0, 0.3, 0.3),
    "dutch_rd": ("EPSG:28992", 127375.0, 428250.0, 0.25, 0.25),
    "austria_mgi": ("EPSG:31256", -1750.0, 338800.0, 0.3, 0.3),
    "world_mercator": ("EPSG:3395", 13467532.0, 1632019.9, 0.1, 0.1),
}


@pytest.mark.parametrize("case", sorted(CRS_CASES))
def test_known_pixel_lands_at_its_enu(tmp_path, case):
    """A bright pixel's lon/lat (from the source georeference) lands at its ENU place in the town grid."""
    crs, x0, y0, sx, sy = CRS_CASES[case]
    h = w = 120
    data = np.full((3, h, w), 90, np.uint8)
    row, col = 30, 85
    data[:, row, col] = 255
    tf = from_origin(x0, y0, sx, sy)
    write_tif(tmp_path / "p" / "img.tif", data, crs, tf)
    spec = PlaceSpec("p", "img.tif", "test", "none", "none")
    mpp = 0.05
    src = read_photo(spec, tmp_path)
    r = to_town_grid(src, mpp)
    xs, ys = tf @ (col + 0.5, row + 0.5)
    lon, lat = transform(crs, "EPSG:4326", [xs], [ys])
    enu = r.origin.to_enu(lat[0], lon[0], r.origin.alt)[:2]
    bright = r.rgb[..., 0].astype(float) - 90
    bright[~r.valid] = 0
    ii, jj = np.nonzero(bright > 20)
    wgt = bright[ii, jj]
    found = r.px_to_enu(np.array([(jj * wgt).sum() / wgt.sum(), (ii * wgt).sum() / wgt.sum()]))
    assert np.linalg.norm(found - enu) < 0.1, (found, enu)
    # the footprint has the source's ground size (non-square pixels become a non-square footprint)
    lon_c, lat_c = transform(crs, "EPSG:4326", [x0, x0 + w * sx, x0], [y0, y0, y0 - h * sy])
    corners = r.origin.to_enu(np.array(lat_c), np.array(lon_c), 0.0)
    width_m, height_m = np.linalg.norm(corners[1] - corners[0]), np.linalg.norm(corners[2] - corners[0])
    cols = np.flatnonzero(r.valid.any(0))
    rows = np.flatnonzero(r.valid.any(1))
    assert abs((cols[-1] - cols[0] + 1) * mpp - width_m) < 2.5  # the 0.6-m eroded rim on both sides
    assert abs((rows[-1] - rows[0] + 1) * mpp - height_m) < 2.5


def test_nonsquare_degree_pixels_are_resampled_square(tmp_path):
    crs, x0, y0, sx, sy = CRS_CASES["wgs84_nonsquare"]
    write_tif(tmp_path / "p" / "img.tif", textured(100, 100), crs, from_origin(x0, y0, sx, sy))
    r = to_town_grid(read_photo(PlaceSpec("p", "img.tif", "t", "n", "n"), tmp_path), 0.1)
    cols = np.flatnonzero(r.valid.any(0))
    rows = np.flatnonzero(r.valid.any(1))
    w_m, h_m = (cols[-1] - cols[0] + 1) * 0.1, (rows[-1] - rows[0] + 1) * 0.1
    assert 19.7 - 1.5 < w_m < 19.7 + 0.3 and 30.0 - 1.5 < h_m < 30.0 + 0.3  # 100 x 0.197 m by 100 x 0.300 m


def test_round_trip_matches_geo_origin():
    """The local CRS is the ENU tangent plane: projecting lon/lat agrees with GeoOrigin.to_enu."""
    from pureacl.sim.photo import local_crs

    o = GeoOrigin(51.841033, 4.9881608, 0.0)
    lats = o.lat + np.array([-0.001, 0.0008, 0.0012])
    lons = o.lon + np.array([0.0015, -0.0011, 0.0003])
    x, y = transform("EPSG:4326", local_crs(o), list(lons), list(lats))
    enu = o.to_enu(lats, lons, 0.0)
    assert np.abs(np.stack([x, y], 1) - enu[:, :2]).max() < 0.01


def test_stretch16_maps_valid_percentiles_and_ignores_blank():
    rng = np.random.default_rng(0)
    bands = rng.integers(300, 1800, (3, 50, 60)).astype(np.uint16)
    bands[:, :, :10] = 0  # blank strip
    valid = bands.max(0) > 0
    out = stretch16(bands, valid)
    assert out.dtype == np.uint8
    for c in range(3):
        v = out[c][valid]
        assert np.percentile(v, 0.5) <= 2 and np.percentile(v, 99.5) >= 253
        assert np.median(v) > 80  # the blank zeros did not drag the low percentile down
    # monotone: a brighter DN never becomes darker
    flat = bands[0][valid]
    order = np.argsort(flat)
    assert (np.diff(out[0][valid][order].astype(int)) >= 0).all()


def test_16bit_file_is_stretched_and_blank_masked(tmp_path):
    data = np.random.default_rng(1).integers(200, 2047, (3, 80, 80)).astype(np.uint16)
    data[:, :, :20] = 0
    write_tif(tmp_path / "p" / "img.tif", data, "EPSG:26914", from_origin(617100.0, 3344400.0, 0.3, 0.3))
    src = read_photo(PlaceSpec("p", "img.tif", "t", "n", "n", stretch=True), tmp_path)
    assert src.rgb.dtype == np.uint8
    assert not src.valid[:, :20].any() and src.valid[:, 20:].all()
    assert src.rgb[:, 20:].max() == 255 and src.rgb[:, 20:].min() <= 2


def test_blank_mask_keeps_small_dark_spots():
    rgb = np.full((100, 100, 3), 120, np.uint8)
    rgb[:, :45] = 0  # nodata block
    rgb[70:73, 80:83] = 0  # a tyre-sized black spot
    m = blank_mask(rgb)
    assert m[:, :45].all() and not m[:, 45:].any()


def test_masks_exclude_blank_alpha_and_overlays(tmp_path):
    data = np.concatenate([textured(100, 100), np.full((1, 100, 100), 255, np.uint8)])
    data[3, :, 90:] = 0  # transparent (alpha) strip
    data[:3, 50:, :] = 0  # blank band at the bottom (blank areas are large: >= BLANK_OPEN_PX)
    write_tif(tmp_path / "p" / "img.tif", data, "EPSG:26914", from_origin(617100.0, 3344400.0, 0.3, 0.3))
    spec = PlaceSpec("p", "img.tif", "t", "n", "n", overlays=((10, 10, 30, 20),))
    src = read_photo(spec, tmp_path)
    assert not src.valid[:, 90:].any() and not src.valid[50:].any() and not src.valid[10:20, 10:30].any()
    assert src.valid[22:48, 35:88].all()
    r = to_town_grid(src, 0.1)
    # nothing of the masked source areas is valid after resampling: sample them through the georeference
    for col, row in ((95, 30), (50, 80), (20, 15)):
        x, y = src.transform @ (col + 0.5, row + 0.5)
        lon, lat = transform("EPSG:26914", "EPSG:4326", [x], [y])
        u, v = np.round(r.enu_to_px(r.origin.to_enu(lat[0], lon[0], 0.0)[:2])).astype(int)
        assert not r.valid[v, u]


def test_drivable_square_is_wholly_valid():
    rng = np.random.default_rng(2)
    valid = np.ones((60, 60), bool)
    valid[rng.integers(0, 60, 6), rng.integers(0, 60, 6)] = False
    valid[:, :5] = False
    d = drivable(valid, 1.0, 8.0)
    r = 8
    for i, j in zip(*np.nonzero(d)):
        assert i - r >= 0 and j - r >= 0 and valid[i - r:i + r + 1, j - r:j + r + 1].all()
    for i in range(r, 60 - r):
        for j in range(r, 60 - r):
            if valid[i - r:i + r + 1, j - r:j + r + 1].all():
                assert d[i, j]


needs_data = pytest.mark.skipif(not (orthophoto_dir() / "PROVENANCE.md").exists(),
                                reason="shared orthophotos not present (set PUREACL_ORTHOPHOTOS)")


@needs_data
def test_shared_16bit_vegas_tile_window():
    src = read_photo(PLACES["ramp-code-spacenet-vegas"], window=(0, 300, 200, 360))
    assert src.rgb.dtype == np.uint8 and src.rgb.shape == (60, 200, 3)
    assert not src.valid[:, :90].any()  # the left ~17 % of the tile is blank
    assert src.valid[:, 130:].mean() > 0.95 and 40 < np.median(src.rgb[:, 130:]) < 200


@needs_data
def test_shared_kampala_png_gets_its_web_mercator_crs():
    spec = PLACES["fair-utilities-kampala-oam"]
    src = read_photo(spec, window=(0, 0, 64, 64))
    assert src.crs.to_epsg() == 3857 and abs(src.transform.a - 0.0746455) < 1e-6
    assert place_path(spec).exists()
