"""``Box(low, high)``: an axis-aligned box, and the one map between it and [-1, 1].

The environment normalizes network inputs with it, the KDE maps state-action vectors into
eq. 7's normalized coordinates with it, the hypothetical writer draws from it, diagnostics grid
it, and the SB3 buffers build their KDE bounds from it. Bounds are validated once, here.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Iterable
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

Array = jax.Array

__all__ = ["Box"]


def _bounds(value: Any, what: str, side: str) -> tuple[float, ...]:
    try:
        bounds = tuple(float(v) for v in np.ravel(np.asarray(value, dtype=object)))
    except (TypeError, ValueError) as error:
        raise ValueError(f"{what} {side} must be a sequence of numbers, got {value!r}") from error
    if not bounds:
        raise ValueError(f"{what} {side} must give at least one bound")
    return bounds


@dataclasses.dataclass(frozen=True)
class Box:
    """The box low_d <= x_d <= high_d, d = 0..D-1 (finite, low < high in every dimension).

    Frozen and hashable, so it can be part of a static ``jit`` argument. Construct it with
    :meth:`of` to get errors that name what the box is for.
    """

    low: tuple[float, ...]
    high: tuple[float, ...]

    def __post_init__(self) -> None:
        self._validate("Box")

    @classmethod
    def of(cls, low: Any, high: Any, what: str = "Box") -> Box:
        """``Box(low, high)``; ValueError naming ``what`` (e.g. "KDE") if the bounds are not
        two equally long sequences of finite numbers with low < high everywhere."""
        box = object.__new__(cls)
        object.__setattr__(box, "low", _bounds(low, what, "low"))
        object.__setattr__(box, "high", _bounds(high, what, "high"))
        box._validate(what)
        return box

    def _validate(self, what: str) -> None:
        low, high = _bounds(self.low, what, "low"), _bounds(self.high, what, "high")
        if len(low) != len(high):
            raise ValueError(f"{what} low and high differ in length: {len(low)} vs {len(high)}")
        infinite = [d for d, v in enumerate(low + high) if not math.isfinite(v)]
        if infinite:
            dims = sorted({d % len(low) for d in infinite})
            raise ValueError(f"{what} bounds must be finite; not so in dimension(s) {dims}")
        bad = [d for d, (lo, hi) in enumerate(zip(low, high, strict=True)) if not lo < hi]
        if bad:
            raise ValueError(f"{what} needs low < high in every dimension; not so in {bad}")
        object.__setattr__(self, "low", low)
        object.__setattr__(self, "high", high)

    @property
    def dim(self) -> int:
        """Number of dimensions D."""
        return len(self.low)

    def __add__(self, other: Box) -> Box:
        """The product box: this box's dimensions, then ``other``'s."""
        if not isinstance(other, Box):
            return NotImplemented
        return Box(self.low + other.low, self.high + other.high)

    @property
    def centre(self) -> tuple[float, ...]:
        """(low + high) / 2 per dimension."""
        return tuple((lo + hi) / 2 for lo, hi in zip(self.low, self.high, strict=True))

    @property
    def half_width_inverse(self) -> tuple[float, ...]:
        """2 / (high - low) per dimension."""
        return tuple(2 / (hi - lo) for lo, hi in zip(self.low, self.high, strict=True))

    def normalize(self, x: Any) -> Any:
        """Map the box to [-1, 1]: 2 (x - low) / (high - low) - 1. Shape (..., D) -> (..., D).

        numpy in, numpy out (float64); a JAX array keeps its dtype.
        """
        if isinstance(x, jax.Array):
            low = jnp.asarray(self.low, dtype=jnp.result_type(x))
            high = jnp.asarray(self.high, dtype=low.dtype)
        else:
            x = np.asarray(x, dtype=np.float64)
            low, high = np.asarray(self.low), np.asarray(self.high)
        return 2.0 * (x - low) / (high - low) - 1.0

    def normalize_exact(self, x: Array, dtype: Any) -> Array:
        """The same map as :meth:`normalize`, computed as (x - centre) * (2 / (high - low)) in
        ``dtype`` with both constants precomputed: no division and no multiply-add a compiler
        could contract, so every compiled path gives the same bits. Shape (..., D)."""
        centre = jnp.asarray(self.centre, dtype)
        scale = jnp.asarray(self.half_width_inverse, dtype)
        return (jnp.asarray(x, dtype) - centre) * scale

    def denormalize(self, u: Array) -> Array:
        """Map [-1, 1] back to the box: low + (u + 1) (high - low) / 2. Shape (..., D)."""
        low = jnp.asarray(self.low, dtype=jnp.result_type(u))
        half = jnp.asarray(
            [0.5 * (hi - lo) for lo, hi in zip(self.low, self.high, strict=True)], low.dtype
        )
        return low + (u + 1.0) * half

    def uniform(self, key: Array, shape: Iterable[int] = ()) -> Array:
        """Points drawn uniformly from the box, float32 of shape (*shape, D)."""
        return jax.random.uniform(
            key,
            (*shape, self.dim),
            jnp.float32,
            minval=jnp.asarray(self.low),
            maxval=jnp.asarray(self.high),
        )

    def require_points(self, points: Any, what: str = "points") -> np.ndarray:
        """``points`` as finite float64 of shape (n, D); ValueError naming the problem."""
        array = np.asarray(points, dtype=np.float64)
        if array.ndim != 2 or array.shape[1] != self.dim:
            raise ValueError(
                f"{what} must have shape (n, {self.dim}) to match the box, got {array.shape}"
            )
        if not np.all(np.isfinite(array)):
            raise ValueError(f"{what} must be finite")
        return array
