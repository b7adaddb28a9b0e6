"""benchmarks.per_place: model.* inference overrides as a nested model conf; anything else is refused."""

import pytest

from benchmarks.per_place import model_overrides


def test_model_overrides_nest_and_parse_values():
    got = model_overrides(["model.keypoints.num_per_camera=1024", "model.optimizer.basin.enabled=false"])
    assert got == {"keypoints": {"num_per_camera": 1024}, "optimizer": {"basin": {"enabled": False}}}


@pytest.mark.parametrize("item", ["data.truth=map", "model.keypoints", "keypoints.num_per_camera=3"])
def test_other_items_are_refused(item):
    with pytest.raises(SystemExit, match="model.key=value"):
        model_overrides([item])
