import pytest

from pureacl.cli import main
from pureacl.config import ConfigError, load_config, parse_overrides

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


def test_yaml_file(tmp_path):
    p = tmp_path / "c.yaml"
    p.write_text("model:\n  levels: 2\n")
    assert load_config(DEFAULTS, p)["model"]["levels"] == 2


def test_cli_info_and_unknown(capsys):
    assert main(["info", "--json"]) == 0
    assert '"torch"' in capsys.readouterr().out
    assert main(["nosuchcommand"]) == 2
