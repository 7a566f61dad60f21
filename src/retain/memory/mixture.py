"""Several memories fed the same stream and sampled as a mixture: the paper's D_π + D_U.

    from retain import FIFO, KDE, MixtureMemory, ReplayMemory
    recent = ReplayMemory(2000, 2, 3, retention=FIFO(), seed=0)
    spread = ReplayMemory(2000, 2, 3, retention=KDE(low=..., high=...), seed=1)
    memory = MixtureMemory([recent, spread], probabilities=[0.75, 0.25])   # β = 0.25
    memory.add(state, action, reward, next_state)      # offered to every memory
    batch = memory.sample(16)                           # batch.source: which memory, per element

Each :class:`~retain.memory.replay.ReplayMemory` stays usable on its own; the mixture reads and
writes them through their public functional state (``state``, ``replace_state``), one
compiled call for all of them.
"""

from __future__ import annotations

import functools
from collections.abc import Sequence
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from retain._checks import require_real_array
from retain.memory import core
from retain.memory.policy import counts_replays
from retain.memory.replay import (
    SAMPLE_DOMAIN,
    SOURCE_DOMAIN,
    ReplayMemory,
    derived_key,
    int_at_least,
    numpy_batch,
    one_experience,
    training_progress,
)
from retain.memory.sampling import Batch, Constant, Linear, mixture_sources, sample_mixture
from retain.memory.storage import MemoryState

__all__ = ["MixtureMemory", "checked_probabilities", "draw_sources", "source_order"]


@functools.partial(jax.jit, donate_argnums=0)
def _route(mems, source, indices, td_errors) -> tuple[MemoryState, ...]:
    return core.route_td_errors(mems, source, indices, td_errors)


@functools.partial(jax.jit, static_argnums=(1, 5))
def _sample_mixture(mems, samplers, probabilities, seed, counter, batch_size, progress):
    key = derived_key(seed, SAMPLE_DOMAIN, counter)
    batch = sample_mixture(mems, samplers, probabilities, key, batch_size, progress)
    if any(counts_replays(s) for s in samplers):
        mems = core.count_replays(mems, batch.source, batch.indices)
    return batch, mems


def checked_probabilities(probabilities: Any, count: int) -> np.ndarray:
    """``probabilities`` of ``count`` memories as float64 (count,); ValueError unless they are
    real, >= 0 and sum to 1."""
    p = require_real_array(probabilities, "probabilities", (count,)).astype(np.float64)
    if np.any(p < 0) or abs(float(p.sum()) - 1.0) > 1e-6:
        raise ValueError(f"probabilities must be >= 0 and sum to 1, got {p.tolist()}")
    return p


def source_order(source: np.ndarray) -> np.ndarray:
    """For a facade that draws each memory's share of a batch as one block: where element b of
    the batch (``source`` (B,), its memory) stands among the blocks joined in memory order
    (memory 0's elements, then memory 1's, ...). ``joined[source_order(source)]`` puts each
    back in the order drawn. int (B,)."""
    return np.argsort(np.argsort(source, kind="stable"), kind="stable")


@functools.partial(jax.jit, static_argnums=4)
def _sources(sizes, probabilities, seed, counter, batch_size) -> jax.Array:
    key = derived_key(seed, SOURCE_DOMAIN, counter)
    return mixture_sources(sizes, probabilities, key, (batch_size,))


def draw_sources(
    sizes: Sequence[int],
    probabilities: Sequence[float],
    seed: int,
    counter: int,
    batch_size: int,
) -> np.ndarray:
    """Which of K memories each element of a batch comes from, for a facade whose memories
    are not all retain memories (SB3's and TorchRL's recent buffers): the core's
    :func:`~retain.memory.sampling.mixture_sources` (memory k with probability
    ``probabilities[k]``, the empty ones, ``sizes[k] == 0``, excluded), keyed by the
    facade's ``seed`` and its ``counter``-th draw. int32 (batch_size,)."""
    sizes = np.asarray(sizes, np.int64)
    p = checked_probabilities(probabilities, len(sizes))
    if not np.any(sizes > 0):
        raise ValueError("cannot draw from empty memories; add experiences first")
    with jax.enable_x64(True):  # seeds and counters beyond int32, as every facade keys them
        batch_size = int_at_least(batch_size, "batch_size")
        source = _sources(sizes, jnp.asarray(p, jnp.float32), seed, counter, batch_size)
    return np.array(source)  # a writable copy (torch refuses read-only arrays)


class MixtureMemory:
    """Several memories fed the same stream, sampled as a mixture (the paper's D_π + D_U).

    Each element of a batch comes from memory k with probability ``probabilities[k]``; a
    schedule (``Linear``/``Constant``) gives the probability of the *last* memory as a function
    of a step the caller passes (e.g. the episode), the rest going to the first.

    Args:
        memories: the memories, e.g. ``[ReplayMemory(..., FIFO()), ReplayMemory(..., KDE(...))]``.
        probabilities: K probabilities summing to 1, or a schedule for two memories.
        seed: the seed of the mixture's own draws.
    """

    def __init__(
        self,
        memories: Sequence[ReplayMemory],
        probabilities: Sequence[float] | Constant | Linear,
        seed: int = 0,
    ) -> None:
        memories = list(memories)
        if not memories or not all(isinstance(m, ReplayMemory) for m in memories):
            raise ValueError("memories must be a non-empty sequence of ReplayMemory")
        dims = {(m.state_dim, m.action_dim) for m in memories}
        if len(dims) != 1:
            raise ValueError(f"memories of a mixture must share state/action dims, got {dims}")
        if isinstance(probabilities, Constant | Linear):
            if len(memories) != 2:
                raise ValueError("a schedule sets the second of exactly two memories")
            self._schedule = probabilities
            self._probabilities = None
        else:
            p = checked_probabilities(probabilities, len(memories))
            self._schedule = None
            self._probabilities = p
        self._memories = memories
        self._seed = int_at_least(seed, "seed", least=0)
        self._samples_drawn = 0

    memories = property(lambda self: tuple(self._memories), doc="The mixed memories.")

    def __repr__(self) -> str:
        mixing = (
            f"schedule={self._schedule!r}"
            if self._schedule is not None
            else f"probabilities={[round(float(p), 6) for p in self._probabilities]}"
        )
        inner = ", ".join(repr(m) for m in self._memories)
        return f"MixtureMemory([{inner}], {mixing}, seed={self._seed})"

    def probabilities(self, step: int = 0) -> np.ndarray:
        """The mixture probabilities at ``step``, shape (K,)."""
        if self._schedule is None:
            return self._probabilities.copy()
        last = float(np.clip(self._schedule(step), 0.0, 1.0))
        return np.array([1.0 - last, last])

    def add(
        self,
        state: Any,
        action: Any,
        reward: Any,
        next_state: Any,
        terminated: Any = False,
        exploration: Any = 0.0,
    ):
        """Offer one experience to every memory; returns the slot in each."""
        # Validate once against the first memory so a rejection changes no memory.
        first = self._memories[0]
        one_experience(
            first.state_dim, first.action_dim, state, action, reward, next_state, terminated,
            exploration,
        )  # fmt: skip
        return tuple(
            m.add(state, action, reward, next_state, terminated, exploration)
            for m in self._memories
        )

    def sample(self, batch_size: int, step: int = 0, progress: float = 0.0) -> Batch:
        """A mixed batch; ``batch.source[b]`` is the memory element b came from. ``step`` sets
        the mixture schedule, ``progress`` annealed sampler exponents (see
        :meth:`ReplayMemory.sample`)."""
        batch_size = int_at_least(batch_size, "batch_size")
        progress = training_progress(progress)
        if all(len(m) == 0 for m in self._memories):
            raise ValueError("cannot sample from empty memories; add experiences first")
        with jax.enable_x64(True):
            batch, mems = _sample_mixture(
                tuple(m.state for m in self._memories),
                tuple(m.sampling for m in self._memories),
                jnp.asarray(self.probabilities(step), jnp.float32),
                self._seed,
                self._samples_drawn,
                batch_size,
                progress,
            )
        for memory, mem in zip(self._memories, mems, strict=True):
            memory.replace_state(mem)
        self._samples_drawn += 1
        return numpy_batch(batch)

    def update_td_errors(self, batch: Batch, td_errors: Any) -> None:
        """Route each element's |TD error| back to the memory it came from."""
        errors = require_real_array(td_errors, "td_errors", batch.indices.shape)
        source = np.asarray(batch.source)
        if source.shape != batch.indices.shape or np.any(
            (source < 0) | (source >= len(self._memories))
        ):
            raise ValueError("batch.source must name one of this mixture's memories per element")
        for k, memory in enumerate(self._memories):  # check all first: reject without change
            mine = batch.indices[source == k]
            if mine.size and (mine.min() < 0 or mine.max() >= len(memory)):
                raise ValueError(f"batch.indices for memory {k} must lie in [0, {len(memory)})")
        indices = np.asarray(batch.indices).astype(np.int32)
        with jax.enable_x64(True):
            routed = _route(
                tuple(m.state for m in self._memories),
                source.astype(np.int32),
                indices,
                errors,
            )
        for memory, mem in zip(self._memories, routed, strict=True):
            memory.replace_state(mem)
