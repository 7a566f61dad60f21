"""Sampling policies: which stored experiences a mini-batch contains.

* :class:`Uniform`: every filled slot equally likely.
* :class:`Prioritized`: proportional prioritized replay (Schaul et al. 2016),
  P(i) = p_i^α / Σ_k p_k^α with p_i = |δ_i| + ε, importance weights w_i = (n P(i))^-β / max_k w_k.
  Experiences never replayed (|δ| = +inf) get the largest finite priority in the memory.
* :func:`sample_mixture`: each element of a batch comes from memory k with probability p_k (the
  paper's β for the two-memory method); :class:`Linear` and :class:`Constant` schedule it.

Sampling from an empty memory inside ``jit`` cannot raise; it returns slot 0 (zeros). The
imperative :class:`~retain.memory.replay.ReplayMemory` checks and raises instead.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from typing import Any, ClassVar, NamedTuple

import jax
import jax.numpy as jnp

from retain._checks import require_int, require_number, require_positive
from retain.memory.policy import SamplingPolicy, policy_from_dict, policy_to_dict, register_sampling
from retain.memory.storage import INDEX_DTYPE, STORAGE_DTYPE, MemoryState, gather

Array = jax.Array


class Batch(NamedTuple):
    """A mini-batch. Shapes: state (B, S), action (B, A), reward (B,), next_state (B, S),
    terminated (B,), indices (B,) slots in their memory, weights (B,) importance weights
    (1 for uniform sampling), source (B,) which memory of a mixture each came from."""

    state: Array
    action: Array
    reward: Array
    next_state: Array
    terminated: Array
    indices: Array
    weights: Array
    source: Array


@register_sampling
@dataclasses.dataclass(frozen=True)
class Uniform:
    """Uniform sampling over the filled slots, with replacement."""

    name: ClassVar[str] = "uniform"

    def draw(self, mem: MemoryState, key: Array, batch_size: int) -> tuple[Array, Array]:
        """(indices (B,), weights (B,)) for one batch."""
        indices = jax.random.randint(
            key, (batch_size,), 0, jnp.maximum(mem.size, 1), dtype=INDEX_DTYPE
        )
        return indices, jnp.ones((batch_size,), STORAGE_DTYPE)


@register_sampling
@dataclasses.dataclass(frozen=True)
class Prioritized:
    """Proportional prioritized replay with importance-sampling weights (Schaul et al.).

    Args:
        alpha: priority exponent α (0 = uniform).
        beta: importance-sampling exponent β (1 = full correction).
        eps: added to |δ| so no experience has zero probability.
    """

    alpha: float = 0.6
    beta: float = 0.4
    eps: float = 1e-6

    name: ClassVar[str] = "prioritized"
    uses_td_errors: ClassVar[bool] = True

    def __post_init__(self) -> None:
        require_number("Prioritized alpha", self.alpha, 0.0)
        require_number("Prioritized beta", self.beta, 0.0)
        require_positive("Prioritized eps", self.eps)

    def priorities(self, mem: MemoryState) -> Array:
        """p_i^α per slot (0 for empty slots), shape (capacity,)."""
        valid = jnp.arange(mem.capacity) < mem.size
        td = mem.td_error
        known = valid & jnp.isfinite(td)
        largest = jnp.max(jnp.where(known, td, 0.0))
        fresh = jnp.where(jnp.any(known), largest, 1.0)
        priority = jnp.where(jnp.isfinite(td), td, fresh) + self.eps
        return jnp.where(valid, priority**self.alpha, 0.0)

    def draw(self, mem: MemoryState, key: Array, batch_size: int) -> tuple[Array, Array]:
        """(indices (B,), weights (B,)) for one batch."""
        priority = self.priorities(mem)
        cumulative = jnp.cumsum(priority)
        total = cumulative[-1]
        targets = jax.random.uniform(key, (batch_size,), cumulative.dtype) * total
        last = jnp.maximum(mem.size - 1, 0)
        indices = jnp.clip(jnp.searchsorted(cumulative, targets, side="right"), 0, last)
        indices = indices.astype(INDEX_DTYPE)
        size = jnp.maximum(mem.size, 1).astype(cumulative.dtype)
        probability = priority[indices] / total
        smallest = jnp.min(jnp.where(priority > 0, priority, jnp.inf)) / total
        weights = (size * probability) ** (-self.beta) / (size * smallest) ** (-self.beta)
        return indices, weights.astype(STORAGE_DTYPE)


#: Kept for annotations: any sampling policy.
Sampler = SamplingPolicy


def sample(mem: MemoryState, sampler: Sampler, key: Array, batch_size: int) -> Batch:
    """One mini-batch of ``batch_size`` experiences from one memory."""
    indices, weights = sampler.draw(mem, key, batch_size)
    e = gather(mem.storage, indices)
    return Batch(
        e.state,
        e.action,
        e.reward,
        e.next_state,
        e.terminated,
        indices=indices,
        weights=weights,
        source=jnp.zeros((batch_size,), INDEX_DTYPE),
    )


def sample_mixture(
    mems: Sequence[MemoryState],
    samplers: Sequence[Sampler],
    probabilities: Array,
    key: Array,
    batch_size: int,
) -> Batch:
    """A batch whose each element comes from memory k with probability ``probabilities[k]``.

    Empty memories get probability 0 (the rest is renormalized), so a mixture works from the
    first experience on. For the paper's method pass (D_π, D_U) and (1 - β, β).

    Args:
        mems: K memory states (capacities may differ).
        samplers: K sampling policies, one per memory.
        probabilities: shape (K,), non-negative, summing to 1.
    Returns:
        a :class:`Batch` with ``source`` (B,) the memory index of each element.
    """
    if len(mems) != len(samplers) or not mems:
        raise ValueError(f"need one sampler per memory, got {len(mems)} and {len(samplers)}")
    keys = jax.random.split(key, len(mems) + 1)
    source = _mixture_sources(mems, probabilities, keys[0], (batch_size,))
    parts = [
        sample(mem, s, k, batch_size) for mem, s, k in zip(mems, samplers, keys[1:], strict=True)
    ]
    return _pick(source, parts)._replace(source=source)


def _mixture_sources(
    mems: Sequence[MemoryState], probabilities: Array, key: Array, shape: tuple[int, ...]
) -> Array:
    """Which memory each draw comes from: categorical over the non-empty memories. int32."""
    probabilities = jnp.asarray(probabilities, jnp.float32)
    if probabilities.shape != (len(mems),):
        raise ValueError(f"probabilities must have shape ({len(mems)},), got {probabilities.shape}")
    nonempty = jnp.stack([mem.size > 0 for mem in mems])
    weights = jnp.where(nonempty, probabilities, 0.0)
    weights = weights / jnp.maximum(jnp.sum(weights), jnp.finfo(jnp.float32).tiny)
    return jax.random.categorical(key, jnp.log(weights), shape=shape).astype(INDEX_DTYPE)


def _pick(source: Array, parts: Sequence[Any]) -> Any:
    """Element b of every field from ``parts[source[b]]``: K pytrees with leaves (B, ...)."""

    def pick(*fields: Array) -> Array:
        stacked = jnp.stack(fields)  # (K, B, ...)
        where = source.reshape((1, source.shape[0]) + (1,) * (stacked.ndim - 2))
        return jnp.take_along_axis(stacked, where, axis=0)[0]

    return jax.tree_util.tree_map(pick, *parts)


def plan_without_replacement(
    mems: Sequence[MemoryState], probabilities: Array, key: Array, batches: int, batch_size: int
) -> tuple[Array, Array]:
    """Sources and slots of ``batches`` uniform mini-batches drawn without replacement.

    Each element comes from memory k with probability ``probabilities[k]`` (as in
    :func:`sample_mixture`); within a memory, successive draws walk through a random
    permutation of its filled slots, starting over (same order) only once all were drawn. So an
    experience is drawn at most ⌈draws / size⌉ times, and exactly once while draws <= size.

    Returns:
        (source, indices), each int32 of shape (batches, batch_size).
    """
    if not mems:
        raise ValueError("need at least one memory")
    keys = jax.random.split(key, len(mems) + 1)
    total = batches * batch_size
    source = _mixture_sources(mems, probabilities, keys[0], (total,))
    indices = jnp.zeros((total,), INDEX_DTYPE)
    for k, (mem, k_perm) in enumerate(zip(mems, keys[1:], strict=True)):
        filled = jnp.arange(mem.capacity) < mem.size
        order = jnp.argsort(jnp.where(filled, jax.random.uniform(k_perm, (mem.capacity,)), 2.0))
        mine = source == k
        rank = jnp.cumsum(mine.astype(INDEX_DTYPE)) - 1  # how many draws from k came before
        slot = order[jnp.mod(rank, jnp.maximum(mem.size, 1))].astype(INDEX_DTYPE)
        indices = jnp.where(mine, slot, indices)
    return source.reshape(batches, batch_size), indices.reshape(batches, batch_size)


def gather_mixture(mems: Sequence[MemoryState], source: Array, indices: Array) -> Batch:
    """The batch of slots ``indices`` (B,) of memories ``source`` (B,); weights 1."""
    parts = [gather(mem.storage, jnp.where(source == k, indices, 0)) for k, mem in enumerate(mems)]
    state, action, reward, next_state, terminated, _ = _pick(source, parts)
    weights = jnp.ones(source.shape, STORAGE_DTYPE)
    return Batch(state, action, reward, next_state, terminated, indices, weights, source)


@dataclasses.dataclass(frozen=True)
class Constant:
    """A constant schedule: ``value`` at every step."""

    value: float

    def __post_init__(self) -> None:
        require_number("Constant schedule value", self.value)

    def __call__(self, step: Array) -> Array:
        return jnp.full(jnp.shape(step), self.value, jnp.float32)


@dataclasses.dataclass(frozen=True)
class Linear:
    """Linear from ``start`` (at step ``begin``) to ``end`` (at step ``begin + steps``), then flat.

    E.g. the paper's suggested extension, a mixture β that rises as exploration decays:
    ``Linear(start=0.1, end=0.5, steps=1500)`` over episodes.
    """

    start: float
    end: float
    steps: int
    begin: int = 0

    def __post_init__(self) -> None:
        require_number("Linear schedule start", self.start)
        require_number("Linear schedule end", self.end)
        require_int("Linear schedule steps", self.steps, 1)
        require_int("Linear schedule begin", self.begin, 0)

    def __call__(self, step: Array) -> Array:
        fraction = jnp.clip((jnp.asarray(step, jnp.float32) - self.begin) / self.steps, 0.0, 1.0)
        return (self.start + fraction * (self.end - self.start)).astype(jnp.float32)


def sampler_to_dict(sampler: SamplingPolicy) -> dict[str, Any]:
    """A JSON-able description: ``{"name": ..., **fields}`` (the policy must be registered)."""
    return policy_to_dict(sampler, "sampling")


def sampler_from_dict(spec: dict[str, Any]) -> SamplingPolicy:
    """Inverse of :func:`sampler_to_dict`; raises ValueError on an unknown name or field."""
    return policy_from_dict(spec, "sampling")
