"""The service cuts satellite patches at the resolution its checkpoint was trained with."""

from __future__ import annotations

import pytest

from pureacl.model import PureACL, save_checkpoint
from service.localizer import patch_geometry
from service.settings import load_service_config

SMALL = {"backbone": {"encoder_channels": [8, 8, 16, 16]}}


@pytest.fixture()
def fine_checkpoint(tmp_path):
    return save_checkpoint(tmp_path / "fine.pt", PureACL(SMALL),
                           extra={"train_conf": {"data": {"conf": {"sat_size": 512, "sat_mpp": 0.16}}}})


def test_default_patch_is_the_checkpoints(fine_checkpoint):
    lc = load_service_config(update={"localizer": {"checkpoint": str(fine_checkpoint)}})["localizer"]
    assert lc["sat_size"] is None and lc["sat_mpp"] is None
    assert patch_geometry(lc, "surround") == (512, 0.16)


def test_configured_patch_wins_key_by_key(fine_checkpoint):
    lc = {"checkpoint": str(fine_checkpoint), "sat_size": 256, "sat_mpp": None}
    assert patch_geometry(lc, "surround") == (256, 0.16)
    assert patch_geometry({**lc, "sat_mpp": 0.32}, "surround") == (256, 0.32)


def test_bad_patch_is_a_clear_error(fine_checkpoint):
    with pytest.raises(ValueError, match="sat_mpp"):
        patch_geometry({"checkpoint": str(fine_checkpoint), "sat_size": 256, "sat_mpp": 0.0}, "front")
