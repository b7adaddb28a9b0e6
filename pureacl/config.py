"""Configs: YAML files plus ``key=value`` command-line overrides, merged strictly into defaults.

A misspelt key raises :class:`~pureacl.errors.ConfigError` with its dotted path instead of being silently
ignored. Every section lists its keys; an empty dict is a section without keys. A section whose keys belong
to someone else (the overrides of another ``default_conf``, validated where they are used) is declared with
:func:`open_section`; a ``None`` default takes any value.
"""

from __future__ import annotations

import copy
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import yaml

from .errors import ConfigError
from .paths import CONFIG_DIR

__all__ = ["ConfigError", "OpenSection", "open_section", "merge_strict", "parse_overrides", "load_config",
           "resolve_config_path", "dump_config"]


class OpenSection(dict):
    """A config section that takes any sub-keys (see :func:`open_section`). Merging keeps it open; copies stay
    open; pickled (checkpoints) and dumped (YAML) it is a plain dict."""

    def __copy__(self) -> OpenSection:
        return OpenSection(self)

    def __deepcopy__(self, memo: dict) -> OpenSection:
        return OpenSection(copy.deepcopy(dict(self), memo))

    def __reduce__(self):
        return dict, (dict(self),)


def open_section(**defaults: Any) -> OpenSection:
    """A default section whose keys are not listed here: e.g. ``"engine": open_section()`` for the overrides
    of ``fusion.engine.default_conf``, which the engine checks strictly when it is built."""
    return OpenSection(defaults)


def _merge_open(base: Mapping[str, Any], update: Mapping[str, Any]) -> dict:
    out = copy.deepcopy(dict(base))
    for k, v in update.items():
        both = isinstance(out.get(k), Mapping) and isinstance(v, Mapping)
        out[k] = _merge_open(out[k], v) if both else copy.deepcopy(v)
    return out


def merge_strict(base: Mapping[str, Any], update: Mapping[str, Any], path: str = "") -> dict:
    """Recursively merge ``update`` into a copy of ``base``; a key ``base`` does not have raises
    :class:`ConfigError` naming its dotted path (``path`` is the prefix of ``base``'s keys).

    A dict in ``base`` is merged key by key, an empty one included (it has no keys); an
    :class:`OpenSection` takes any sub-keys; any other value (``None`` too) is replaced.
    """
    out = copy.deepcopy(dict(base))
    for k, v in update.items():
        where = f"{path}{k}"
        if k not in out:
            raise ConfigError(f"unknown config key {where!r}; known: {sorted(out)}")
        if isinstance(out[k], OpenSection) and isinstance(v, Mapping):
            out[k] = OpenSection(_merge_open(out[k], v))
        elif isinstance(out[k], Mapping) and isinstance(v, Mapping):
            out[k] = merge_strict(out[k], v, where + ".")
        else:
            _check_type(out[k], v, where)
            out[k] = copy.deepcopy(v)
    return out


def _check_type(default: Any, value: Any, where: str) -> None:
    """The value's kind must match the default's: a section stays a section, a flag a bool, a number a number
    (an int where a float is expected is fine); None (null) is always allowed, lists and strings are not
    checked further."""
    if value is None or default is None:
        return
    if isinstance(default, Mapping):
        raise ConfigError(f"config key {where!r} is a section; got {type(value).__name__} {value!r}")
    if isinstance(default, bool):
        if not isinstance(value, bool):
            raise ConfigError(f"config key {where!r} expects true or false; got {value!r}")
    elif isinstance(default, (int, float)):
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ConfigError(f"config key {where!r} expects a number; got {type(value).__name__} {value!r}")


def parse_overrides(items: Sequence[str]) -> dict:
    """``["a.b=1", "c=[1,2]"]`` -> nested dict; values are parsed as YAML scalars/lists."""
    out: dict = {}
    for item in items:
        if "=" not in item:
            raise ConfigError(f"override {item!r} is not key=value")
        key, raw = item.split("=", 1)
        node = out
        parts = key.strip().split(".")
        for p in parts[:-1]:
            node = node.setdefault(p, {})
        node[parts[-1]] = yaml.safe_load(raw)
    return out


def resolve_config_path(name: str | Path) -> Path:
    """A path, or the name of a shipped config (``train_cpu`` -> ``pureacl/configs/train_cpu.yaml``)."""
    p = Path(name)
    if p.exists():
        return p
    shipped = CONFIG_DIR / (p.name if p.suffix else f"{p.name}.yaml")
    if shipped.exists():
        return shipped
    raise ConfigError(f"config {str(name)!r} not found (also looked in {CONFIG_DIR})")


def load_config(defaults: Mapping[str, Any], path: str | Path | None = None,
                overrides: Sequence[str] = ()) -> dict:
    """Defaults <- YAML file <- overrides, each merged strictly."""
    conf = copy.deepcopy(dict(defaults))
    if path is not None:
        with open(resolve_config_path(path)) as f:
            conf = merge_strict(conf, yaml.safe_load(f) or {})
    return merge_strict(conf, parse_overrides(overrides))


def dump_config(conf: Mapping[str, Any], path: str | Path) -> None:
    with open(path, "w") as f:
        yaml.safe_dump(_plain(conf), f, sort_keys=False)


def _plain(value: Any) -> Any:
    """Nested mappings (open sections included) as plain dicts, which ``yaml.safe_dump`` writes."""
    if isinstance(value, Mapping):
        return {k: _plain(v) for k, v in value.items()}
    return [_plain(v) for v in value] if isinstance(value, list | tuple) else value
