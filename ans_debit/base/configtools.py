"""Generic tools for the nested, frozen config dataclasses: JSON round trips, dotted overrides, diffs.

A config is a tree of frozen dataclasses whose leaves are ``bool``, ``int``, ``float``, ``str`` or
``X | None`` of those. Dotted keys name leaves (``agent.switch.gate_m``).

- ``to_dict`` / ``from_dict``: the JSON form; ``from_dict`` is strict (unknown keys, missing sections and
  wrong types are errors naming the key), so a ``config.json`` reads back to exactly the config it holds.
- ``parse_value``: a command-line string to a leaf's type (``--set key=value``): ints refuse ``1.5``,
  floats refuse NaN and infinities, bools take true/false/yes/no/1/0, ``none``/``null`` sets an optional
  field to None.
- ``with_value``: a copy of the tree with one leaf replaced.
- ``first_difference``: the first dotted key (in declaration order) where two JSON forms differ.
"""

from __future__ import annotations

import dataclasses
import difflib
import math
import types
import typing
from functools import cache


class ConfigError(ValueError):
    """A bad key or value (the message names the key and says what is accepted)."""


_NONE_WORDS = ("none", "null")
_TRUE = ("true", "yes", "on", "1")
_FALSE = ("false", "no", "off", "0")


@cache
def _hints(cls) -> dict:
    return typing.get_type_hints(cls)


def _split_optional(tp) -> tuple[object, bool]:
    """(inner type, optional?) of ``X | None``."""
    origin = typing.get_origin(tp)
    if origin in (typing.Union, types.UnionType):
        args = [a for a in typing.get_args(tp) if a is not type(None)]
        if len(args) == 1:
            return args[0], True
    return tp, False


def leaves(cls, prefix: str = "") -> dict[str, object]:
    """Dotted key -> leaf type of every leaf of a config class, in declaration order."""
    out: dict[str, object] = {}
    for f in dataclasses.fields(cls):
        tp = _hints(cls)[f.name]
        key = f"{prefix}{f.name}"
        if dataclasses.is_dataclass(tp):
            out.update(leaves(tp, key + "."))
        else:
            out[key] = tp
    return out


def to_dict(cfg) -> dict:
    """The JSON form of a config tree (tuples become lists)."""
    return dataclasses.asdict(cfg)


_NAMES = {int: "an integer", float: "a number", bool: "true or false", str: "a string"}


def _type_name(tp) -> str:
    inner, opt = _split_optional(tp)
    name = _NAMES.get(inner, getattr(inner, "__name__", str(inner)))
    return f"{name} or none" if opt else name


def _check_json_leaf(value, tp, key: str):
    inner, opt = _split_optional(tp)
    if value is None:
        if opt:
            return None
        raise ConfigError(f"'{key}' must be {_type_name(tp)}, not null")
    if inner is bool:
        if isinstance(value, bool):
            return value
    elif inner is int:
        if isinstance(value, int) and not isinstance(value, bool):
            return value
    elif inner is float:
        if isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value):
            return float(value)
    elif inner is str:
        if isinstance(value, str):
            return value
    else:  # pragma: no cover - a config class with an unsupported leaf type is a programming error
        raise TypeError(f"unsupported config leaf type {tp!r} at '{key}'")
    raise ConfigError(f"'{key}' must be {_type_name(tp)}, not {value!r}")


def from_dict(cls, data, prefix: str = ""):
    """The config of class ``cls`` that ``data`` (its JSON form) describes; strict about keys and types."""
    if not isinstance(data, dict):
        raise ConfigError(f"'{prefix.rstrip('.') or 'config'}' must be a JSON object, not {type(data).__name__}")
    names = {f.name for f in dataclasses.fields(cls)}
    unknown = [k for k in data if k not in names]
    if unknown:
        raise ConfigError(_unknown_message(f"{prefix}{unknown[0]}", [f"{prefix}{n}" for n in names]))
    kw = {}
    for f in dataclasses.fields(cls):
        key = f"{prefix}{f.name}"
        tp = _hints(cls)[f.name]
        if f.name not in data:
            raise ConfigError(f"'{key}' is missing")
        if dataclasses.is_dataclass(tp):
            kw[f.name] = from_dict(tp, data[f.name], key + ".")
        else:
            kw[f.name] = _check_json_leaf(data[f.name], tp, key)
    return cls(**kw)


def _unknown_message(key: str, known: list[str]) -> str:
    near = difflib.get_close_matches(key, known, n=1, cutoff=0.6)
    hint = f"; did you mean '{near[0]}'?" if near else ""
    return f"unknown config key '{key}'{hint} ('ans-debit config --list' shows every key)"


def parse_value(text: str, tp, key: str):
    """A command-line string as a value of leaf type ``tp``."""
    inner, opt = _split_optional(tp)
    s = text.strip()
    if opt and s.lower() in _NONE_WORDS:
        return None
    try:
        if inner is bool:
            if s.lower() in _TRUE:
                return True
            if s.lower() in _FALSE:
                return False
            raise ValueError
        if inner is int:
            return int(s, 10)
        if inner is float:
            v = float(s)
            if math.isfinite(v):
                return v
        if inner is str:
            if not s:
                raise ValueError
            return s
    except ValueError:
        raise ConfigError(f"'{key}' takes {_type_name(tp)}, not '{text}'") from None
    if inner is float:
        raise ConfigError(f"'{key}' must be a finite number, not '{text}'")
    raise TypeError(f"unsupported config leaf type {tp!r} at '{key}'")  # pragma: no cover


def with_value(cfg, key: str, value):
    """A copy of ``cfg`` with the leaf at dotted ``key`` set to ``value``."""
    head, _, rest = key.partition(".")
    if rest:
        return dataclasses.replace(cfg, **{head: with_value(getattr(cfg, head), rest, value)})
    return dataclasses.replace(cfg, **{head: value})


def get_value(cfg, key: str):
    for part in key.split("."):
        cfg = getattr(cfg, part)
    return cfg


def apply_override(cfg, assignment: str):
    """``cfg`` with one ``dotted.key=value`` applied (type-checked against the dataclass)."""
    if "=" not in assignment:
        raise ConfigError(f"--set takes dotted.key=value (e.g. agent.switch.gate_m=1.0), not '{assignment}'")
    key, _, text = assignment.partition("=")
    key = key.strip()
    types_ = leaves(type(cfg))
    if key not in types_:
        sections = {k.rsplit(".", 1)[0] for k in types_ if "." in k}
        if key in sections:
            subkeys = [k for k in types_ if k.startswith(key + ".")]
            raise ConfigError(
                f"'{key}' is a section, not a value; set one of its keys, e.g. '{subkeys[0]}=...'"
                f" ({len(subkeys)} keys: 'ans-debit config --list')"
            )
        raise ConfigError(_unknown_message(key, list(types_)))
    return with_value(cfg, key, parse_value(text, types_[key], key))


def first_difference(
    old: dict, new: dict, prefix: str = "", added: dict | None = None
) -> tuple[str, object, object] | None:
    """(dotted key, old value, new value) of the first difference between two JSON forms, or None. ``added``
    maps dotted keys added to the format since ``old`` may have been written to the value a form without
    them meant: such a key absent from ``old`` is no difference while ``new`` has that value."""
    for k in list(new) + [k for k in old if k not in new]:
        a, b = old.get(k, "<missing>"), new.get(k, "<missing>")
        if a == "<missing>" and isinstance(b, dict) and added:  # a section added since: its leaves decide
            a = {}
        if isinstance(a, dict) and isinstance(b, dict):
            d = first_difference(a, b, f"{prefix}{k}.", added)
            if d is not None:
                return d
        elif a != b:
            if a == "<missing>" and added and f"{prefix}{k}" in added and added[f"{prefix}{k}"] == b:
                continue
            return (f"{prefix}{k}", a, b)
    return None
