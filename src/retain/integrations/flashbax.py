"""flashbax drop-ins (``pip install retain[flashbax]``): retain's retention policies as a
flashbax buffer, pure ``init`` / ``add`` / ``sample`` / ``can_sample`` over any pytree, for
PureJaxRL- and Stoix-style loops that jit and vmap their buffer.

The swap is one line; the rest of the loop stays::

    buffer = fbx.make_item_buffer(N, min_length=64, sample_batch_size=64, add_batches=True)
    buffer = make_retention_buffer(KDE(low, high), N, 64, 64, add_batches=True)
    state = buffer.init(example)                 # one item: {"obs": ..., "action": ..., ...}
    state = buffer.add(state, batch)             # leaves (B, ...)
    sample = buffer.sample(state, key)           # sample.experience: leaves (64, ...)

Items are stored whole (any structure and dtypes, :mod:`retain.memory.items`); retention reads
each item's view, by default its flattened observation and action
(:func:`~retain.memory.items.transition_view`). :func:`make_dual_buffer` is the paper's pair, a
FIFO memory and a retention memory fed the same items, mixed per batch element with a β held in
the state (``set_beta``), so every β, or a schedule of them, is one compiled program; flashbax's
``make_mixer`` fixes its proportions at construction.

A policy with periodic work (``refresh_period``: :class:`~retain.memory.rank.Expl`'s re-ranking,
an ``"auto"`` KDE kernel's re-estimate) is refreshed by ``add`` once when its offers pass a
multiple of the period, after the batch that passes it. Under ``vmap`` (a loop vmapped over
seeds) the test is per seed, so every ``add`` computes the refresh and keeps it or not: an
``"auto"`` KDE's refresh costs O(N²·D), so vmapped loops that add every step are better served
by a given C.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from retain._checks import require_int, require_number
from retain.memory import core, diagnostics
from retain.memory import items as item_memory
from retain.memory.diagnostics import KernelHealth
from retain.memory.items import ItemMemory, View, transition_view
from retain.memory.policy import RetentionPolicy
from retain.memory.retention import FIFO
from retain.memory.sampling import Sampler, Uniform
from retain.memory.storage import INDEX_DTYPE

try:
    from flashbax.buffers.trajectory_buffer import TrajectoryBuffer
except ImportError as error:  # pragma: no cover - exercised without the extra
    raise ImportError(
        "retain.integrations.flashbax needs flashbax: pip install 'retain[flashbax]'"
    ) from error

Array = jax.Array

__all__ = [
    "RetentionBufferSample",
    "RetentionBufferState",
    "kernel_health",
    "make_dual_buffer",
    "make_retention_buffer",
    "set_beta",
    "update_td_errors",
]


class RetentionBufferState(NamedTuple):
    """The buffer's whole state, a pytree (vmap it over seeds, carry it through ``lax.scan``).

    Attributes:
        memories: one :class:`~retain.memory.items.ItemMemory` per memory (the dual buffer's
            FIFO first).
        probabilities: (K,) float32, the chance that a batch element comes from memory k.
        key: the PRNG key of the writes (Reservoir's coin flips), split at every ``add``.
    """

    memories: tuple[ItemMemory, ...]
    probabilities: Array
    key: Array


class RetentionBufferSample(NamedTuple):
    """A sample: ``experience`` (the items, leaves (B, ...)) as flashbax's samples have it,
    and where each element came from: indices (B,) slots, weights (B,) importance weights,
    source (B,) the memory of each."""

    experience: Any
    indices: Array
    weights: Array
    source: Array


def _make(
    retentions: Sequence[RetentionPolicy],
    capacities: Sequence[int],
    probabilities: Sequence[float],
    samplers: Sequence[Sampler],
    min_length: int,
    sample_batch_size: int,
    add_batches: bool,
    add_sequences: bool,
    view: View,
    seed: int,
) -> TrajectoryBuffer:
    for capacity in capacities:
        require_int("max_length", capacity, 1)
    require_int("sample_batch_size", sample_batch_size, 1)
    require_int("min_length", min_length, 1)
    require_int("seed", seed, 0, 2**32 - 1)
    lead = int(add_batches) + int(add_sequences)

    def init(example: Any, key: Array | None = None) -> RetentionBufferState:
        """An empty buffer of items shaped as ``example`` (one item, no batch axis); ``key``
        (default: from the buffer's seed) drives the writes."""
        mems = tuple(
            item_memory.init(r, c, example, view)
            for r, c in zip(retentions, capacities, strict=True)
        )
        key = jax.random.key(seed) if key is None else key
        return RetentionBufferState(mems, jnp.asarray(probabilities, jnp.float32), key)

    def add(state: RetentionBufferState, batch: Any) -> RetentionBufferState:
        """Offer ``batch`` to every memory, in order: one item, or leaves (B, ...) with
        ``add_batches``, (T, ...) with ``add_sequences``, (B, T, ...) with both."""
        if lead == 2:
            batch = jax.tree.map(lambda x: x.reshape((-1, *x.shape[2:])), batch)
        elif lead == 0:
            batch = jax.tree.map(lambda x: x[None], batch)
        key, *keys = jax.random.split(state.key, len(state.memories) + 1)
        mems = tuple(
            _refreshed(r, m.index.count, item_memory.add(r, m, batch, k, view)[0])
            for r, m, k in zip(retentions, state.memories, keys, strict=True)
        )
        return state._replace(memories=mems, key=key)

    def sample(state: RetentionBufferState, key: Array) -> RetentionBufferSample:
        """``sample_batch_size`` items, each from memory k with probability
        ``state.probabilities[k]`` (empty memories excluded)."""
        if len(state.memories) == 1:
            drawn = item_memory.sample(state.memories[0], samplers[0], key, sample_batch_size)
        else:
            drawn = item_memory.sample_mixture(
                state.memories, samplers, state.probabilities, key, sample_batch_size
            )
        return RetentionBufferSample(drawn.items, drawn.indices, drawn.weights, drawn.source)

    def can_sample(state: RetentionBufferState) -> Array:
        """Whether ``min_length`` items have been added."""
        return state.memories[0].index.count >= min_length

    return TrajectoryBuffer(init=init, add=add, sample=sample, can_sample=can_sample)


def _refreshed(retention: RetentionPolicy, offered_before: Array, mem: ItemMemory) -> ItemMemory:
    """``mem`` after its policy's refresh if its offers passed a multiple of the policy's
    ``refresh_period`` since ``offered_before`` (int32 ()); unchanged for a policy without
    one."""
    period = retention.refresh_period
    if period is None:
        return mem
    passed = mem.index.count // period > offered_before // period
    return jax.lax.cond(
        passed, lambda m: m._replace(index=core.refresh(retention, m.index)), lambda m: m, mem
    )


def make_retention_buffer(
    retention: RetentionPolicy,
    max_length: int,
    min_length: int,
    sample_batch_size: int,
    add_batches: bool = False,
    add_sequences: bool = False,
    *,
    sampler: Sampler | None = None,
    view: View = transition_view,
    seed: int = 0,
) -> TrajectoryBuffer:
    """A flashbax buffer of ``max_length`` items in which ``retention`` (KDE, TDE, Reservoir,
    FIFO, or a policy of your own) picks which item a new one overwrites once it is full.
    Arguments as flashbax's ``make_item_buffer``; ``sampler`` draws the batches (default
    Uniform; Prioritized, ...), ``view`` maps one item to what retention reads, ``seed`` seeds
    the writes (``init(example, key)`` takes a key instead, e.g. one per vmapped seed).
    ValueError for sizes < 1."""
    return _make(
        [retention],
        [max_length],
        [1.0],
        [Uniform() if sampler is None else sampler],
        min_length,
        sample_batch_size,
        add_batches,
        add_sequences,
        view,
        seed,
    )


def make_dual_buffer(
    retention: RetentionPolicy,
    max_length: int,
    min_length: int,
    sample_batch_size: int,
    add_batches: bool = False,
    add_sequences: bool = False,
    *,
    beta: float = 0.25,
    fifo_length: int | None = None,
    view: View = transition_view,
    seed: int = 0,
) -> TrajectoryBuffer:
    """The paper's two memories as one flashbax buffer: a FIFO memory of ``fifo_length``
    (default ``max_length``) items and a ``retention`` memory of ``max_length``, both offered
    every item; each batch element comes from the retention memory with probability β
    (``beta``, in the state: :func:`set_beta` changes it without recompiling). ValueError for
    sizes < 1 or β outside [0, 1]."""
    beta = require_number("beta", beta, 0.0, 1.0)
    fifo_length = max_length if fifo_length is None else fifo_length
    return _make(
        [FIFO(), retention],
        [fifo_length, max_length],
        [1.0 - beta, beta],
        [Uniform(), Uniform()],
        min_length,
        sample_batch_size,
        add_batches,
        add_sequences,
        view,
        seed,
    )


def set_beta(state: RetentionBufferState, beta: Array | float) -> RetentionBufferState:
    """A dual buffer's state drawing each element from the retention memory with probability
    ``beta`` (a traced value is fine: a β schedule inside ``jit`` compiles once)."""
    if len(state.memories) != 2:
        raise ValueError(
            f"set_beta needs a dual buffer's state (2 memories), not {len(state.memories)}"
        )
    beta = jnp.clip(jnp.asarray(beta, jnp.float32), 0.0, 1.0)
    return state._replace(probabilities=jnp.stack([1.0 - beta, beta]))


def update_td_errors(
    state: RetentionBufferState, sample: RetentionBufferSample, td_errors: Array
) -> RetentionBufferState:
    """Record the |TD error| (B,) of each element of ``sample`` in the memory it came from (what
    TDE retention and prioritized sampling read)."""
    indexes = core.route_td_errors(
        [m.index for m in state.memories],
        sample.source.astype(INDEX_DTYPE),
        sample.indices,
        td_errors,
    )
    mems = tuple(m._replace(index=i) for m, i in zip(state.memories, indexes, strict=True))
    return state._replace(memories=mems)


def kernel_health(
    state: RetentionBufferState, retention: RetentionPolicy, memory: int = -1
) -> KernelHealth:
    """Whether memory ``memory`` (default the last: a dual buffer's KDE memory) still tells its
    items apart: :func:`retain.memory.diagnostics.kernel_health` of ``retention``'s densities
    (the policy the buffer was made with: KDE or RunningKDE). Host-side, one buffer (not a
    vmapped batch of them); ValueError for a policy without densities or an empty memory."""
    index = state.memories[memory].index
    with jax.enable_x64(True):
        densities = retention.densities(index)
        C = retention.kernel_constant(index)
    if densities is None:
        raise ValueError(f"kernel_health needs a policy that keeps densities, not {retention!r}")
    size = int(index.size)
    if size == 0:
        raise ValueError("kernel_health needs a memory that holds an item")
    return diagnostics.kernel_health(
        np.asarray(densities)[:size], math.nan if C is None else float(C)
    )
