"""Sampling policies: which stored experiences a mini-batch contains.

* :class:`Uniform`: every filled slot equally likely.
* :class:`Prioritized`: proportional prioritized replay (Schaul et al. 2016),
  P(i) = p_i^α / Σ_k p_k^α with p_i = |δ_i| + ε, importance weights w_i = (n P(i))^-β / max_k w_k.
  Experiences never replayed (|δ| = +inf) get the largest finite priority in the memory.
* :class:`RankPrioritized`: rank-based prioritized replay (Schaul et al. 2016; the authors'
  JMLR 2018 study), P(i) ∝ (1/rank_i)^α by |TD error| descending, stratified over
  equal-probability segments, optional importance weights with β annealed over training.
* :class:`ReplayCorrected`: uniform sampling with FIS weights, which undo the bias of a memory
  that keeps some experiences longer than FIFO would (from per-slot replay counts).
* :func:`sample_mixture`: each element of a batch comes from memory k with probability p_k (the
  paper's β for the two-memory method); :class:`Linear` and :class:`Constant` schedule it.
  :func:`mixture_sources` is its choice of memory alone, for facades whose storage is not a
  retain memory (SB3's and TorchRL's recent buffers).

Sampling from an empty memory inside ``jit`` cannot raise; it returns slot 0 (zeros). The
imperative :class:`~retain.memory.replay.ReplayMemory` checks and raises instead.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from typing import Any, ClassVar, NamedTuple

import jax
import jax.numpy as jnp
from jax.scipy.special import betainc

from retain._checks import require_int, require_number, require_positive
from retain.memory.policy import SamplingPolicy, policy_from_dict, policy_to_dict, register_sampling
from retain.memory.retention import density_dtype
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
class Uniform(SamplingPolicy):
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
class Prioritized(SamplingPolicy):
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


def _annealed(start: float, end: float, progress: Array) -> Array:
    """start + (end - start) · clip(progress, 0, 1): an exponent annealed over training."""
    fraction = jnp.clip(jnp.asarray(progress, jnp.float32), 0.0, 1.0)
    return start + fraction * (end - start)


@register_sampling
@dataclasses.dataclass(frozen=True)
class RankPrioritized(SamplingPolicy):
    """Rank-based prioritized replay: P(i) ∝ (1/rank_i)^α, rank 1 = the largest |TD error|
    (never-replayed experiences, |δ| = +inf, rank first).

    Draws are stratified: a batch of B (or, in the engine, an episode's updates × B draws at
    once) takes one draw from each of B equal-probability segments of the rank distribution,
    by the inverse CDF at a uniform point of the segment. The engine sorts by |TD error| once per
    episode (the priorities are refreshed once per episode, as in the authors' code); a
    ``draw`` outside the engine sorts at every call.

    Args:
        alpha: rank exponent α (0.7: the authors' and Schaul et al.'s).
        importance: also return importance weights w_i = (N·P(i))^-β / max_k w_k ("PER+IS");
            False: weights 1 ("PER").
        beta: the weights' exponent at the start of training.
        beta_final: the exponent at the end; β rises linearly with training progress.
    """

    alpha: float = 0.7
    importance: bool = True
    beta: float = 0.5
    beta_final: float = 1.0

    name: ClassVar[str] = "rank"
    uses_td_errors: ClassVar[bool] = True
    anneals: ClassVar[bool] = True
    plans_episodes: ClassVar[bool] = True

    def __post_init__(self) -> None:
        require_number("RankPrioritized alpha", self.alpha, 0.0)
        require_number("RankPrioritized beta", self.beta, 0.0)
        require_number("RankPrioritized beta_final", self.beta_final, 0.0)
        if not isinstance(self.importance, bool):
            raise ValueError(f"RankPrioritized importance must be a bool, got {self.importance!r}")

    def ranked(self, mem: MemoryState) -> tuple[Array, Array]:
        """(order, cdf): the filled slots by |TD error| descending (``order[r]`` holds rank
        r + 1; empty slots last), int32 (capacity,); and the CDF of P(rank) over the filled
        ranks, (capacity,) in the default float type (float64 under x64), 1 from rank
        ``size`` on."""
        filled = jnp.arange(mem.capacity) < mem.size
        order = jnp.argsort(jnp.where(filled, -mem.td_error, jnp.inf), stable=True)
        ranks = jnp.arange(1, mem.capacity + 1, dtype=density_dtype())
        weights = jnp.where(ranks <= mem.size, ranks ** (-self.alpha), 0.0)
        cdf = jnp.cumsum(weights)
        return order.astype(INDEX_DTYPE), cdf / jnp.maximum(cdf[-1], jnp.finfo(cdf.dtype).tiny)

    def at(
        self, mem: MemoryState, ranked: tuple[Array, Array], u: Array, progress: Array
    ) -> tuple[Array, Array]:
        """(slots, weights) at the points ``u`` in [0, 1) of the rank CDF (any shape)."""
        order, cdf = ranked
        size = jnp.maximum(mem.size, 1)
        rank = jnp.clip(jnp.searchsorted(cdf, u.astype(cdf.dtype), side="right"), 0, size - 1)
        slots = order[rank].astype(INDEX_DTYPE)
        if not self.importance:
            return slots, jnp.ones(u.shape, STORAGE_DTYPE)
        beta = _annealed(self.beta, self.beta_final, progress)
        # w / max w = (N P(r))^-β / (N P(N))^-β = (r / N)^(αβ), the largest weight at rank N
        weights = ((rank + 1).astype(cdf.dtype) / size) ** (self.alpha * beta)
        return slots, weights.astype(STORAGE_DTYPE)

    def draw(
        self, mem: MemoryState, key: Array, batch_size: int, progress: Array | float = 0.0
    ) -> tuple[Array, Array]:
        """(indices (B,), weights (B,)): one draw from each of B equal-probability segments,
        in random order; ``progress`` in [0, 1] sets β."""
        k_u, k_order = jax.random.split(key)
        spread = jax.random.uniform(k_u, (batch_size,), density_dtype())
        u = (jnp.arange(batch_size, dtype=density_dtype()) + spread) / batch_size
        u = jax.random.permutation(k_order, u)
        return self.at(mem, self.ranked(mem), u, jnp.asarray(progress, jnp.float32))

    def plan(
        self, mem: MemoryState, key: Array, position: Array, count: Array, progress: Array
    ) -> tuple[Array, Array]:
        """An episode's draws at once, ranked once: draw j of ``count`` (its ``position``,
        shape (D,); positions >= count are unused) falls in segment perm(j) of ``count``
        equal-probability segments. Returns (slots (D,), weights (D,))."""
        k_perm, k_u = jax.random.split(key)
        d = position.shape[0]
        unused = jnp.arange(d) >= count
        perm = jnp.argsort(jnp.where(unused, 2.0, jax.random.uniform(k_perm, (d,))))
        segment = perm[jnp.clip(position, 0, d - 1)].astype(density_dtype())
        u = (segment + jax.random.uniform(k_u, (d,), density_dtype())) / jnp.maximum(count, 1)
        return self.at(mem, self.ranked(mem), jnp.minimum(u, 1.0), progress)


def fis_weights(
    replays: Array, episodes: Array, capacity: int, steps_per_episode: int, reuse: float
) -> Array:
    """Unnormalized FIS weights P(X > c + 1) for replay counts c, X ~ Binomial(n, p) with
    n = min(episodes, capacity / steps_per_episode) (at least 1) and p = min(reuse / n, 1): the
    chance that an experience a FIFO memory of this capacity held would have been replayed more
    often than this one so far. Shapes: replays (...) int, episodes () -> (...) float32."""
    n = jnp.clip(jnp.asarray(episodes, jnp.float32), 1.0, max(capacity / steps_per_episode, 1.0))
    n = jnp.floor(n)
    p = jnp.minimum(reuse / n, 1.0)
    k = jnp.asarray(replays, jnp.float32) + 1.0  # P(X > k) = 1 - P(X <= k)
    # P(X <= k) = I_{1-p}(n - k, k + 1) for 0 <= k < n; 1 for k >= n
    below = jnp.where(k < n, betainc(jnp.maximum(n - k, 1.0), k + 1.0, 1.0 - p), 1.0)
    return jnp.clip(1.0 - below, 0.0, 1.0).astype(jnp.float32)


@register_sampling
@dataclasses.dataclass(frozen=True)
class ReplayCorrected(SamplingPolicy):
    """Uniform sampling with FIS weights ("Uniform+FIS", JMLR 2018): an experience replayed c
    times so far gets weight ∝ P(X > c + 1) (see :func:`fis_weights`), raised to β and divided
    by the largest weight in the memory, so experiences a retention policy kept longer than
    FIFO would have count less. Needs the memory's replay counts (the engine and
    ``ReplayMemory.sample`` keep them for this sampler).

    Args:
        reuse: expected replays of an experience over a FIFO lifetime (8: the authors').
        steps_per_episode: offers per episode (n counts episodes as memory.count / this).
        beta: the exponent at the start of training; beta_final: at the end (linear).
    """

    reuse: float = 8.0
    steps_per_episode: int = 200
    beta: float = 0.5
    beta_final: float = 1.0

    name: ClassVar[str] = "fis"
    counts_replays: ClassVar[bool] = True
    anneals: ClassVar[bool] = True

    def __post_init__(self) -> None:
        require_positive("ReplayCorrected reuse", self.reuse)
        require_int("ReplayCorrected steps_per_episode", self.steps_per_episode, 1)
        require_number("ReplayCorrected beta", self.beta, 0.0)
        require_number("ReplayCorrected beta_final", self.beta_final, 0.0)

    def weights(self, mem: MemoryState, indices: Array, progress: Array) -> Array:
        """FIS weights of slots ``indices`` (B,), in (0, 1], the memory's largest = 1."""
        episodes = mem.count // self.steps_per_episode
        filled = jnp.arange(mem.capacity) < mem.size
        fewest = jnp.min(jnp.where(filled, mem.replays, jnp.iinfo(INDEX_DTYPE).max))
        raw = fis_weights(
            mem.replays[indices], episodes, mem.capacity, self.steps_per_episode, self.reuse
        )
        top = fis_weights(fewest, episodes, mem.capacity, self.steps_per_episode, self.reuse)
        beta = _annealed(self.beta, self.beta_final, progress)
        ratio = raw / jnp.where(top > 0, top, 1.0)
        weights = jnp.where(top > 0, ratio**beta, 1.0)  # nothing to undo: uniform
        return weights.astype(STORAGE_DTYPE)

    def draw(
        self, mem: MemoryState, key: Array, batch_size: int, progress: Array | float = 0.0
    ) -> tuple[Array, Array]:
        """(indices (B,), weights (B,)): uniform slots (the same as :class:`Uniform` with the
        same key) and their FIS weights; ``progress`` in [0, 1] sets β."""
        indices, _ = Uniform().draw(mem, key, batch_size)
        return indices, self.weights(mem, indices, jnp.asarray(progress, jnp.float32))


#: Kept for annotations: any sampling policy.
Sampler = SamplingPolicy


def draw(
    mem: MemoryState, sampler: Sampler, key: Array, batch_size: int, progress: Array | float = 0.0
) -> tuple[Array, Array]:
    """``sampler.draw``, given the training ``progress`` in [0, 1] if it anneals (its
    ``anneals``, e.g. an importance exponent). (indices (B,), weights (B,))."""
    if sampler.anneals:
        return sampler.draw(mem, key, batch_size, progress=progress)
    return sampler.draw(mem, key, batch_size)


def sample(
    mem: MemoryState, sampler: Sampler, key: Array, batch_size: int, progress: Array | float = 0.0
) -> Batch:
    """One mini-batch of ``batch_size`` experiences from one memory; ``progress`` in [0, 1]
    (training done) sets annealed exponents (:class:`RankPrioritized`, :class:`ReplayCorrected`)."""
    indices, weights = draw(mem, sampler, key, batch_size, progress)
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
    progress: Array | float = 0.0,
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
        sample(mem, s, k, batch_size, progress)
        for mem, s, k in zip(mems, samplers, keys[1:], strict=True)
    ]
    return _pick(source, parts)._replace(source=source)


def _mixture_sources(
    mems: Sequence[MemoryState], probabilities: Array, key: Array, shape: tuple[int, ...]
) -> Array:
    """Which memory each draw comes from: categorical over the non-empty memories. int32."""
    return mixture_sources(jnp.stack([mem.size for mem in mems]), probabilities, key, shape)


def mixture_sources(
    sizes: Array, probabilities: Array, key: Array, shape: tuple[int, ...]
) -> Array:
    """Which of K memories each of ``shape`` draws comes from: memory k with probability
    ``probabilities[k]`` (K,), the empty ones (``sizes[k] == 0``, sizes (K,)) excluded and the
    rest renormalized. int32 ``shape``. Every mixture draws its sources here: the engine's,
    :class:`~retain.memory.mixture.MixtureMemory`, and the flashbax, SB3 and TorchRL facades."""
    probabilities = jnp.asarray(probabilities, jnp.float32)
    sizes = jnp.asarray(sizes)
    if probabilities.ndim != 1 or probabilities.shape != sizes.shape:
        raise ValueError(
            f"probabilities must have shape ({sizes.shape[0] if sizes.ndim else 0},), got "
            f"{probabilities.shape}"
        )
    nonempty = sizes > 0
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


def plan_episode(
    mems: Sequence[MemoryState],
    samplers: Sequence[Sampler],
    probabilities: Array,
    key: Array,
    batches: int,
    batch_size: int,
    progress: Array | float = 0.0,
) -> tuple[Array, Array, Array]:
    """The sources, slots and weights of an episode's ``batches`` mini-batches, drawn at once
    from the memories as they are before the updates.

    Elements pick memory k with probability ``probabilities[k]`` (as in
    :func:`sample_mixture`). Each sampler's ``plan`` draws its share:
    :class:`RankPrioritized` spreads its draws over as many equal-probability segments as it
    got draws; the protocol's default draws them independently with ``draw``.

    Returns:
        (source, indices, weights), each of shape (batches, batch_size).
    """
    if len(mems) != len(samplers) or not mems:
        raise ValueError(f"need one sampler per memory, got {len(mems)} and {len(samplers)}")
    progress = jnp.asarray(progress, jnp.float32)
    keys = jax.random.split(key, len(mems) + 1)
    total = batches * batch_size
    source = _mixture_sources(mems, probabilities, keys[0], (total,))
    indices = jnp.zeros((total,), INDEX_DTYPE)
    weights = jnp.ones((total,), STORAGE_DTYPE)
    for k, (mem, sampler, k_draw) in enumerate(zip(mems, samplers, keys[1:], strict=True)):
        mine = source == k
        position = jnp.cumsum(mine.astype(INDEX_DTYPE)) - 1  # draws from k before this one
        count = jnp.sum(mine.astype(INDEX_DTYPE))
        slots, w = sampler.plan(mem, k_draw, position, count, progress)
        indices = jnp.where(mine, slots, indices)
        weights = jnp.where(mine, w, weights)
    shape = (batches, batch_size)
    return source.reshape(shape), indices.reshape(shape), weights.reshape(shape)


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
