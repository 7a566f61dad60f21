"""The functional memory API: pure functions over :class:`MemoryState`, usable under jit/vmap.

    mem = init(KDE(low=..., high=...), capacity=2000, state_dim=2, action_dim=3)
    mem, slots = add(retention, mem, batch_of_experiences, key)    # processed in order
    batch = sample(mem, Uniform(), key, 16)
    mem = update_td_errors(mem, batch.indices, td_errors)

``retention`` and ``sampler`` are static (hashable) configuration: close over them or mark them
static in ``jax.jit``. Values are not validated here (that cannot raise inside ``jit``); the
imperative :class:`~retain.memory.replay.ReplayMemory` validates everything before it calls these.
Run KDE memories in x64 mode (``with jax.enable_x64(True)``) for float64 density sums (its
kernel rows are float32 either way; :mod:`retain.memory.precision`).
"""

from __future__ import annotations

import functools
import os
from collections.abc import Sequence

import jax
import jax.numpy as jnp
import numpy as np

from retain._checks import require_int
from retain._resources import require_fits, tree_bytes
from retain.memory.policy import RetentionPolicy, is_built_in
from retain.memory.sampling import Batch, mixture_sources, sample, sample_mixture
from retain.memory.storage import (
    INDEX_DTYPE,
    STORAGE_DTYPE,
    Experience,
    MemoryState,
    as_experience,
    empty_storage,
    set_index,
    write_slot,
)

Array = jax.Array

#: Slots are int32 indices.
MAX_CAPACITY = 2**31 - 1

#: XLA options for a compiled program that writes memories (``jax.jit(...,
#: compiler_options=WRITE_COMPILER_OPTIONS)``), as the imperative facade and the training
#: engine compile theirs. A write is long element-wise sweeps over the slots (a KDE insert's
#: two kernel rows), which 512-bit vectors run faster with the same bits, where the CPU
#: has them (AVX-512). It is no general switch: in a program of float32 reductions (network
#: updates) it changed the rounding. docs/performance.md has both measurements.
WRITE_COMPILER_OPTIONS: dict[str, int] = {"xla_cpu_prefer_vector_width": 512}

__all__ = [
    "WRITE_COMPILER_OPTIONS",
    "Batch",
    "Experience",
    "MemoryState",
    "add",
    "add_one",
    "as_experience",
    "count_replays",
    "empty_state",
    "estimate_bytes",
    "init",
    "mixture_sources",
    "refresh",
    "route_td_errors",
    "sample",
    "sample_mixture",
    "structure",
    "update_td_errors",
]


def init(retention: RetentionPolicy, capacity: int, state_dim: int, action_dim: int) -> MemoryState:
    """An empty memory. Raises ValueError for sizes < 1 or a retention that does not fit, and
    MemoryError (with the estimated size) for a memory larger than the available RAM."""
    require_int("capacity", capacity, 1, MAX_CAPACITY)
    require_int("state_dim", state_dim, 1)
    require_int("action_dim", action_dim, 0)
    require_fits(
        f"a memory of {capacity} experiences with {retention!r}",
        estimate_bytes(retention, capacity, state_dim, action_dim),
    )
    return _empty(retention, capacity, state_dim, action_dim)


def estimate_bytes(
    retention: RetentionPolicy, capacity: int, state_dim: int, action_dim: int
) -> int:
    """Bytes an empty memory of these sizes occupies (computed from shapes; nothing allocated)."""
    return tree_bytes(jax.eval_shape(lambda: _empty(retention, capacity, state_dim, action_dim)))


def _empty(
    retention: RetentionPolicy, capacity: int, state_dim: int, action_dim: int
) -> MemoryState:
    return empty_state(retention, empty_storage(capacity, state_dim, action_dim))


def empty_state(retention: RetentionPolicy, storage: Experience) -> MemoryState:
    """An empty memory around zero-filled ``storage`` (leading axis capacity on every field;
    its state and action widths are the retention's S and A): counters at 0, TD errors and
    replay counts per slot, the retention's own state. ``init`` uses it, and
    :mod:`retain.memory.items` around storage of its own views."""
    capacity, state_dim = storage.state.shape
    action_dim = storage.action.shape[1]
    return MemoryState(
        storage=storage,
        size=jnp.asarray(0, INDEX_DTYPE),
        count=jnp.asarray(0, INDEX_DTYPE),
        td_error=jnp.zeros((capacity,), STORAGE_DTYPE),
        aux=retention.init_aux(capacity, state_dim, action_dim),
        replays=jnp.zeros((capacity,), INDEX_DTYPE),
    )


#: Environment variable: set (not "0"), a policy from outside retain has its chosen slots
#: checked inside compiled programs too (the engine's debug mode; a host callback per write).
CHECK_POLICIES = "RETAIN_CHECK_POLICIES"


def refuse_slot(policy: object, capacity: int, bad: np.ndarray, slot: np.ndarray) -> None:
    """ValueError naming ``policy`` if any ``bad`` (bool, the shape of ``slot``): its select
    chose a slot outside [0, capacity)."""
    if np.any(bad):
        raise ValueError(
            f"retention policy {_policy_name(policy)} selected slot "
            f"{int(np.asarray(slot)[np.asarray(bad)].reshape(-1)[0])} of a {capacity}-slot "
            f"memory: select must return a slot in [0, {capacity}); nothing was written"
        )


def _policy_name(policy: object) -> str:
    name = getattr(type(policy), "name", type(policy).__name__)
    return f"{type(policy).__name__} ({name!r}, module {type(policy).__module__})"


def _traced(policy: object, method: str, *args: object) -> object:
    """``policy.method(*args)``, a Python branch on a traced value re-raised with the policy
    named and the way out (the method runs under jit: values are tracers)."""
    try:
        return getattr(policy, method)(*args)
    except jax.errors.TracerBoolConversionError as error:
        raise TypeError(
            f"retention policy {_policy_name(policy)}: {method} branched in Python on a traced "
            "value (an `if`, `and`/`or` or `bool()` on an array). It runs under jit: use "
            f"jnp.where or lax.cond inside {method}"
        ) from error


def structure(tree: object) -> tuple[object, list[tuple[tuple[int, ...], object]]]:
    """(treedef, [(shape, dtype) per leaf]) of a pytree: what a memory's state, or a policy's,
    must keep from one call to the next. Read dtypes in x64 mode, as the memories run (outside
    it, float64 leaves read as float32)."""
    leaves, treedef = jax.tree.flatten(tree)
    return treedef, [(jnp.shape(x), jnp.result_type(x)) for x in leaves]


def require_same_structure(policy: object, method: str, before: object, after: object) -> None:
    """TypeError, naming the policy, if ``after`` is not a pytree of ``before``'s structure,
    shapes and dtypes (:func:`structure`): a policy's state must keep them (it is a scan carry
    and is saved leaf by leaf). A static check, made while tracing."""
    (was_def, was), (now_def, now) = structure(before), structure(after)
    if (was_def, was) != (now_def, now):
        raise TypeError(
            f"retention policy {_policy_name(policy)}: {method} must return its state with the "
            f"structure, shapes and dtypes of init_aux's; it was {was_def} {was}, "
            f"{method} returned {now_def} {now}"
        )


def add_one(
    retention: RetentionPolicy, mem: MemoryState, item: Experience, key: Array
) -> tuple[MemoryState, Array]:
    """Offer one experience (fields without a batch axis). Returns (memory, slot written or -1)."""
    full = mem.size >= mem.capacity
    chosen, chosen_write = _traced(retention, "select", mem, item, key)
    slot = jnp.where(full, chosen, mem.size).astype(INDEX_DTYPE)
    write = jnp.where(full, chosen_write, True)
    if os.environ.get(CHECK_POLICIES, "") not in ("", "0") and not is_built_in(retention):
        bad = write & ((slot < 0) | (slot >= mem.capacity))
        jax.debug.callback(functools.partial(refuse_slot, retention, mem.capacity), bad, slot)
    aux = _traced(retention, "update_aux", mem, slot, write, item)
    require_same_structure(retention, "update_aux", mem.aux, aux)
    storage = write_slot(mem.storage, slot, item, write)
    td_error = set_index(mem.td_error, slot, jnp.where(write, jnp.inf, mem.td_error[slot]))
    replays = set_index(mem.replays, slot, jnp.where(write, 0, mem.replays[slot]))
    new = MemoryState(
        storage=storage,
        size=mem.size + (write & ~full).astype(INDEX_DTYPE),
        count=mem.count + 1,
        td_error=td_error,
        aux=aux,
        replays=replays,
    )
    return new, jnp.where(write, slot, -1).astype(INDEX_DTYPE)


def add(
    retention: RetentionPolicy, mem: MemoryState, item: Experience, key: Array
) -> tuple[MemoryState, Array]:
    """Offer one experience or a batch (leading axis B on every field), in order.

    Returns the memory and the slot each experience was written to (-1 where it was dropped):
    shape () for one experience, (B,) for a batch. Each experience's randomness is
    ``fold_in(key, i)``, so the same key and items always give the same memory.
    """
    item = as_experience(*item)
    if item.reward.ndim == 0:
        return add_one(retention, mem, item, key)

    def body(state: MemoryState, inputs: tuple[Array, Experience]) -> tuple[MemoryState, Array]:
        index, one = inputs
        return add_one(retention, state, one, jax.random.fold_in(key, index))

    indices = jnp.arange(item.reward.shape[0], dtype=INDEX_DTYPE)
    return jax.lax.scan(body, mem, (indices, item))


def refresh(retention: RetentionPolicy, mem: MemoryState) -> MemoryState:
    """The memory after its retention policy's periodic ``refresh`` (e.g. the once-per-episode
    re-ranking of :class:`~retain.memory.rank.Expl`; the protocol's default changes nothing).
    The engine calls it after each episode's writes."""
    aux = _traced(retention, "refresh", mem)
    require_same_structure(retention, "refresh", mem.aux, aux)
    return mem._replace(aux=aux)


def update_td_errors(mem: MemoryState, indices: Array, td_errors: Array) -> MemoryState:
    """Record |TD error| for replayed slots. Shapes: indices (B,), td_errors (B,).

    With duplicate indices, one of their values is kept.
    """
    return route_td_errors((mem,), jnp.zeros_like(indices), indices, td_errors)[0]


def route_td_errors(
    mems: Sequence[MemoryState], source: Array, indices: Array, td_errors: Array
) -> tuple[MemoryState, ...]:
    """Record each batch element's |TD error| in the memory it came from.

    Element b updates slot ``indices[b]`` of memory ``source[b]`` and no other memory: the
    elements of other memories are scattered out of range and dropped, so slot numbers that
    coincide across memories cannot overwrite each other. Within one memory, duplicate slots
    keep one of their values.

    Args:
        mems: K memory states.
        source: int (B,), which memory each element came from (``Batch.source``).
        indices: int (B,), the slot in that memory (``Batch.indices``).
        td_errors: (B,), TD errors (their magnitude is recorded).
    Returns:
        the K memories, updated.
    """
    values = jnp.abs(jnp.asarray(td_errors, STORAGE_DTYPE))
    return tuple(
        mem._replace(
            td_error=mem.td_error.at[_own_slots(mem, k, source, indices)].set(values, mode="drop")
        )
        for k, mem in enumerate(mems)
    )


def _own_slots(mem: MemoryState, k: int, source: Array, indices: Array) -> Array:
    """The batch's slots in memory ``k``; elements from other memories get an out-of-range
    slot, so a ``mode="drop"`` scatter ignores them. Shapes (B,)."""
    return jnp.where(source == k, indices, mem.capacity)


def count_replays(
    mems: Sequence[MemoryState], source: Array, indices: Array
) -> tuple[MemoryState, ...]:
    """Add one to the replay count of each batch element's slot in the memory it came from.
    Duplicates count once each. Shapes: source (B,), indices (B,) as in ``Batch``."""
    return tuple(
        mem._replace(
            replays=mem.replays.at[_own_slots(mem, k, source, indices)].add(1, mode="drop")
        )
        for k, mem in enumerate(mems)
    )
