"""Configs: YAML files plus ``key=value`` command-line overrides, merged strictly into defaults.

A misspelt key raises :class:`~pureacl.errors.ConfigError` with its dotted path instead of being silently
ignored. Every section lists its keys; an empty dict is a section without keys. A section whose keys belong
to someone else (the overrides of another ``default_conf``, validated where they are used) is declared with
:func:`open_section`.

The library's configs are **structured**: a dataclass per section declares every key with its type and
default (``Literal`` for modes, ``X | None`` where null is allowed), :func:`structured` turns it into the
default :class:`Section`, and :func:`merge_strict` checks every value against the declared type, naming the
key's dotted path. A section stays a ``dict`` to read, so checkpoints and results hold plain dicts;
:func:`typed` gives the dataclass instance where attribute access reads better. In a plain-dict default
(no schema) a value's kind must match the default's, and a ``None`` default takes any value.
"""

from __future__ import annotations

import collections.abc
import copy
import dataclasses
import functools
import re
import types
import typing
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import yaml

from .errors import ConfigError
from .paths import CONFIG_DIR

__all__ = ["ConfigError", "OpenSection", "open_section", "Section", "structured", "typed", "schema_dict", "list_field",
           "merge_strict", "parse_overrides", "load_config", "load_yaml",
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
    if not isinstance(update, Mapping):
        raise ConfigError(f"config {'section ' + repr(path[:-1]) if path else 'root'} must be a mapping; "
                          f"got {type(update).__name__} {update!r}")
    out = copy.deepcopy(base) if isinstance(base, Section) else copy.deepcopy(dict(base))
    hints = _hints(base.schema) if isinstance(base, Section) else None
    for k, v in update.items():
        where = f"{path}{k}"
        if k not in out:
            raise ConfigError(f"unknown config key {where!r}; known: {sorted(out)}")
        if isinstance(out[k], OpenSection) and isinstance(v, Mapping):
            out[k] = OpenSection(_merge_open(out[k], v))
        elif isinstance(out[k], Mapping) and isinstance(v, Mapping):
            out[k] = merge_strict(out[k], v, where + ".")
        elif hints is not None:
            if isinstance(out[k], Mapping):
                raise ConfigError(f"config key {where!r} is a section; got {type(v).__name__} {v!r}")
            _check_hint(hints[k], v, where)
            out[k] = copy.deepcopy(v)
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


class _Loader(yaml.SafeLoader):
    """PyYAML's safe loader with YAML 1.2 floats: ``2e-4`` and ``1E5`` are numbers (YAML 1.1, which PyYAML
    follows, requires a dot and a signed exponent, so it reads them as strings)."""


_Loader.add_implicit_resolver(
    "tag:yaml.org,2002:float",
    re.compile(r"""^(?:[-+]?(?:[0-9][0-9_]*)\.[0-9_]*(?:[eE][-+]?[0-9]+)?
                   |[-+]?(?:[0-9][0-9_]*)(?:[eE][-+]?[0-9]+)
                   |\.[0-9_]+(?:[eE][-+]?[0-9]+)?
                   |[-+]?\.(?:inf|Inf|INF)
                   |\.(?:nan|NaN|NAN))$""", re.X),
    list("-+0123456789."))


def load_yaml(stream: Any) -> Any:
    """``yaml.safe_load`` with YAML 1.2 floats (``2e-4`` is a float): every config file and override."""
    return yaml.load(stream, Loader=_Loader)  # noqa: S506 - a SafeLoader subclass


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
        node[parts[-1]] = load_yaml(raw)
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
    conf = copy.deepcopy(defaults) if isinstance(defaults, Section) else copy.deepcopy(dict(defaults))
    if path is not None:
        with open(resolve_config_path(path)) as f:
            conf = merge_strict(conf, load_yaml(f) or {})
    return merge_strict(conf, parse_overrides(overrides))


def dump_config(conf: Mapping[str, Any], path: str | Path) -> None:
    with open(path, "w") as f:
        yaml.safe_dump(_plain(conf), f, sort_keys=False)


def _plain(value: Any) -> Any:
    """Nested mappings (open sections included) as plain dicts, which ``yaml.safe_dump`` writes."""
    if isinstance(value, Mapping):
        return {k: _plain(v) for k, v in value.items()}
    return [_plain(v) for v in value] if isinstance(value, list | tuple) else value


# ---------------------------------------------------------------------------------------------------------
# Structured configs: a dataclass declares every key of a section with its type and default.


class Section(dict):
    """A config section declared by a dataclass ``schema``: its keys are the schema's fields, and every
    value merged into it is checked against the field's type (``Literal`` choices, ``X | None``,
    ``list[float]``, nested sections...). It is a plain ``dict`` to read (``conf["optimizer"]["damping"]``),
    to compare and to serialise; copies keep the schema; pickled (checkpoints) it is a plain dict.

    Build one with :func:`structured`; :func:`merge_strict` uses the schema.
    """

    __slots__ = ("schema",)

    def __init__(self, data: Mapping[str, Any], schema: type):
        super().__init__(data)
        self.schema = schema

    def __copy__(self) -> Section:
        return Section(self, self.schema)

    def __deepcopy__(self, memo: dict) -> Section:
        return Section({k: copy.deepcopy(v, memo) for k, v in self.items()}, self.schema)

    def __reduce__(self):
        return dict, (dict(self),)


def list_field(*values: Any) -> Any:
    """A dataclass field whose default is a fresh list of ``values`` (``xs: list[float] = list_field(1.0, 2.0)``)."""
    return dataclasses.field(default_factory=lambda: list(values))


@functools.cache
def _hints(schema: type) -> dict[str, Any]:
    if not dataclasses.is_dataclass(schema):
        raise TypeError(f"{schema!r} is not a dataclass")
    return typing.get_type_hints(schema)


def structured(schema: type, **overrides: Any) -> Section:
    """The default section of a dataclass ``schema`` (an instance's values; nested dataclass fields become
    nested sections, ``dict[str, Any]`` fields open sections), with ``overrides`` merged strictly."""
    inst = schema()
    hints = _hints(schema)
    data: dict[str, Any] = {}
    for f in dataclasses.fields(schema):
        value = getattr(inst, f.name)
        if dataclasses.is_dataclass(value):
            data[f.name] = structured(type(value))
        elif _is_open(hints[f.name]):
            data[f.name] = OpenSection(value)
        else:
            data[f.name] = value
    out = Section(data, schema)
    return merge_strict(out, overrides) if overrides else out


def typed(conf: Mapping[str, Any], schema: type) -> Any:
    """``conf`` (a merged section of ``schema``) as an instance of the dataclass, nested sections included:
    attribute access with the declared types (``typed(conf, EngineConf).gps.gate_prob``)."""
    checked = merge_strict(structured(schema), conf)
    hints = _hints(schema)
    kwargs = {}
    for f in dataclasses.fields(schema):
        v = checked[f.name]
        kwargs[f.name] = typed(v, hints[f.name]) if isinstance(v, Section) else v
    return schema(**kwargs)


def schema_dict(conf: Mapping[str, Any]) -> dict:
    """The declared keys and types of a structured section, nested: ``{"mode": "Literal['dual', 'single']"}``
    (for docs and ``--help``)."""
    if not isinstance(conf, Section):
        return {}
    hints = _hints(conf.schema)
    return {k: schema_dict(v) if isinstance(v, Section) else _type_name(hints[k]) for k, v in conf.items()}


def _is_open(hint: Any) -> bool:
    origin = typing.get_origin(hint)
    return origin in (dict, Mapping, collections.abc.Mapping) and typing.get_args(hint)[1:] == (Any,)


def _type_name(hint: Any) -> str:
    if typing.get_origin(hint) is None and isinstance(hint, type):
        return hint.__name__
    return str(hint).replace("typing.", "")


def _check_hint(hint: Any, value: Any, where: str) -> None:
    """Raise :class:`ConfigError` naming ``where`` unless ``value`` is of the declared type ``hint``."""
    if not _matches(hint, value):
        raise ConfigError(f"config key {where!r} expects {_type_name(hint)}; got {type(value).__name__} "
                          f"{value!r}")


def _matches(hint: Any, value: Any) -> bool:
    if hint is Any:
        return True
    origin, args = typing.get_origin(hint), typing.get_args(hint)
    if origin is typing.Literal:
        return any(value == a and type(value) is type(a) for a in args)
    if origin in (typing.Union, types.UnionType):
        return any(_matches(a, value) for a in args)
    if hint is type(None):
        return value is None
    if hint is bool:
        return isinstance(value, bool)
    if hint is int:
        return isinstance(value, int) and not isinstance(value, bool)
    if hint is float:
        return isinstance(value, (int, float)) and not isinstance(value, bool)
    if hint is str:
        return isinstance(value, str)
    if origin in (list, tuple, collections.abc.Sequence):
        if not isinstance(value, (list, tuple)):
            return False
        if origin is tuple and args and args[-1] is not Ellipsis:
            return len(value) == len(args) and all(_matches(a, v) for a, v in zip(args, value))
        return all(_matches(args[0], v) for v in value) if args else True
    if origin in (dict, collections.abc.Mapping):
        return isinstance(value, Mapping) and all(_matches(args[1], v) for v in value.values())
    if dataclasses.is_dataclass(hint):
        return isinstance(value, Mapping)
    return isinstance(value, hint) if isinstance(hint, type) else True
