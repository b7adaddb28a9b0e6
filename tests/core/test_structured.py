"""Structured configs: dataclass-declared sections, type checks with the key's path, light schema modules."""

from __future__ import annotations

import copy
import pickle
import subprocess
import sys
from dataclasses import dataclass, field
from typing import Any, Literal

import pytest

from pureacl.config import ConfigError, Section, load_config, merge_strict, schema_dict, structured, typed


@dataclass
class _Inner:
    mode: Literal["a", "b"] = "a"
    xs: list[float] = field(default_factory=lambda: [1.0, 2.0])
    size: list[int] | None = None
    pair: tuple[int, int] = (1, 2)


@dataclass
class _Outer:
    inner: _Inner = field(default_factory=_Inner)
    extra: dict[str, Any] = field(default_factory=dict)
    n: int = 3
    x: float = 0.5
    name: str = "n"
    on: bool = False


def test_structured_defaults_are_dict_sections():
    d = structured(_Outer)
    assert isinstance(d, Section) and isinstance(d["inner"], Section) and d["inner"].schema is _Inner
    assert d == {"inner": {"mode": "a", "xs": [1.0, 2.0], "size": None, "pair": (1, 2)}, "extra": {}, "n": 3,
                 "x": 0.5, "name": "n", "on": False}
    assert type(pickle.loads(pickle.dumps(d))) is dict          # checkpoints hold plain dicts
    assert copy.deepcopy(d)["inner"].schema is _Inner           # copies keep the schema


@pytest.mark.parametrize("update, where", [
    ({"inner": {"mode": "c"}}, "inner.mode"),
    ({"inner": {"xs": [1, "x"]}}, "inner.xs"),
    ({"inner": {"size": [1.5]}}, "inner.size"),
    ({"inner": {"pair": [1, 2, 3]}}, "inner.pair"),
    ({"n": 2.5}, "n"), ({"n": True}, "n"), ({"x": "1"}, "x"), ({"name": 3}, "name"), ({"on": 1}, "on"),
    ({"inner": 3}, "inner"), ({"n": None}, "n"), ({"inner": {"moode": 1}}, "inner.moode"),
])
def test_wrong_values_name_their_path(update, where):
    with pytest.raises(ConfigError, match=f"'{where}'"):
        merge_strict(structured(_Outer), update)


def test_legal_values_merge_and_open_sections_take_any_key():
    d = merge_strict(structured(_Outer), {"inner": {"mode": "b", "size": [3, 4], "xs": [1, 2.5]}, "n": 4, "x": 2,
                                          "extra": {"any": {"deep": 1}}})
    assert d["inner"]["mode"] == "b" and d["inner"]["size"] == [3, 4] and d["x"] == 2
    assert d["extra"] == {"any": {"deep": 1}} and isinstance(d["inner"], Section)
    t = typed(d, _Outer)
    assert isinstance(t, _Outer) and isinstance(t.inner, _Inner) and t.inner.mode == "b" and t.n == 4
    assert schema_dict(d)["inner"]["mode"] == "Literal['a', 'b']"


def test_structured_overrides_are_checked():
    assert structured(_Outer, n=7)["n"] == 7
    with pytest.raises(ConfigError, match="'n'"):
        structured(_Outer, n="seven")


def test_library_engine_and_model_confs_are_structured():
    from fusion.drift import drift_conf
    from fusion.engine import default_conf
    from pureacl.model import PureACL

    for conf in (default_conf, drift_conf, PureACL.default_conf):
        assert isinstance(conf, Section)
    with pytest.raises(ConfigError, match="'mode'"):
        merge_strict(default_conf, {"mode": "sliding"})
    with pytest.raises(ConfigError, match="'visual.kernel'"):
        merge_strict(default_conf, {"visual": {"kernel": "tukey"}})
    with pytest.raises(ConfigError, match="'confidence.mode'"):
        PureACL({"confidence": {"mode": "triple"}})
    with pytest.raises(ConfigError, match="'optimizer.basin.max_points'"):
        merge_strict(PureACL.default_conf, {"optimizer": {"basin": {"max_points": 12.5}}})
    with pytest.raises(ConfigError, match="'engine'"):
        load_config(drift_conf, None, ["engine=3"])


def test_service_fusion_section_is_checked_against_the_engine_schema():
    from service.settings import load_service_config

    with pytest.raises(ConfigError, match="fusion.gps.gate_prob"):
        load_service_config(overrides=["fusion.gps.gate_prob=high"])
    assert load_service_config(overrides=["fusion.gps.gate_prob=0.99"])["fusion"]["gps"]["gate_prob"] == 0.99


def test_schema_modules_import_nothing_heavy():
    code = ("import sys, fusion.conf, pureacl.model.conf, service.settings; "
            "print(sorted(m for m in ('torch', 'gtsam', 'scipy', 'zenoh') if m in sys.modules))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "[]"


def test_load_config_keeps_the_top_level_schema(tmp_path):
    with pytest.raises(ConfigError, match="'n'"):
        load_config(structured(_Outer), None, ["n=2.5"])
    (tmp_path / "c.yaml").write_text("inner:\n  mode: b\nname: 7\n")
    with pytest.raises(ConfigError, match="'name'"):
        load_config(structured(_Outer), tmp_path / "c.yaml")
    assert isinstance(load_config(structured(_Outer), None, ["n=5"]), Section)
