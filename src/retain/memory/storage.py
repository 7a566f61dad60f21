"""Fixed-capacity experience storage as a pytree of arrays (the state every memory shares).

Storage knows nothing of who gets overwritten (retention) or who gets read (sampling): it holds
the experiences, how many slots are filled, how many experiences were offered, and the last
known |TD error| of each slot (``+inf`` until the slot is replayed), which TD-error retention and
prioritized sampling read, and how often each slot was replayed (which FIS weights read).
"""

from __future__ import annotations

from typing import Any, NamedTuple

import jax
import jax.numpy as jnp

Array = jax.Array

#: dtype of stored experiences; float32 like the networks that read them.
STORAGE_DTYPE = jnp.float32
#: dtype of counters (slots, sizes, counts).
INDEX_DTYPE = jnp.int32


class Experience(NamedTuple):
    """One experience ⟨s, a, r, s'⟩, whether s' is terminal and how exploratory a was, or a
    batch of them.

    Shapes: state (..., S), action (..., A), reward (...), next_state (..., S), terminated (...),
    exploration (...): the exploration effect ‖a - μ(s)‖₁ / A of the action taken against the
    policy's own, in the networks' [-1, 1] action units, recorded when stored (0 where unknown);
    exploration-based retention (:class:`~retain.memory.rank.Expl`) ranks by it.
    """

    state: Array
    action: Array
    reward: Array
    next_state: Array
    terminated: Array
    exploration: Array


class MemoryState(NamedTuple):
    """The whole state of one memory; a pytree, so it can be a ``lax.scan`` carry or vmapped.

    Attributes:
        storage: experiences, leading axis ``capacity``; slots ``>= size`` hold zeros.
        size: number of filled slots, int32 ().
        count: number of experiences offered so far (written or not), int32 ().
        td_error: last |TD error| per slot, float32 (capacity,); ``+inf`` = never replayed.
        aux: the retention policy's own state (e.g. KDE densities); ``()`` when it has none.
        replays: times each slot's experience was replayed since it was written, int32
            (capacity,); counted only for samplers that read it
            (:class:`~retain.memory.sampling.ReplayCorrected`), 0 otherwise.
    """

    storage: Experience
    size: Array
    count: Array
    td_error: Array
    aux: Any
    replays: Array

    @property
    def capacity(self) -> int:
        """Number of slots (static)."""
        return self.td_error.shape[-1]


def empty_storage(capacity: int, state_dim: int, action_dim: int) -> Experience:
    """Zero-filled storage with ``capacity`` slots."""
    zeros = jnp.zeros
    return Experience(
        state=zeros((capacity, state_dim), STORAGE_DTYPE),
        action=zeros((capacity, action_dim), STORAGE_DTYPE),
        reward=zeros((capacity,), STORAGE_DTYPE),
        next_state=zeros((capacity, state_dim), STORAGE_DTYPE),
        terminated=zeros((capacity,), jnp.bool_),
        exploration=zeros((capacity,), STORAGE_DTYPE),
    )


def as_experience(
    state: Array,
    action: Array,
    reward: Array,
    next_state: Array,
    terminated: Array | bool = False,
    exploration: Array | float = 0.0,
) -> Experience:
    """Pack arrays into an :class:`Experience` with storage dtypes (no validation).

    Shapes: state (..., S), action (..., A), reward (...), next_state (..., S), terminated and
    exploration (...) or scalars (broadcast).
    """
    reward = jnp.asarray(reward, STORAGE_DTYPE)
    return Experience(
        state=jnp.asarray(state, STORAGE_DTYPE),
        action=jnp.asarray(action, STORAGE_DTYPE),
        reward=reward,
        next_state=jnp.asarray(next_state, STORAGE_DTYPE),
        terminated=jnp.broadcast_to(jnp.asarray(terminated, jnp.bool_), reward.shape),
        exploration=jnp.broadcast_to(jnp.asarray(exploration, STORAGE_DTYPE), reward.shape),
    )


def gather(storage: Experience, indices: Array) -> Experience:
    """Experiences at ``indices`` (shape (B,)); each field gains a leading B axis."""
    return jax.tree_util.tree_map(lambda buffer: buffer[indices], storage)


def set_index(buffer: Array, index: Array, value: Array, axis: int = 0) -> Array:
    """``buffer`` with ``value`` at ``index`` along ``axis``, as an in-place dynamic update.

    ``buffer.at[i].set(v)`` with a traced ``i`` lowers to a scatter, which XLA's CPU backend
    runs as a loop over the whole buffer (O(N) per write); a dynamic-update-slice is O(1).
    """
    value = jnp.asarray(value, buffer.dtype)
    return jax.lax.dynamic_update_index_in_dim(buffer, value, index, axis)


def write_slot(storage: Experience, slot: Array, item: Experience, write: Array) -> Experience:
    """Storage with ``item`` written at ``slot`` when ``write`` is true (O(dim), not O(N))."""
    return jax.tree_util.tree_map(
        lambda buffer, value: set_index(
            buffer,
            slot,
            jnp.where(write, value, jax.lax.dynamic_index_in_dim(buffer, slot, 0, False)),
        ),
        storage,
        item,
    )


#: Row width of :func:`first_index_of_max`'s two-level search.
_ARGMAX_ROW = 32


def first_index_of_max(values: Array) -> Array:
    """argmax over the last axis, ties to the lowest index. Shape (..., N) -> (...).

    Two levels: the maximum of each row of 32, the first row that holds the overall maximum,
    the first index in that row. XLA's CPU backend runs a flat argmax over N as several passes
    that each write an N-long array; this reads the values once (docs/performance.md has the
    speed-up). Exact: the same index as a flat search (NaN-free values; tested).
    """
    n = values.shape[-1]
    rows = n // _ARGMAX_ROW
    if rows < 2:
        return _flat_first_index_of_max(values)
    head = values[..., : rows * _ARGMAX_ROW].reshape(*values.shape[:-1], rows, _ARGMAX_ROW)
    # the barrier keeps XLA from folding max(row maxima) into a second pass over all N
    row_max = jax.lax.optimization_barrier(jnp.max(head, axis=-1))
    row = _flat_first_index_of_max(row_max)
    in_row = jnp.take_along_axis(head, row[..., None, None], axis=-2, mode="clip")[..., 0, :]
    found = row * _ARGMAX_ROW + _flat_first_index_of_max(in_row)
    if rows * _ARGMAX_ROW < n:  # a last, shorter row: it wins only if strictly larger
        tail = values[..., rows * _ARGMAX_ROW :]
        better = jnp.max(tail, axis=-1) > jnp.max(row_max, axis=-1)
        found = jnp.where(better, rows * _ARGMAX_ROW + _flat_first_index_of_max(tail), found)
    return found.astype(INDEX_DTYPE)


def _flat_first_index_of_max(values: Array) -> Array:
    """argmax over the last axis, ties to the lowest index, as max + min of matching indices
    (XLA's CPU argmax, a variadic reduction, is slower still). Shape (..., N) -> (...)."""
    best = jnp.max(values, axis=-1, keepdims=True)
    indices = jnp.arange(values.shape[-1], dtype=INDEX_DTYPE)
    return jnp.min(jnp.where(values == best, indices, values.shape[-1]), axis=-1)


def first_index_of_min(values: Array) -> Array:
    """argmin over the last axis, ties to the lowest index. Shape (..., N) -> (...)."""
    return first_index_of_max(-values)
