"""Decoded tiles are kept in functools' LRU cache: bounded, most recently used kept, missing tiles too."""

import numpy as np
import torch

from pureacl.data.tiles import TileSource, write_xyz_tiles
from pureacl.geometry import GeoOrigin, OrthoCamera


def test_tile_cache_is_bounded_lru(tmp_path):
    origin = GeoOrigin(49.01, 8.43)
    cam = OrthoCamera.centred(400, 400, 0.2, 0.0, 0.0, dtype=torch.float64)
    written = write_xyz_tiles(np.full((400, 400, 3), 90, np.uint8), cam, origin, 19, tmp_path)
    src = TileSource(tmp_path, 19, cache_size=2)
    (x0, y0), (x1, y1), (x2, y2) = written[:3]
    assert src.tile(x0, y0) is src.tile(x0, y0)  # a hit returns the decoded array itself
    src.tile(x1, y1)
    src.tile(x2, y2)  # evicts (x0, y0), the least recently used
    info = src._tiles.cache_info()
    assert info.maxsize == 2 and info.currsize == 2 and info.hits == 1
    assert src.tile(-1, -1) is None and src.tile(-1, -1) is None and src._tiles.cache_info().hits == 2
