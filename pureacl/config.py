"""Configs: YAML files plus ``key=value`` command-line overrides, merged strictly into defaults.

A misspelt key raises :class:`ConfigError` instead of being silently ignored.
"""

from __future__ import annotations

import copy
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import yaml

from .paths import CONFIG_DIR


class ConfigError(ValueError):
    """Unknown key or malformed override."""


def merge_strict(base: Mapping[str, Any], update: Mapping[str, Any], path: str = "") -> dict:
    """Recursively merge ``update`` into a copy of ``base``; unknown keys raise.

    A base value of ``None`` or an empty dict accepts any sub-keys.
    """
    out = copy.deepcopy(dict(base))
    for k, v in update.items():
        where = f"{path}{k}"
        if k not in out:
            raise ConfigError(f"unknown config key {where!r}; known: {sorted(out)}")
        if isinstance(out[k], Mapping) and out[k] and isinstance(v, Mapping):
            out[k] = merge_strict(out[k], v, where + ".")
        else:
            out[k] = copy.deepcopy(v)
    return out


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
        yaml.safe_dump(dict(conf), f, sort_keys=False)
