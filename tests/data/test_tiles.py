"""XYZ / MBTiles tile source: cut a raster into tiles, read patches back, coverage errors."""

import numpy as np
import pytest
import torch

from pureacl.data.tiles import MapCoverageError, TileSource, ortho_from_top_left, write_mbtiles, write_xyz_tiles
from pureacl.geometry import GeoOrigin, OrthoCamera, mercator_mpp
from pureacl.geometry.geodesy import latlon_to_global_px

ORIGIN = GeoOrigin(49.01, 8.43)
ZOOM = 19  # 0.196 m/px at this latitude


@pytest.fixture(scope="module")
def tiles(tmp_path_factory, pattern):
    folder = tmp_path_factory.mktemp("xyz")
    cam = OrthoCamera.centred(700, 700, 0.2, 0.0, 0.0, dtype=torch.float64)  # 140 m square around ORIGIN
    uv = torch.stack(torch.meshgrid(torch.arange(700), torch.arange(700), indexing="xy"), -1).reshape(-1, 2).double()
    p = cam.image2world(uv).numpy()
    raster = np.round(pattern(p[:, 0], p[:, 1])).astype(np.uint8).reshape(700, 700, 3)
    written = write_xyz_tiles(raster, cam, ORIGIN, ZOOM, folder)
    return folder, written


def _pattern_error(img, cam, pattern):
    S = img.shape[0]
    uv = torch.stack(torch.meshgrid(torch.arange(S), torch.arange(S), indexing="xy"), -1).reshape(-1, 2).double()
    p = cam.image2world(uv).numpy()
    return np.abs(img.reshape(-1, 3).astype(float) - pattern(p[:, 0], p[:, 1]))


def test_tiles_written_on_the_mercator_grid(tiles):
    folder, written = tiles
    gx, gy = latlon_to_global_px(ORIGIN.lat, ORIGIN.lon, ZOOM)
    assert (int(gx // 256), int(gy // 256)) in written
    assert all((folder / str(ZOOM) / str(x) / f"{y}.png").exists() for x, y in written)
    assert 9 <= len(written) <= 16  # 140 m / (256 * 0.196 m) -> 3 to 4 tiles a side


@pytest.mark.parametrize("mpp", [0.2, 0.32])
def test_patch_round_trip(tiles, pattern, mpp):
    folder, _ = tiles
    src = TileSource(folder, ZOOM)
    other = GeoOrigin(49.0102, 8.4295)  # the camera refers to any ENU frame we choose
    lat, lon, _ = ORIGIN.from_enu(12.0, -7.5)
    img, cam = src.patch(float(lat), float(lon), 192, mpp, origin=other)
    assert img.shape == (192, 192, 3) and img.dtype == np.uint8
    # the patch centre is the requested point, expressed in the ENU frame of `other`
    np.testing.assert_allclose(cam.origin.numpy(), other.to_enu(lat, lon)[:2], atol=1e-9)
    # pixels compared with the pattern at the ENU(ORIGIN) point that each pixel images
    p_other = cam.image2world(torch.tensor([[0.0, 0.0], [191.0, 191.0]], dtype=torch.float64)).numpy()
    la, lo, _ = other.from_enu(p_other[:, 0], p_other[:, 1])
    np.testing.assert_allclose(ORIGIN.to_enu(la, lo)[:, :2],
                               p_other + ORIGIN.to_enu(other.lat, other.lon)[:2], atol=1e-3)
    shift = ORIGIN.to_enu(other.lat, other.lon)[:2]
    cam_origin = OrthoCamera(torch.cat([cam.data[:5], cam.data[5:] + torch.from_numpy(shift)]))
    err = _pattern_error(img, cam_origin, pattern)
    assert err.mean() < 1.5 and np.percentile(err, 99.9) < 6
    # a one-pixel (0.2 m) east error would show
    wrong = OrthoCamera(cam_origin.data + torch.tensor([0, 0, 0, 0, 0, 0.2, 0], dtype=torch.float64))
    assert _pattern_error(img, wrong, pattern).mean() > 4 * err.mean()


def test_cache_coverage_and_missing_tiles(tiles):
    folder, _ = tiles
    src = TileSource(folder, ZOOM, cache_size=4)
    assert src.covers(ORIGIN.lat, ORIGIN.lon, 40.0)
    assert not src.covers(ORIGIN.lat, ORIGIN.lon, 400.0)
    src.patch(ORIGIN.lat, ORIGIN.lon, 64, 0.2)
    assert src._tiles.cache_info().currsize <= 4
    lat, lon, _ = ORIGIN.from_enu(300.0, 0.0)
    with pytest.raises(MapCoverageError, match="missing"):
        src.patch(float(lat), float(lon), 64, 0.2)
    with pytest.raises(FileNotFoundError):
        TileSource(folder / "nope", ZOOM)


def test_mbtiles_reads_the_same_pixels(tiles, tmp_path):
    folder, written = tiles
    assert write_mbtiles(folder, ZOOM, tmp_path / "t.mbtiles") == len(written)
    a, ca = TileSource(folder, ZOOM).patch(ORIGIN.lat, ORIGIN.lon, 128, 0.25)
    b, cb = TileSource(tmp_path / "t.mbtiles", ZOOM).patch(ORIGIN.lat, ORIGIN.lon, 128, 0.25)
    np.testing.assert_array_equal(a, b)
    torch.testing.assert_close(ca.data, cb.data)


def test_top_left_raster(tmp_path):
    cam, origin = ortho_from_top_left(49.0, 8.4, mercator_mpp(49.0, ZOOM), 300, 200)
    raster = np.zeros((200, 300, 3), np.uint8)
    raster[100:110, 150:160] = 255  # a white square 150..159 px east, 100..109 px south of the corner
    write_xyz_tiles(raster, cam, origin, ZOOM, tmp_path)
    centre = cam.image2world(torch.tensor([[154.5, 104.5]], dtype=torch.float64))[0].numpy()
    lat, lon, _ = origin.from_enu(*centre)
    img, pc = TileSource(tmp_path, ZOOM).patch(float(lat), float(lon), 21, cam.mpp.item(), origin=origin)
    assert img[10, 10].min() > 200 and img[10, 1].max() < 60 and img[1, 10].max() < 60


def test_missing_fill_for_overview_plots(tiles):
    """Off-map patches raise by default; with ``missing_fill`` the gap is filled, the map kept."""
    src = TileSource(tiles[0], ZOOM)
    far_lat, far_lon = ORIGIN.lat + 0.05, ORIGIN.lon
    with pytest.raises(MapCoverageError):
        src.patch(far_lat, far_lon, 64, 0.5)
    img, _ = src.patch(far_lat, far_lon, 64, 0.5, missing_fill=200)
    assert (img == 200).all()
