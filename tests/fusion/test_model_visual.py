"""``pureacl drift --visual model``: the real model on a simulator drive, with satellite patches cut
at the resolution the weights were trained with, and frames off the satellite map skipped."""

from __future__ import annotations

import copy
import logging

import numpy as np
import pytest

from fusion.drive import find_drive, read_drive
from fusion.model_visual import model_visual
from pureacl.config import merge_strict
from pureacl.data.tiles import MapCoverageError, TileSource
from pureacl.model import native_patch
from pureacl.sim.config import DEFAULT_CONF
from pureacl.sim.generate import generate

FRAMES = 6
SMALL_DRIVE = {
    "town": {"size_m": 200.0, "roads": {"grid": 2, "margin_m": 45.0}, "objects": {"building_tries": 200,
                                                                                    "park_trees": 10}},
    "drive": {"moving_cars": 2, "pedestrians": 2},
    "splits": {"train_towns": 1, "test_towns": 0, "drives_per_town": 1, "frames_per_drive": FRAMES,
               "val_frames": 0, "same_area_frames": 0},
    "write": {"kitti": False}, "rig": "front",
}


@pytest.fixture(scope="module")
def drive(tmp_path_factory):
    conf = merge_strict(copy.deepcopy(DEFAULT_CONF), SMALL_DRIVE)
    root = generate(conf, tmp_path_factory.mktemp("drive"), progress=False)
    return read_drive(find_drive(root))


@pytest.fixture()
def patch_calls(monkeypatch):
    calls = []
    real = TileSource.patch

    def recording(self, lat, lon, size_px, mpp, **kw):
        calls.append((size_px, mpp))
        return real(self, lat, lon, size_px, mpp, **kw)

    monkeypatch.setattr(TileSource, "patch", recording)
    return calls


def test_patches_at_the_weights_training_resolution(drive, patch_calls, shipped_front):
    out = model_visual(drive, {"weights": str(shipped_front)})
    assert [m["key"] for m in out] == list(range(FRAMES))
    assert set(patch_calls) == {native_patch(shipped_front)} == {(256, 0.32)}
    for m in out:
        assert np.isfinite(m["pose"]).all() and np.linalg.eigvalsh(m["cov_map"]).min() > 0
    gt = np.asarray(drive.gt_pose)[[m["key"] for m in out], :2]
    err = np.linalg.norm(np.stack([m["pose"][:2] for m in out]) - gt, axis=1)
    assert np.median(err) < 1.0  # from initial offsets of up to 5 m / 5 m (0.1-0.3 m when written)


def test_configured_patch_and_off_map_frames(drive, monkeypatch, patch_calls, shipped_front, caplog):
    real = TileSource.patch  # the recording wrapper

    def off_map_on_odd_calls(self, lat, lon, size_px, mpp, **kw):
        if len(patch_calls) % 2:
            patch_calls.append((size_px, mpp))
            raise MapCoverageError("no tiles here")
        return real(self, lat, lon, size_px, mpp, **kw)

    monkeypatch.setattr(TileSource, "patch", off_map_on_odd_calls)
    with caplog.at_level(logging.WARNING, logger="fusion.model_visual"):
        out = model_visual(drive, {"weights": str(shipped_front), "sat_size": 192})
    assert [m["key"] for m in out] == [0, 2, 4]
    assert set(patch_calls) == {(192, 0.32)}
    assert "skipped 3 of 6 frames" in caplog.text
