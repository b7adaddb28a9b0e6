"""Small, fast simulator fixtures shared by the sim tests."""

import copy

import pytest

from pureacl.config import merge_strict
from pureacl.sim.defaults import DEFAULT_CONF

SMALL = {
    "town": {"size_m": 160.0, "roads": {"grid": 3, "margin_m": 30.0}, "objects": {"building_tries": 200,
                                                                                    "park_trees": 10}},
    "drive": {"moving_cars": 4, "pedestrians": 6},
}


@pytest.fixture(scope="session")
def small_conf() -> dict:
    return merge_strict(copy.deepcopy(DEFAULT_CONF), SMALL)


@pytest.fixture(scope="session")
def small_town(small_conf):
    from pureacl.sim.generate import TownAssets

    return TownAssets(small_conf, 0)
