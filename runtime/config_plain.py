"""Config dataclasses <-> plain JSON dicts, and `section.field=value` assignments on those dicts.

The typed conversion every config (ModelConfig, TrainConfig and their parts) is saved and read
through: unknown and missing keys are refused, each value checked against its field's type, and
every error names where it was (`config.grid.pillar_size_m: expected a number`).
"""

from __future__ import annotations

import dataclasses
import json
import types
import typing

from .errors import AgoppError


def apply_assignments(d: dict, assignments: list[str], flag: str = "--set", noun: str = "config",
                      form: str = "section.field=value") -> dict:
    """Apply `section.field=value` assignments to a config's plain dict, in place (values parsed as
    JSON, else as strings): the one parser behind --set (ModelConfig) and --train-set (TrainConfig).
    flag, noun and form only word the errors ("--set 'x': no config field 'x'")."""
    for item in assignments:
        key, sep, raw = item.partition("=")
        if not sep:
            raise AgoppError(f"{flag} {item!r}: expected {form}")
        try:
            value = json.loads(raw)
        except json.JSONDecodeError:
            value = raw
        node, parts = d, key.split(".")
        for p in parts[:-1]:
            if not isinstance(node, dict) or not isinstance(node.get(p), dict):
                raise AgoppError(f"{flag} {item!r}: no {noun} section {p!r}")
            node = node[p]
        if parts[-1] not in node:
            raise AgoppError(f"{flag} {item!r}: no {noun} field {key!r}")
        node[parts[-1]] = value
    return d


def flatten_plain(d, prefix=""):
    """A plain config dict -> {"section.field": value}, lists of objects by index ("anchors.0.size_m")."""
    out = {}
    if isinstance(d, dict):
        for k, v in d.items():
            out.update(flatten_plain(v, f"{prefix}{k}."))
    elif isinstance(d, list) and d and isinstance(d[0], dict):
        for i, v in enumerate(d):
            out.update(flatten_plain(v, f"{prefix}{i}."))
    else:
        out[prefix[:-1]] = d
    return out


def to_plain(obj):
    """A config dataclass (ModelConfig, TrainConfig, their parts) -> plain dicts and lists for JSON."""
    if dataclasses.is_dataclass(obj):
        return {f.name: to_plain(getattr(obj, f.name)) for f in dataclasses.fields(obj)}
    if isinstance(obj, tuple):
        return [to_plain(v) for v in obj]
    return obj


def from_plain(cls, d, where: str):
    """Plain dict -> config dataclass `cls`, rejecting unknown and missing keys; `where` names the source."""
    if not isinstance(d, dict):
        raise AgoppError(f"{where}: expected an object for {cls.__name__}, got {type(d).__name__}")
    hints = typing.get_type_hints(cls)
    names = {f.name for f in dataclasses.fields(cls)}
    unknown = sorted(set(d) - names)
    missing = sorted(names - set(d) - set(getattr(cls, "ADDED_AFTER_FORMAT_1", ())))
    if unknown:
        raise AgoppError(f"{where}: unknown key(s) {unknown} in {cls.__name__}")
    if missing:
        raise AgoppError(f"{where}: missing key(s) {missing} in {cls.__name__}")
    kwargs = {name: _coerce(hints[name], d[name], f"{where}.{name}") for name in names if name in d}
    return cls(**kwargs)


def _coerce(tp, value, where: str):
    origin = typing.get_origin(tp)
    args = typing.get_args(tp)
    if dataclasses.is_dataclass(tp):
        return from_plain(tp, value, where)
    if origin in (typing.Union, types.UnionType):
        if value is None and type(None) in args:
            return None
        inner = [a for a in args if a is not type(None)]
        return _coerce(inner[0], value, where)
    if origin is tuple:
        if not isinstance(value, (list, tuple)):
            raise AgoppError(f"{where}: expected a list, got {value!r}")
        if len(args) == 2 and args[1] is Ellipsis:
            return tuple(_coerce(args[0], v, f"{where}[{i}]") for i, v in enumerate(value))
        if len(value) != len(args):
            raise AgoppError(f"{where}: expected {len(args)} values, got {len(value)}")
        return tuple(_coerce(a, v, f"{where}[{i}]") for i, (a, v) in enumerate(zip(args, value)))
    if tp is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise AgoppError(f"{where}: expected a number, got {value!r}")
        return float(value)
    if tp is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise AgoppError(f"{where}: expected an integer, got {value!r}")
        return value
    if tp is bool:
        if not isinstance(value, bool):
            raise AgoppError(f"{where}: expected true or false, got {value!r}")
        return value
    if tp is str:
        if not isinstance(value, str):
            raise AgoppError(f"{where}: expected a string, got {value!r}")
        return value
    raise TypeError(f"{where}: unsupported config type {tp}")
