"""Strict coercion of JSON / command-line values to a config field's annotated type.

The one type check of every config field of both packages (the generator's and the trainer's
configs go through :mod:`stillbox_gen.core.dataclass_io`, which calls :func:`coerce` with the
field's resolved type). What each type accepts:

- ``int``: an int, an integral float (``20.0``) or a string of one (``"20"``); never a bool;
- ``float``: an int, a float or a numeric string, that is finite (``Infinity`` / ``NaN`` and
  overflowing values are refused); never a bool;
- ``bool``: a bool, or one of the strings ``1 true yes on`` / ``0 false no off``; never a
  number;
- ``str``: a string only (a number or a list is not silently turned into one);
- ``str | None``: null, ``""`` / ``"none"`` (= None) or a string;
- ``tuple[T, ...]``: a list (or a comma / space separated string) of ``T``.

Errors are ``ValueError(<what was expected>)``; the caller adds the field name.
"""

from __future__ import annotations

import math
import types
import typing
from typing import Any

EXPECTED = {int: "an integer", float: "a finite number", str: "a string", bool: "a boolean"}
TRUE, FALSE = ("1", "true", "yes", "on"), ("0", "false", "no", "off")


def short(value: Any, limit: int = 60) -> str:
    """``repr(value)`` cut to ``limit`` characters (messages stay one short line)."""
    r = repr(value)
    return r if len(r) <= limit else r[: limit - 3] + "..."


def optional_of(tp: Any) -> Any | None:
    """``X`` for ``X | None`` / ``Optional[X]``, else None."""
    if typing.get_origin(tp) in (typing.Union, types.UnionType):
        args = [a for a in typing.get_args(tp) if a is not type(None)]
        if len(args) == 1 and len(typing.get_args(tp)) == 2:
            return args[0]
    return None


def expected(tp: Any) -> str:
    """What a value of type ``tp`` must be, in words ("a finite number", ...)."""
    if typing.get_origin(tp) is tuple:
        return f"a list of {expected(typing.get_args(tp)[0])}s"
    inner = optional_of(tp)
    if inner is not None:
        return f"{expected(inner)} or null"
    return EXPECTED.get(tp, getattr(tp, "__name__", str(tp)))


def coerce(value: Any, tp: Any) -> Any:
    """``value`` as type ``tp`` (``int``, ``tuple[float, float]``, ``str | None``, ...); types
    not listed in the module docstring are returned unchanged."""
    if typing.get_origin(tp) is tuple:
        inner = typing.get_args(tp)[0]
        if isinstance(value, str):
            value = [v for v in value.replace(",", " ").split() if v]
        if not isinstance(value, (list, tuple)):
            raise ValueError(expected(tp))
        try:
            return tuple(coerce(v, inner) for v in value)
        except ValueError:
            raise ValueError(expected(tp)) from None
    inner = optional_of(tp)
    if inner is not None:
        return None if value in (None, "", "none", "None") else coerce(value, inner)
    try:
        if tp is bool:
            return to_bool(value)
        if tp is int:
            return to_int(value)
        if tp is float:
            return to_float(value)
        if tp is str:
            return to_str(value)
    except (TypeError, ValueError, OverflowError):
        raise ValueError(expected(tp)) from None
    return value


def to_bool(value: Any) -> bool:
    """See the module docstring (TypeError / ValueError otherwise)."""
    if isinstance(value, str) and value.lower() in TRUE + FALSE:
        return value.lower() in TRUE
    if not isinstance(value, bool):
        raise TypeError(value)
    return value


def to_int(value: Any) -> int:
    """See the module docstring (TypeError / ValueError / OverflowError otherwise)."""
    if isinstance(value, bool) or not isinstance(value, (int, float, str)):
        raise TypeError(value)
    if isinstance(value, str):
        value = float(value) if any(c in value for c in ".eEinfINFnN") else int(value)
    if isinstance(value, float) and not value.is_integer():  # also inf / nan
        raise ValueError(value)
    return int(value)


def to_float(value: Any) -> float:
    """See the module docstring (TypeError / ValueError / OverflowError otherwise)."""
    if isinstance(value, bool) or not isinstance(value, (int, float, str)):
        raise TypeError(value)
    out = float(value)
    if not math.isfinite(out):
        raise ValueError(value)
    return out


def to_str(value: Any) -> str:
    if not isinstance(value, str):
        raise TypeError(value)
    return value
