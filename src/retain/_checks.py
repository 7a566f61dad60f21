"""Argument checks shared by every config and constructor: one wording for every error."""

from __future__ import annotations

import dataclasses
import difflib
import math
from collections.abc import Mapping
from typing import Any

import numpy as np


def did_you_mean(value: Any, names: Any) -> str:
    """ "; did you mean 'x'?" for the name of ``names`` closest to ``value`` (a name that ends
    with it, as gymnax/Pendulum-v1 for Pendulum-v1, first), or "" if none is close."""
    if not isinstance(value, str):
        return ""
    names = [str(n) for n in names]
    ends = [n for n in names if n.lower().endswith("/" + value.lower())]
    close = ends or difflib.get_close_matches(value, names, n=1, cutoff=0.6)
    return f" (did you mean {close[0]!r}?)" if close else ""


def require_int(name: str, value: Any, least: int, most: int | None = None) -> int:
    """``value`` if it is an int (not a bool) in [least, most], else ValueError naming ``name``."""
    is_int = isinstance(value, int) and not isinstance(value, bool)
    if not is_int or value < least or (most is not None and value > most):
        bound = f">= {least}" if most is None else f"in {least}..{most}"
        raise ValueError(f"{name} must be an int {bound}, got {value!r}")
    return value


def require_bool(name: str, value: Any) -> bool:
    """``value`` if it is True or False, else ValueError naming ``name``."""
    if not isinstance(value, bool):
        raise ValueError(f"{name} must be True or False, got {value!r}")
    return value


def require_number(
    name: str,
    value: Any,
    low: float = -math.inf,
    high: float = math.inf,
    *,
    open_low: bool = False,
    open_high: bool = False,
) -> float:
    """``value`` as a float if it is a finite real number in the interval, else ValueError.

    The interval is [low, high]; ``open_low`` / ``open_high`` exclude an end.
    """
    is_number = isinstance(value, int | float) and not isinstance(value, bool)
    ok = is_number and math.isfinite(value)
    if ok:
        ok = (value > low if open_low else value >= low) and (
            value < high if open_high else value <= high
        )
    if not ok:
        left = "(" if open_low or low == -math.inf else "["
        right = ")" if open_high or high == math.inf else "]"
        interval = f"{left}{low:g}, {high:g}{right}"
        raise ValueError(f"{name} must be a finite number in {interval}, got {value!r}")
    return float(value)


def require_positive(name: str, value: Any) -> float:
    """A finite number > 0."""
    return require_number(name, value, 0.0, open_low=True)


def require_real_array(value: Any, name: str, shape: tuple[int, ...]) -> np.ndarray:
    """``value`` as a finite float32 array of ``shape``, or ValueError naming the problem."""
    try:
        array = np.asarray(value)
    except (TypeError, ValueError) as error:
        raise ValueError(f"{name} must be an array of real numbers: {error}") from error
    if array.dtype == object or array.dtype.kind not in "fiu":
        raise ValueError(f"{name} must hold real numbers, got dtype {array.dtype}")
    if array.shape != shape:
        raise ValueError(f"{name} must have shape {shape}, got {array.shape}")
    with np.errstate(over="ignore", invalid="ignore"):
        as32 = array.astype(np.float32)
    if not np.all(np.isfinite(as32)):
        raise ValueError(f"{name} must be finite float32 values (no NaN/inf), got {array!r}")
    return as32


def require_flags(value: Any, name: str, shape: tuple[int, ...]) -> np.ndarray:
    """``value`` as a bool array of ``shape`` (booleans or 0/1), or ValueError naming it."""
    array = np.asarray(value)
    if array.dtype == object or array.dtype.kind not in "biuf":
        raise ValueError(f"{name} must be booleans, got dtype {array.dtype}")
    if array.shape != shape:
        raise ValueError(f"{name} must have shape {shape}, got {array.shape}")
    if array.dtype.kind != "b" and not np.all((array == 0) | (array == 1)):
        raise ValueError(f"{name} must be booleans (0/1), got {array!r}")
    return array.astype(bool)


def reset_options(options: Any, supported: tuple[str, ...]) -> dict[str, Any]:
    """``reset(options=...)`` as a dict, or ValueError if it is not a mapping of known keys."""
    if options is not None and not isinstance(options, Mapping):
        raise ValueError(f"options must be a mapping or None, got {type(options).__name__}")
    options = dict(options or {})
    unknown = set(options) - set(supported)
    if unknown:
        raise ValueError(
            f"unknown reset option(s) {sorted(unknown)}; supported: {sorted(supported)}"
        )
    return options


def refuse_ignored(config: Any, read_when: Mapping[str, tuple[str, Any]], choice: str) -> None:
    """ValueError naming every field of the dataclass ``config`` that is set away from its
    default although ``config`` never reads it: ``read_when`` maps a field to (which configs
    read it, a test of ``config``); ``choice`` says what ``config`` chose (for the message).
    Such a field would be silently ignored, and the run would be another experiment."""
    defaults = {f.name: f.default for f in dataclasses.fields(config)}
    ignored = [
        f"{name} (read only with {where}; its default is {defaults[name]!r})"
        for name, (where, reads) in read_when.items()
        if getattr(config, name) != defaults[name] and not reads(config)
    ]
    if ignored:
        raise ValueError(
            f"{choice} would ignore {', '.join(ignored)}: leave "
            f"{'it' if len(ignored) == 1 else 'them'} at the default, or choose what reads "
            f"{'it' if len(ignored) == 1 else 'them'}"
        )


def reset_unread(
    values: dict[str, Any],
    read_when: Mapping[str, tuple[str, Any]],
    defaults: Mapping[str, Any],
    keep: set[str],
) -> dict[str, Any]:
    """``values`` (a dataclass's fields as a dict) with every field that its choice never
    reads (``read_when``, as for :func:`refuse_ignored`) back at its default, except those in
    ``keep`` (set explicitly: those are refused, not reset). For a base config that another
    choice is laid over: a quick scale's ε decay does not apply to a linear schedule."""
    return {
        name: defaults[name]
        if name in read_when and name not in keep and not reads(read_when, name, values)
        else value
        for name, value in values.items()
    }


def reads(read_when: Mapping[str, tuple[str, Any]], name: str, values: Mapping[str, Any]) -> bool:
    """Whether a config with these field ``values`` reads field ``name`` (its test in
    ``read_when``, as for :func:`refuse_ignored`), asked of the values themselves: a config
    built from them would refuse what it ignores before it could be asked."""
    import types

    return bool(read_when[name][1](types.SimpleNamespace(**values)))
