"""Data-loading timings: KITTI samples (real images, synthetic tiles) and tile-source patches.

Run: ``.venv/bin/python -m benchmarks.bench_data`` (needs the KITTI raw sample for the real-image row).
"""

from __future__ import annotations

import tempfile
import time
from pathlib import Path

import numpy as np
import torch

from pureacl.data.kitti import KittiCrossView, KittiLayoutWriter, load_calib, raw_root, write_split
from pureacl.data.sample import read_rgb_uint8
from pureacl.data.tiles import TileSource, write_xyz_tiles
from pureacl.geometry import GeoOrigin, OrthoCamera, mercator_mpp
from pureacl.paths import kitti_sample_dir

DATE, DRIVE = "2011_09_26", "2011_09_26_drive_0009_sync"


def _time(fn, n: int) -> float:
    fn()
    t = time.perf_counter()
    for _ in range(n):
        fn()
    return (time.perf_counter() - t) / n * 1e3


def bench_kitti(tmp: Path) -> dict[str, float]:
    """A copy of real frames written through the layout writer with synthetic 1280 px tiles."""
    src = kitti_sample_dir()
    drive = raw_root(src) / DATE / DRIVE
    calib = load_calib(src / DATE)
    rng = np.random.default_rng(0)
    with KittiLayoutWriter(tmp, DATE, DRIVE, calib.K, calib.image_size, calib.T_cam2body(1.65)) as w:
        for i in range(4):
            oxts = np.array((drive / "oxts" / "data" / f"{i:010d}.txt").read_text().split(), float)
            tile = rng.integers(0, 256, (1280, 1280, 3), dtype=np.uint8)
            w.add_frame(i, read_rgb_uint8(drive / "image_02" / "data" / f"{i:010d}.png"), oxts, 1e9 + 0.1 * i, tile)
    write_split(tmp, "bench", [f"{DATE}/{DRIVE}/{i:010d}.png" for i in range(4)])
    ds = KittiCrossView(tmp, "bench", {"seed": 0})
    ds_small = KittiCrossView(tmp, "bench", {"seed": 0, "image_size": [621, 188]})
    return {"KITTI sample, 1242x375 + 1280 px tile -> 256 px patch (ms)": _time(lambda: ds[1], 10),
            "KITTI sample resized to 621x188 (ms)": _time(lambda: ds_small[1], 10)}


def bench_tiles(tmp: Path) -> dict[str, float]:
    origin = GeoOrigin(49.01, 8.43)
    cam = OrthoCamera.centred(1500, 1500, 0.2, 0.0, 0.0, dtype=torch.float64)
    raster = np.random.default_rng(1).integers(0, 256, (1500, 1500, 3), dtype=np.uint8)
    t = time.perf_counter()
    n = len(write_xyz_tiles(raster, cam, origin, 19, tmp / "xyz"))
    cut_ms = (time.perf_counter() - t) * 1e3
    src = TileSource(tmp / "xyz", 19)
    return {f"write_xyz_tiles 1500x1500 px raster -> {n} tiles (ms)": cut_ms,
            "TileSource.patch 256 px at 0.32 m/px, warm cache (ms)": _time(
                lambda: src.patch(49.01, 8.43, 256, 0.32, origin), 20),
            "TileSource.patch 512 px at native 0.196 m/px, warm cache (ms)": _time(
                lambda: src.patch(49.01, 8.43, 512, mercator_mpp(49.01, 19), origin), 10)}


def main() -> None:
    torch.set_num_threads(1)
    rows = {}
    with tempfile.TemporaryDirectory() as d:
        if (kitti_sample_dir() / DATE).is_dir():
            rows.update(bench_kitti(Path(d) / "kitti"))
        rows.update(bench_tiles(Path(d)))
    for k, v in rows.items():
        print(f"| {k} | {v:.1f} |")


if __name__ == "__main__":
    main()
