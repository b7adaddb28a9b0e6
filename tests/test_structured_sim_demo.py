"""The ``pureacl sim`` and ``pureacl demo`` configs are structured: dataclass schemas, typed values, light imports."""

import argparse
import copy
import subprocess
import sys
import typing

import pytest
import yaml

from pureacl.app.demo_conf import DEFAULT_CONF as DEMO_DEFAULT
from pureacl.app.demo_conf import DemoConf
from pureacl.config import ConfigError, OpenSection, Section, load_config, merge_strict, parse_overrides, typed
from pureacl.paths import CONFIG_DIR
from pureacl.sim.defaults import DEFAULT_CONF as SIM_DEFAULT
from pureacl.sim.defaults import Season, SimConf

SIM_YAMLS = ("sim_default", "sim_photo", "sim_photo_surround", "sim_surround")


def test_defaults_are_structured_sections_read_as_dicts():
    for conf, schema in ((SIM_DEFAULT, SimConf), (DEMO_DEFAULT, DemoConf)):
        assert isinstance(conf, Section) and isinstance(conf, dict) and conf.schema is schema
    assert isinstance(SIM_DEFAULT["town"]["roads"], Section)
    assert SIM_DEFAULT["town"]["roads"]["grid"] == 4 and SIM_DEFAULT["rig"] == "front" and SIM_DEFAULT["size"] is None
    assert SIM_DEFAULT["photo"]["camera"]["jpeg"] == [70, 95] and SIM_DEFAULT["splits"]["only"] is None
    assert DEMO_DEFAULT["sim"]["origin"] == {"lat": 48.95, "lon": 8.50}
    assert isinstance(DEMO_DEFAULT["sim"]["overrides"], OpenSection) and DEMO_DEFAULT["sim"]["overrides"] == {}
    assert isinstance(DEMO_DEFAULT["service"]["fusion"], OpenSection)
    assert DEMO_DEFAULT["service"]["fusion"] == {"mode": "full"}
    assert typed(SIM_DEFAULT, SimConf).town.roads.grid == 4
    assert typed(DEMO_DEFAULT, DemoConf).replay.encoding == "png"


def test_seasons_literal_names_the_simulators_seasons():
    from pureacl.sim.seasons import SEASONS

    assert set(typing.get_args(Season)) == set(SEASONS)
    for key in ("satellite", "drive"):
        assert set(SIM_DEFAULT[key]["seasons"]) <= set(SEASONS)


@pytest.mark.parametrize("name", SIM_YAMLS)
def test_shipped_sim_configs_load(name):
    conf = load_config(SIM_DEFAULT, name)
    with open(CONFIG_DIR / f"{name}.yaml") as f:
        raw = yaml.safe_load(f)
    assert merge_strict(SIM_DEFAULT, raw) == conf  # every value of the file checked against the schema
    assert conf["rig"] == raw["rig"] and conf["seed"] == raw["seed"]


def test_shipped_demo_config_loads():
    conf = load_config(DEMO_DEFAULT, "demo")
    with open(CONFIG_DIR / "demo.yaml") as f:
        raw = yaml.safe_load(f)
    assert merge_strict(DEMO_DEFAULT, raw) == conf
    assert conf["service"]["fusion"]["map_offset"] == {"enabled": True, "prior_sigma_m": 0.3}  # open section
    assert isinstance(conf["sim"], Section) and isinstance(conf["service"]["fusion"], OpenSection)


def test_ints_are_accepted_for_floats_and_null_where_declared():
    conf = load_config(SIM_DEFAULT, "sim_default", ["town.size_m=300", "origin.lat=49", "splits.only=[test2]",
                                                   "splits.test_drives_per_town=3", "photo.root=null"])
    assert conf["town"]["size_m"] == 300 and conf["splits"]["only"] == ["test2"]
    conf = load_config(DEMO_DEFAULT, "demo", ["sim.gps_rate_hz=10", "sim.frames=12", "replay.rate=0",
                                              "sim.size=320x96"])
    assert conf["sim"]["size"] == "320x96" and conf["replay"]["rate"] == 0


@pytest.mark.parametrize("override, where", [
    ("town.roads.grid=2.5", "town.roads.grid"),
    ("satellite.seasons=[summer, monsoon]", "satellite.seasons"),
    ("drive.moving_cars=many", "drive.moving_cars"),
    ("gps.jump_duration_s=2.0", "gps.jump_duration_s"),
    ("write.masks=1", "write.masks"),
    ("splits.only=test2", "splits.only"),
    ("splits.frames_per_drive=null", "splits.frames_per_drive"),
    ("photo.camera.jpeg=[70, 95.5]", "photo.camera.jpeg"),
    ("photo.places=austin", "photo.places"),
])
def test_sim_wrong_types_name_the_dotted_key(override, where):
    with pytest.raises(ConfigError, match=f"'{where}'"):
        load_config(SIM_DEFAULT, "sim_default", [override])


@pytest.mark.parametrize("override, where", [("rig=back", "rig"), ("seed=1.5", "seed"), ("size=320", "size")])
def test_sim_wrong_top_level_types_name_the_key(override, where):
    with pytest.raises(ConfigError, match=f"'{where}'"):
        merge_strict(SIM_DEFAULT, parse_overrides([override]))


@pytest.mark.parametrize("override, where", [("rig=back", "rig"), ("size=320", "size")])
def test_load_config_checks_top_level_keys_against_the_schema(override, where):
    with pytest.raises(ConfigError, match=f"'{where}'"):
        load_config(SIM_DEFAULT, "sim_default", [override])
    assert isinstance(load_config(SIM_DEFAULT, "sim_default"), Section)


@pytest.mark.parametrize("override, where", [
    ("replay.encoding=webp", "replay.encoding"),
    ("sim.frames=2.5", "sim.frames"),
    ("sim.origin.lat=north", "sim.origin.lat"),
    ("service.threads=two", "service.threads"),
    ("report.enabled=yes please", "report.enabled"),
    ("sim.overrides=3", "sim.overrides"),
])
def test_demo_wrong_types_name_the_dotted_key(override, where):
    with pytest.raises(ConfigError, match=f"'{where}'"):
        load_config(DEMO_DEFAULT, "demo", [override])


def test_sim_cli_flags_merge_into_the_structured_defaults():
    from pureacl.sim.cli import build_conf

    args = argparse.Namespace(config="sim_surround", towns=2, test_towns=1, frames_per_drive=5, rig="front",
                              seed=3, size="320x96", overrides=["town.roads.grid=2"])
    conf = build_conf(args)
    assert (conf["rig"], conf["size"], conf["seed"], conf["splits"]["train_towns"]) == ("front", "320x96", 3, 2)
    assert conf["town"]["roads"]["grid"] == 2
    with pytest.raises(ConfigError, match="'splits.train_towns'"):
        build_conf(argparse.Namespace(**{**vars(args), "overrides": ["splits.train_towns=2.5"]}))


def test_demo_module_exports_the_structured_defaults_and_tiny_fits_them():
    demo = pytest.importorskip("pureacl.app.demo")
    assert demo.DEFAULT_CONF is DEMO_DEFAULT
    tiny = merge_strict(copy.deepcopy(demo.DEFAULT_CONF), demo.TINY)
    assert tiny["sim"]["size"] == "160x48" and tiny["sim"]["overrides"]["town"]["roads"]["grid"] == 2
    sim = demo.sim_conf_of(tiny)  # the demo's town config is a checked `pureacl sim` config
    assert isinstance(sim, Section) and sim["town"]["size_m"] == 200.0 and sim["size"] == "160x48"


def test_schema_modules_import_no_torch():
    code = "import pureacl.sim.defaults, pureacl.app.demo_conf, sys; assert 'torch' not in sys.modules"
    subprocess.run([sys.executable, "-c", code], check=True)
