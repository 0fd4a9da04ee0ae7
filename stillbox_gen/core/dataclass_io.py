"""Frozen config dataclasses <-> JSON-like dicts and command-line flags: the one engine behind
both configs (:mod:`stillbox_gen.core.config`, :mod:`trainer.config`) and both command lines.
stdlib only.

- :func:`option`: a field with ``help`` (and optional ``choices``) metadata, which flags and
  :func:`from_dict` use;
- :func:`from_dict` / :func:`to_dict`: nested dataclass fields (by annotation) recursively;
  values coerced strictly by :func:`stillbox_gen.core.coerce.coerce`;
- :func:`override`: a copy with dotted keys applied (``{"render.z_far": 600}``);
  :func:`deep_merge` lays a partial config dict over a whole one, :func:`parse_value` reads
  the value of a ``key=value`` item (``--set``, ``stream:`` specs), :func:`read_json_object`
  a config file;
- :func:`check_types`: the type check of a dataclass built in code (no coercion there);
- :func:`add_flags` / :func:`flag_values`: one ``--field-name`` flag per field.

Every problem is ``error(message)``, ``error`` being the caller's one-line exception class;
messages name the dotted key (``invalid value for render.z_far: inf (expected a finite
number)``, ``unknown config key 'train.max_stepz'``).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import types
import typing
from collections.abc import Callable
from dataclasses import field, fields
from pathlib import Path
from typing import Any

from .coerce import coerce, expected, optional_of, short

Error = Callable[[str], Exception]


def option(default: Any, help: str, choices: tuple | None = None, *, const: Any = None,
           negative: Any = None) -> Any:
    """A dataclass field with a default, a help text and optional allowed values.

    Flag forms (:func:`add_flags`): ``const`` lets the flag be given bare (``--x`` = ``--x
    CONST``); ``negative`` adds ``--no-x`` (= ``--x NEGATIVE``). Used by choice fields that
    replaced a boolean, so the old ``--x`` / ``--no-x`` keep their meaning."""
    if isinstance(default, (list, dict)):
        raise TypeError("mutable defaults are not allowed")
    meta: dict[str, Any] = {"help": help}
    if choices is not None:
        meta["choices"] = choices
    if const is not None:
        meta["const"] = const
    if negative is not None:
        meta["negative"] = negative
    return field(default=default, metadata=meta)


def hints(cls: type) -> dict[str, Any]:
    """Resolved field types of dataclass ``cls`` (annotations may be strings)."""
    return typing.get_type_hints(cls)


def to_dict(obj: Any) -> dict[str, Any]:
    """Plain dict of a dataclass, nested sections included (tuples stay tuples)."""
    return dataclasses.asdict(obj)


def from_dict(cls: type, data: Any, error: Error, prefix: str = "") -> Any:
    """Build dataclass ``cls`` from a JSON-like mapping: missing keys take their defaults,
    unknown keys, non-mapping sections and values of the wrong type raise ``error``, and so
    does a value outside a field's ``choices``. ``prefix`` is the dotted path of ``cls`` in
    the whole config (``"render."``), used in messages."""
    if not isinstance(data, dict):
        where = prefix.rstrip(".") or "config"
        raise error(f"{where} must be a mapping (JSON object), got {short(data)}")
    known = {f.name: f for f in fields(cls)}
    unknown = sorted(set(data) - set(known), key=str)
    if unknown:
        raise error(f"unknown config key {prefix + str(unknown[0])!r}")
    types_ = hints(cls)
    kwargs = {}
    for name, value in data.items():
        tp, key = types_[name], prefix + name
        if dataclasses.is_dataclass(tp):
            kwargs[name] = from_dict(tp, value, error, key + ".")
            continue
        try:
            kwargs[name] = coerce(value, tp)
        except ValueError as e:
            raise error(f"invalid value for {key}: {short(value)} (expected {e})") from None
        choices = known[name].metadata.get("choices")
        if choices and kwargs[name] not in choices:
            raise error(f"{key}={kwargs[name]!r}: choose from {choices}")
    return cls(**kwargs)


def override(obj: Any, dotted: dict[str, Any], error: Error) -> Any:
    """A copy of dataclass ``obj`` with ``{"trajectory.num_frames": 20, ...}`` applied; the
    values are coerced by :func:`from_dict`. A key that names no field (or a whole section)
    raises ``error``."""
    data = to_dict(obj)
    for key, value in dotted.items():
        node = data
        parts = key.split(".")
        for part in parts[:-1]:
            if not isinstance(node.get(part), dict):
                raise error(f"unknown config key {key!r}")
            node = node[part]
        if parts[-1] not in node or isinstance(node[parts[-1]], dict):
            raise error(f"unknown config key {key!r}")
        node[parts[-1]] = value
    return from_dict(type(obj), data, error)


def read_json_object(path: str | Path, what: str, error: Error) -> dict:
    """The JSON object in the file ``path``; ``error`` naming ``what`` and the file otherwise
    (missing, a directory, not UTF-8, not JSON, nested too deep, or not an object)."""
    try:
        data = json.loads(Path(path).read_text(encoding="utf-8"))
    except (OSError, ValueError, RecursionError) as e:  # ValueError: JSON and UTF-8 errors
        why = getattr(e, "strerror", None) or (str(e).splitlines() or [type(e).__name__])[0]
        raise error(f"cannot read {what} {path}: {why}") from None
    if not isinstance(data, dict):
        raise error(f"{what} {path} must hold a JSON object, not {type(data).__name__}")
    return data


def deep_merge(base: dict, extra: dict) -> dict:
    """``base`` with ``extra`` laid over it, nested dicts merged key by key (copies)."""
    out = dict(base)
    for k, v in extra.items():
        nested = isinstance(v, dict) and isinstance(out.get(k), dict)
        out[k] = deep_merge(out[k], v) if nested else v
    return out


def parse_value(text: str) -> Any:
    """A command-line value: JSON when it parses (``20``, ``[0, 0.3]``, ``true``), else the
    string itself (``lit``, ``10,20``)."""
    try:
        return json.loads(text)
    except json.JSONDecodeError:
        return text


def _type_ok(value: Any, tp: Any) -> bool:
    if typing.get_origin(tp) is tuple:
        inner = typing.get_args(tp)[0]
        return isinstance(value, tuple) and all(_type_ok(v, inner) for v in value)
    if typing.get_origin(tp) in (typing.Union, types.UnionType):
        return any(_type_ok(value, a) for a in typing.get_args(tp))
    if tp is type(None):
        return value is None
    if tp in (bool, str):
        return isinstance(value, tp)
    if isinstance(value, bool):
        return tp not in (int, float)
    if tp is int:
        return isinstance(value, int)
    if tp is float:  # a finite number (an int too large for a float is not)
        try:
            return isinstance(value, (int, float)) and math.isfinite(float(value))
        except OverflowError:
            return False
    return True


def check_types(obj: Any, prefix: str, error: Error) -> None:
    """``error`` naming the first field of dataclass ``obj`` whose value has the wrong type:
    an int field holds an int, a float field a finite number, a bool field a bool (never a
    bool taken as a number), a str field a string; tuples element-wise. Nested sections are
    checked too."""
    types_ = hints(type(obj))
    for f in fields(obj):
        value, tp = getattr(obj, f.name), types_[f.name]
        if dataclasses.is_dataclass(tp):
            check_types(value, f"{prefix}.{f.name}", error)
        elif not _type_ok(value, tp):
            raise error(f"{prefix}.{f.name}={value!r} is not {expected(tp)}")


# ----------------------------------------------------------------------------- flags


def flag_name(field_name: str) -> str:
    return "--" + field_name.replace("_", "-")


def add_flags(parser: argparse.ArgumentParser, cls: type, title: str,
              rename: dict[str, str] | None = None) -> None:
    """One flag per field of ``cls`` in an argument group ``title``; every default is None
    (= keep the config's value), so that a resumed or ``--config`` run can tell given flags
    from defaults. Booleans get ``--x`` / ``--no-x``; tuples take their length of values."""
    group = parser.add_argument_group(title)
    types_ = hints(cls)
    for f in fields(cls):
        name = (rename or {}).get(f.name, flag_name(f.name))
        tp = types_[f.name]
        help_ = f"{f.metadata.get('help', '')} (default: {f.default})"
        kw: dict[str, Any] = {"default": None, "dest": f"{title}.{f.name}", "help": help_}
        if tp is bool or optional_of(tp) is bool:  # `bool | None`: None = decided later
            group.add_argument(name, action=argparse.BooleanOptionalAction, **kw)
            continue
        if typing.get_origin(tp) is tuple:
            n = len(f.default) if isinstance(f.default, tuple) else "+"
            kw.update(nargs=n, type=typing.get_args(tp)[0])
        elif optional_of(tp) is not None:
            kw["type"] = optional_of(tp)
        else:
            kw["type"] = tp
        if "choices" in f.metadata:
            kw["choices"] = f.metadata["choices"]
        else:
            kw["metavar"] = "V" if typing.get_origin(tp) is tuple else f.name.upper()
        if "const" in f.metadata:
            kw.update(nargs="?", const=f.metadata["const"])
        group.add_argument(name, **kw)
        if "negative" in f.metadata:
            group.add_argument(f"--no-{name.removeprefix('--')}", dest=kw["dest"],
                               action="store_const", const=f.metadata["negative"],
                               help=f"= {name} {f.metadata['negative']}")


def flag_values(ns: argparse.Namespace, cls: type, title: str) -> dict[str, Any]:
    """The fields of ``cls`` given on the command line (see :func:`add_flags`)."""
    out = {}
    for f in fields(cls):
        v = getattr(ns, f"{title}.{f.name}", None)
        if v is not None:
            out[f.name] = tuple(v) if isinstance(v, list) else v
    return out
