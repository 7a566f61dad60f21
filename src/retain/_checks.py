"""Argument checks shared by every config and constructor: one wording for every error."""

from __future__ import annotations

import math
from typing import Any


def require_int(name: str, value: Any, least: int, most: int | None = None) -> int:
    """``value`` if it is an int (not a bool) in [least, most], else ValueError naming ``name``."""
    is_int = isinstance(value, int) and not isinstance(value, bool)
    if not is_int or value < least or (most is not None and value > most):
        bound = f">= {least}" if most is None else f"in {least}..{most}"
        raise ValueError(f"{name} must be an int {bound}, got {value!r}")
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
