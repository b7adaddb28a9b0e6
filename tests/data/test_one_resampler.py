"""One satellite resampler: the training loader's patch (cut from a KITTI satmap) and the service's
patch (cut from the XYZ tiles of the same simulated town) for the same pose are the same image, to
within interpolation noise."""

import copy

import numpy as np
import pytest

from pureacl.config import merge_strict
from pureacl.data.kitti import KittiCrossView
from pureacl.data.tiles import TileSource
from pureacl.sim.defaults import DEFAULT_CONF
from pureacl.sim.generate import generate

TINY = {
    "town": {"size_m": 200.0, "roads": {"grid": 2, "margin_m": 45.0}, "objects": {"building_tries": 200,
                                                                                    "park_trees": 10}},
    "drive": {"moving_cars": 1, "pedestrians": 1},
    "splits": {"train_towns": 1, "test_towns": 0, "drives_per_town": 1, "frames_per_drive": 3,
               "val_frames": 0, "same_area_frames": 0},
    "rig": "front",
}


@pytest.fixture(scope="module")
def root(tmp_path_factory):
    conf = merge_strict(copy.deepcopy(DEFAULT_CONF), TINY)
    return generate(conf, tmp_path_factory.mktemp("resampler"), progress=False)


def test_loader_patch_equals_service_patch(root):
    import json

    ds = KittiCrossView(root, "train", {"sat_size": 256, "sat_mpp": 0.32, "seed": 3})
    meta = json.loads(next((root / "logs").glob("*/meta.json")).read_text())
    tiles = TileSource(root / meta["tiles"]["folder"], int(meta["tiles"]["zoom"]))
    for i in range(len(ds)):
        s = ds[i]
        o = s["meta"]  # the sample's ENU origin is the initial position: the patch is centred there
        served, cam = tiles.patch(o["lat"], o["lon"], 256, 0.32)
        loader = (s["sat_image"].permute(1, 2, 0).numpy() * 255).astype(np.float64)
        diff = np.abs(loader - served.astype(np.float64))
        # measured 0.34 grey levels; a patch one pixel (0.32 m) off differs by ~3.8
        assert diff.mean() < 1.5, f"frame {i}: mean |difference| {diff.mean():.2f} grey levels"
        a, b = loader.ravel() - loader.mean(), served.ravel() - served.mean()
        assert (a @ b) / np.sqrt((a @ a) * (b @ b)) > 0.97
        assert np.allclose(cam.data[2:5].numpy(), s["sat_camera"].data[2:5].numpy(), atol=1e-5)
