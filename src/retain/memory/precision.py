"""How often KDE retention's float32 kernel rows choose another slot than a float64 reference.

KDE retention (:class:`~retain.memory.retention.KDE`) stores its features and computes its
kernel rows in :data:`~retain.memory.retention.KERNEL_DTYPE` (float32) and keeps the running
density sums in float64. :func:`slot_agreement` measures what that costs against eq. 7
evaluated in float64: it feeds one stream to a full memory, and at every insert compares the
slot the library chooses with the slot of the float64 densities *of the same contents* (both
write the library's choice, so the contents never diverge and every insert is a fair
comparison). docs/numerics/ quotes the figures; tests bound them.
"""

from __future__ import annotations

import functools
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from retain._checks import require_positive
from retain.memory.retention import KERNEL_DTYPE, exact_kernel_sums, incremental_kernel_sums
from retain.memory.storage import first_index_of_max

__all__ = ["SlotAgreement", "drifting_stream", "slot_agreement"]


class SlotAgreement(NamedTuple):
    """The outcome of :func:`slot_agreement`.

    Attributes:
        inserts: inserts into the full memory that were compared.
        disagreements: inserts where the library chose another slot than float64 eq. 7.
        max_relative_gap: the largest (d64[i64] - d64[i32]) / d64[i64] over the disagreements,
            with d64 the float64 densities, i64 their argmax and i32 the library's slot; 0 if
            none. A near-tie gives a tiny gap.
        max_sum_error: the largest relative difference between the library's running sums and
            the float64 ones, over all slots and inserts.
    """

    inserts: int
    disagreements: int
    max_relative_gap: float
    max_sum_error: float

    @property
    def rate(self) -> float:
        """disagreements / inserts."""
        return self.disagreements / max(self.inserts, 1)


def drifting_stream(key: jax.Array, count: int, dim: int = 5, spread: float = 0.15) -> np.ndarray:
    """A stream of normalized points whose centre drifts through [-1, 1]^dim, as a policy's
    visits drift while it learns. Shape (count, dim), float64 (needs JAX's x64 mode)."""
    require_positive("spread", spread)
    k_phase, k_noise = jax.random.split(key)
    t = jnp.linspace(0.0, 1.0, count)[:, None]
    phase = jax.random.uniform(k_phase, (1, dim), jnp.float64, 0.0, 2 * jnp.pi)
    frequency = 1.0 + jnp.arange(dim)[None, :] / dim
    centre = 0.8 * jnp.sin(2 * jnp.pi * frequency * t + phase)
    noise = spread * jax.random.normal(k_noise, (count, dim), jnp.float64)
    return np.asarray(jnp.clip(centre + noise, -1.0, 1.0))


@functools.partial(jax.jit, static_argnames=("capacity", "C"))
def _compare(points: jax.Array, capacity: int, C: float) -> tuple[jax.Array, ...]:
    first = points[:capacity].T  # (D, N) float64: the memory filled with the stream's head
    valid = jnp.ones((capacity,), bool)
    features32 = first.astype(KERNEL_DTYPE)
    sums32 = exact_kernel_sums(features32, valid, C)
    sums64 = exact_kernel_sums(first, valid, C)
    size = jnp.int32(capacity)

    def insert(carry, x):
        features32, sums32, features64, sums64 = carry
        slot = first_index_of_max(sums32)  # the library's choice
        reference = first_index_of_max(sums64)
        gap = (sums64[reference] - sums64[slot]) / sums64[reference]
        error = jnp.max(jnp.abs(sums32 - sums64) / sums64)
        x32 = x.astype(KERNEL_DTYPE)
        sums32 = incremental_kernel_sums(features32, x32, slot, size, sums32, C)
        sums64 = incremental_kernel_sums(features64, x, slot, size, sums64, C)
        features32 = features32.at[:, slot].set(x32)
        features64 = features64.at[:, slot].set(x)
        return (features32, sums32, features64, sums64), (slot, slot != reference, gap, error)

    _, per_insert = jax.lax.scan(insert, (features32, sums32, first, sums64), points[capacity:])
    return per_insert


def slot_agreement(points: np.ndarray, capacity: int, C: float = 10.0) -> SlotAgreement:
    """Fill a KDE memory of ``capacity`` with the first points, insert the rest, and count the
    inserts where float32 kernel rows choose another slot than float64 eq. 7 (see the module).

    Args:
        points: normalized state-action vectors in [-1, 1], shape (M, D) with M > capacity.
        capacity: the memory's size N.
        C: the kernel constant, as :class:`~retain.memory.retention.KDE`'s.
    Needs JAX's x64 mode (the reference is float64).
    """
    if not jax.config.jax_enable_x64:
        raise ValueError("slot_agreement needs JAX's x64 mode (jax.enable_x64(True))")
    points = np.asarray(points, np.float64)
    if points.ndim != 2 or points.shape[0] <= capacity:
        raise ValueError(
            f"points must have shape (M, D) with M > capacity = {capacity}, got {points.shape}"
        )
    _, differs, gaps, errors = jax.device_get(
        _compare(jnp.asarray(points), int(capacity), float(C))
    )
    return SlotAgreement(
        inserts=int(differs.size),
        disagreements=int(differs.sum()),
        max_relative_gap=float(gaps[differs].max()) if differs.any() else 0.0,
        max_sum_error=float(errors.max()),
    )
