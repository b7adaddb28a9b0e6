import pytest

from pureacl.cli import main
from pureacl.config import ConfigError, dump_config, load_config, merge_strict, open_section, parse_overrides

DEFAULTS = {"lr": 1e-3, "model": {"width": 16, "levels": 3}, "name": "x"}


def test_overrides_nested_and_typed():
    conf = load_config(DEFAULTS, overrides=["lr=0.01", "model.width=32"])
    assert conf["lr"] == 0.01 and conf["model"] == {"width": 32, "levels": 3}
    assert DEFAULTS["model"]["width"] == 16  # defaults untouched


def test_unknown_key_raises():
    with pytest.raises(ConfigError, match="model.widht"):
        load_config(DEFAULTS, overrides=["model.widht=3"])
    with pytest.raises(ConfigError):
        parse_overrides(["nokeyvalue"])


def test_an_empty_section_has_no_keys_and_an_open_one_any():
    defaults = {"engine": {}, "extra": open_section(), "ckpt": None}
    with pytest.raises(ConfigError, match="'engine.lag_ss'"):  # a misspelt key under an empty default
        merge_strict(defaults, {"engine": {"lag_ss": 3}})
    conf = load_config(defaults, overrides=["extra.any.depth=1", "extra.other=2", "ckpt.x=1"])
    assert conf["extra"] == {"any": {"depth": 1}, "other": 2} and conf["ckpt"] == {"x": 1}
    assert merge_strict(conf, {"extra": {"any": {"more": 3}}})["extra"] == {"any": {"depth": 1, "more": 3}, "other": 2}


def test_open_sections_dump_and_pickle_as_plain_dicts(tmp_path):
    import pickle

    conf = load_config({"extra": open_section()}, overrides=["extra.a=1"])
    assert type(pickle.loads(pickle.dumps(conf))["extra"]) is dict  # checkpoints load with weights_only
    dump_config(conf, tmp_path / "c.yaml")
    assert load_config({"extra": open_section()}, tmp_path / "c.yaml") == {"extra": {"a": 1}}


def test_exponent_floats_without_a_dot_are_numbers(tmp_path):
    """YAML 1.2 floats (``2e-4``), which PyYAML's YAML 1.1 resolver leaves as strings."""
    conf = load_config(DEFAULTS, overrides=["lr=2e-4"])
    assert conf["lr"] == pytest.approx(2e-4) and isinstance(conf["lr"], float)
    assert parse_overrides(["a=1E5", "b=-3e-2", "c=[1e-3, 2]", "d=7", "e=1e", "f=.5"]) == {
        "a": 1e5, "b": -0.03, "c": [1e-3, 2], "d": 7, "e": "1e", "f": 0.5}
    p = tmp_path / "c.yaml"
    p.write_text("lr: 5e-4\n")
    assert load_config(DEFAULTS, p)["lr"] == pytest.approx(5e-4)
    import yaml

    assert yaml.safe_load("x: 2e-4")["x"] == "2e-4"  # PyYAML's own loader is left as it is


def test_yaml_file(tmp_path):
    p = tmp_path / "c.yaml"
    p.write_text("model:\n  levels: 2\n")
    assert load_config(DEFAULTS, p)["model"]["levels"] == 2


def test_cli_info_and_unknown(capsys):
    assert main(["info", "--json"]) == 0
    assert '"torch"' in capsys.readouterr().out
    assert main(["nosuchcommand"]) == 2


def test_merge_strict_checks_the_kind_of_each_value():
    from pureacl.config import merge_strict
    from pureacl.errors import ConfigError

    base = {"lag_s": 10.0, "iters": 20, "gate": True, "name": "x", "sub": {"a": 1}, "auto": None, "ls": [1, 2]}
    ok = merge_strict(base, {"lag_s": 5, "iters": 30, "gate": False, "auto": 3, "ls": 0.5, "sub": {"a": 2}})
    assert ok["lag_s"] == 5 and ok["gate"] is False and ok["sub"] == {"a": 2}
    assert merge_strict(base, {"lag_s": None})["lag_s"] is None          # null is always allowed
    for bad, where in (({"lag_s": "ten"}, "lag_s"), ({"gate": 1}, "gate"), ({"iters": True}, "iters"),
                       ({"sub": 3}, "sub")):
        with pytest.raises(ConfigError, match=where):
            merge_strict(base, bad)
