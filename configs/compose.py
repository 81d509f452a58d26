"""Compose YAML presets in order and check them against a typed dataclass schema.

A config is a tree of dataclasses. Presets are YAML files holding a partial tree; :func:`compose` merges them in the
order given (later wins) on top of the dataclass defaults, then :func:`from_dict` builds the typed object and names the
first bad key it meets (``unknown key 'train.lrr' (accepted: batch_size, epochs, lr)``).

Example (``Config`` a dataclass with a nested ``train: Train`` field)::

    cfg = compose(Config, ["configs/lifelong/base.yaml", {"train": {"epochs": 3}}], overrides=["train.lr=1e-3"])
"""

from __future__ import annotations

import dataclasses
import types
import typing
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any, Literal, TypeVar, Union, get_args, get_origin, get_type_hints

import yaml

from configs.errors import ConfigError

CONFIG_ROOT = Path(__file__).resolve().parent
T = TypeVar("T")


def yaml_problem(err: Exception) -> str:
    """A YAML parser error in one line: what is wrong and where (PyYAML's own message spans several lines)."""
    mark = getattr(err, "problem_mark", None)
    problem = getattr(err, "problem", None) or str(err).splitlines()[0]
    where = f" at line {mark.line + 1}, column {mark.column + 1}" if mark is not None else ""
    context = getattr(err, "context", None)
    return f"{problem}{where}" + (f" ({context})" if context else "")


def load_yaml(path: str | Path) -> dict[str, Any]:
    """Read one YAML preset.

    Args:
        path: the file.

    Returns:
        Its mapping (an empty file gives ``{}``).

    Raises:
        ConfigError: the file is missing, is not valid YAML, or does not hold a mapping.
    """
    path = Path(path)
    try:
        data = yaml.safe_load(path.read_text())
    except FileNotFoundError:
        raise ConfigError(f"config file {str(path)!r} does not exist") from None
    except yaml.YAMLError as err:
        raise ConfigError(f"config file {str(path)!r} is not valid YAML: {yaml_problem(err)}") from None
    if data is None:
        return {}
    if not isinstance(data, dict):
        raise ConfigError(f"config file {str(path)!r} must hold a mapping, got {type(data).__name__}")
    return data


def deep_merge(base: Mapping[str, Any], over: Mapping[str, Any]) -> dict[str, Any]:
    """Merge ``over`` into a copy of ``base``: nested mappings merge key by key, anything else is replaced."""
    out = dict(base)
    for key, value in over.items():
        if isinstance(value, Mapping) and isinstance(out.get(key), Mapping):
            out[key] = deep_merge(out[key], value)
        else:
            out[key] = value
    return out


def parse_overrides(items: Sequence[str]) -> dict[str, Any]:
    """Turn command-line ``key.sub=value`` items into a nested mapping; values are parsed as YAML scalars.

    Raises:
        ConfigError: an item has no ``=`` or an empty key.
    """
    out: dict[str, Any] = {}
    for item in items:
        key, sep, raw = item.partition("=")
        if not sep or not key.strip():
            raise ConfigError(f"override {item!r} must look like key.sub=value")
        try:
            value = yaml.safe_load(raw) if raw.strip() else ""
        except yaml.YAMLError:
            value = raw
        node = out
        parts = key.strip().split(".")
        for part in parts[:-1]:
            node = node.setdefault(part, {})
            if not isinstance(node, dict):
                raise ConfigError(f"override {item!r} conflicts with an earlier override of {part!r}")
        node[parts[-1]] = value
    return out


def _type_name(tp: Any) -> str:
    if get_origin(tp) is Literal:
        return " | ".join(repr(a) for a in get_args(tp))
    return getattr(tp, "__name__", str(tp))


def _convert(tp: Any, value: Any, where: str) -> Any:
    origin = get_origin(tp)
    if tp is Any:
        return value
    if dataclasses.is_dataclass(tp):
        if not isinstance(value, Mapping):
            raise ConfigError(f"config key {where!r} must be a mapping, got {value!r}")
        return from_dict(tp, value, where=where)
    if origin is Literal:
        if value not in get_args(tp):
            raise ConfigError(f"config key {where!r} must be one of {_type_name(tp)}, got {value!r}")
        return value
    if origin in (Union, types.UnionType):
        args = get_args(tp)
        if value is None and type(None) in args:
            return None
        errors = []
        for arg in args:
            if arg is type(None):
                continue
            try:
                return _convert(arg, value, where)
            except ConfigError as err:
                errors.append(str(err))
        raise ConfigError(errors[0] if len(errors) == 1 else f"config key {where!r} has a bad value {value!r}")
    if origin in (list, tuple, Sequence, typing.Sequence):
        if isinstance(value, str) or not isinstance(value, Sequence):
            raise ConfigError(f"config key {where!r} must be a list, got {value!r}")
        args = get_args(tp)
        item_tp = args[0] if args else Any
        items = [_convert(item_tp, v, f"{where}[{i}]") for i, v in enumerate(value)]
        return tuple(items) if origin is tuple else items
    if origin in (dict, Mapping):
        if not isinstance(value, Mapping):
            raise ConfigError(f"config key {where!r} must be a mapping, got {value!r}")
        return dict(value)
    if tp is bool:
        if not isinstance(value, bool):
            raise ConfigError(f"config key {where!r} must be true or false, got {value!r}")
        return value
    if tp is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(f"config key {where!r} must be an integer, got {value!r}")
        return value
    if tp is float:
        if isinstance(value, str):
            # YAML 1.1 reads 3e-4 (no dot) as a string; accept what Python reads as a number.
            try:
                value = float(value)
            except ValueError:
                pass
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ConfigError(f"config key {where!r} must be a number, got {value!r}")
        return float(value)
    if tp is str:
        if not isinstance(value, str):
            raise ConfigError(f"config key {where!r} must be a string, got {value!r}")
        return value
    return value


def from_dict(cls: type[T], data: Mapping[str, Any], *, where: str = "") -> T:
    """Build dataclass ``cls`` from a (partial) mapping, keeping defaults for missing keys.

    Args:
        cls: a dataclass type whose fields may themselves be dataclasses.
        data: the values to set.
        where: dotted prefix used in error messages.

    Returns:
        An instance of ``cls``.

    Raises:
        ConfigError: naming the dotted key that is unknown or holds a value of the wrong type.
    """
    hints = get_type_hints(cls)
    names = [f.name for f in dataclasses.fields(cls)]
    kwargs = {}
    for key, value in data.items():
        dotted = f"{where}.{key}" if where else str(key)
        if key not in names:
            raise ConfigError(f"unknown config key {dotted!r} (accepted here: {', '.join(names)})")
        kwargs[key] = _convert(hints[key], value, dotted)
    try:
        return cls(**kwargs)
    except (TypeError, ValueError) as err:
        raise ConfigError(f"config {where or cls.__name__!r}: {err}") from None


def to_dict(obj: Any) -> Any:
    """A dataclass tree as plain YAML-safe data (tuples become lists)."""
    if dataclasses.is_dataclass(obj):
        return {f.name: to_dict(getattr(obj, f.name)) for f in dataclasses.fields(obj)}
    if isinstance(obj, (list, tuple)):
        return [to_dict(v) for v in obj]
    if isinstance(obj, dict):
        return {k: to_dict(v) for k, v in obj.items()}
    return obj


def compose(
    cls: type[T],
    layers: Sequence[str | Path | Mapping[str, Any]],
    *,
    overrides: Sequence[str] = (),
) -> T:
    """Merge preset layers in order on top of the dataclass defaults, then apply ``key=value`` overrides.

    Args:
        cls: the config dataclass.
        layers: YAML files or mappings, earliest first; later layers win.
        overrides: command-line ``key.sub=value`` items, applied last.

    Returns:
        The typed, validated config.
    """
    merged: dict[str, Any] = {}
    for layer in layers:
        data = layer if isinstance(layer, Mapping) else load_yaml(layer)
        merged = deep_merge(merged, data)
    merged = deep_merge(merged, parse_overrides(overrides))
    return from_dict(cls, merged)
