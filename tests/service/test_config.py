"""The service's typed config: every key known, misspellings named by path, the shipped YAML = the defaults."""

from __future__ import annotations

import ast
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

from pureacl.errors import ConfigError
from service.factories import default_localizer_factory
from service.settings import DEFAULT_CONFIG_PATH, default_service_conf, load_service_config

SERVICE = Path(__file__).resolve().parents[2] / "service"


@pytest.mark.parametrize("conf, path", [
    ({"ros2": {"topics": {"car1": {"gsp": "/car1/fix"}}}}, "ros2.topics.car1.gsp"),
    ({"vehicles": {"car1": {"calibrashun": "meta.json"}}}, "vehicles.car1.calibrashun"),
    ({"vehicles": {"car1": {"tiles": {"sorce": "tiles/"}}}}, "vehicles.car1.tiles.sorce"),
    ({"vehicle_defaults": {"orign": None}}, "vehicle_defaults.orign"),
    ({"zenoh": {"mdoe": "peer"}}, "zenoh.mdoe"),
    ({"fusion": {"lag_ss": 3.0}}, "fusion.lag_ss"),
    ({"fusion": {"gps": {"sigma_floor_mm": 1}}}, "fusion.gps.sigma_floor_mm"),
    ({"localizer": {"oracle": {"sigma": 1}}}, "localizer.oracle.sigma"),
])
def test_a_misspelt_key_is_an_error_with_its_path(conf, path):
    with pytest.raises(ConfigError, match=f"unknown config key '{path}'"):
        load_service_config(update=conf)


@pytest.mark.parametrize("override, path", [
    ("zenoh.mode=peeer", "zenoh.mode"), ("localizer.kind=orcale", "localizer.kind"),
    ("ros2.odom_form=twits", "ros2.odom_form"), ("sync.ring_size=two", "sync.ring_size"),
    ("journal.path=:memory:", "journal.path"), ("localizer.startup_prior.max_sigma_xy=2", "localizer.startup_prior"),
])
def test_a_bad_value_is_an_error_with_its_path(override, path):
    with pytest.raises(ConfigError, match=f"config key '{path}"):
        load_service_config(overrides=[override])


def test_the_shipped_yaml_spells_out_the_defaults():
    shipped = load_service_config(DEFAULT_CONFIG_PATH)
    defaults = default_service_conf()
    assert set(shipped) == set(defaults)
    assert {k: v for k, v in shipped.items() if k != "vehicles"} == {k: v for k, v in defaults.items()
                                                                      if k != "vehicles"}
    assert shipped["fusion"]["mode"] == "fixed_lag" and shipped["fusion"]["record"] is False


def test_vehicles_merge_over_vehicle_defaults(tmp_path):
    cfg = tmp_path / "s.yaml"
    cfg.write_text(yaml.safe_dump({"vehicle_defaults": {"tiles": {"source": "a", "zoom": 17}},
                                   "vehicles": {"car1": {"calibration": "c.yaml", "tiles": {"zoom": 18}}}}))
    car1 = load_service_config(cfg, ["ros2.topics.car1.gps=/car1/fix"])["vehicles"]["car1"]
    assert car1["calibration"] == "c.yaml" and car1["tiles"] == {"source": "a", "zoom": 18}


def test_ros_topics_are_typed():
    conf = load_service_config(update={"ros2": {"topics": {"car1": {"images": {"front": "/cam"}, "gps": "/fix"}}}})
    assert conf["ros2"]["topics"]["car1"] == {"images": {"front": "/cam"}, "gps": "/fix", "odom": None, "pose": None}


def test_importing_the_config_needs_no_gtsam():
    code = "import sys, service.settings; assert 'gtsam' not in sys.modules and 'torch' not in sys.modules"
    subprocess.run([sys.executable, "-c", code], check=True, timeout=120)


def test_the_service_does_not_import_the_test_doubles():
    for f in SERVICE.glob("*.py"):
        for node in ast.walk(ast.parse(f.read_text())):
            names = [a.name for a in node.names] if isinstance(node, ast.Import) else \
                [node.module or ""] if isinstance(node, ast.ImportFrom) else []
            assert not any(n.startswith("pureacl.app") for n in names), f"{f.name} imports {names}"


def test_the_oracle_is_injected_not_built_by_the_service():
    conf = load_service_config(overrides=["localizer.kind=oracle"])
    with pytest.raises(ConfigError, match="localizer_factory"):
        default_localizer_factory("car1", None, conf)
