"""Stochastic-rank retention (de Bruin et al., JMLR 2018): overwrite the less useful more often.

Once the memory is full, the stored experiences are ranked by a usefulness metric, least useful
first (rank 1), and the experience at rank i is overwritten with probability ∝ (1/i)^α. As in
the authors' code the ranking is computed once per period (an episode, ``buckets`` offers), not
at every write, and the (1/i)^α distribution is cut into ``buckets`` = K segments of equal
probability mass that consecutive writes cycle through (write t draws uniformly among the ranks
of segment t mod K), which stratifies the draws.

* :class:`Expl`: metric = the exploration effect ‖a - μ(s)‖₁ / A recorded with each experience
  (:attr:`Experience.exploration`): experiences whose action was close to the policy's own are
  overwritten first, so that exploratory actions stay when exploration decays.
* :class:`StochasticTDE`: metric = |TD error| (new experiences +inf until replayed).

The period's re-ranking is :func:`refresh` (:func:`retain.memory.core.refresh`): the training
engine calls it after every episode's writes, :class:`~retain.memory.replay.ReplayMemory`
whenever its offers reach a multiple of ``buckets``.
"""

from __future__ import annotations

import dataclasses
import functools
from typing import Any, ClassVar, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from retain._checks import require_int, require_number
from retain.memory.policy import RetentionPolicy, register_retention
from retain.memory.storage import INDEX_DTYPE, Experience, MemoryState

Array = jax.Array

__all__ = ["Expl", "RankAux", "StochasticTDE", "rank_probabilities", "segment_bounds"]


class RankAux(NamedTuple):
    """Stochastic-rank state.

    Attributes:
        order: the slots sorted by the metric at the last refresh, least useful first,
            int32 (capacity,); ``order[i]`` holds rank i + 1.
    """

    order: Array


def rank_probabilities(capacity: int, alpha: float) -> np.ndarray:
    """P(rank i) ∝ (1/i)^α for i = 1..capacity, float64 (capacity,)."""
    weights = (1.0 / np.arange(1, capacity + 1, dtype=np.float64)) ** alpha
    return weights / weights.sum()


@functools.cache
def segment_bounds(capacity: int, alpha: float, buckets: int) -> tuple[tuple[int, ...], ...]:
    """The ranks each of ``buckets`` segments of equal probability mass spans: segment k covers
    the mass [k/K, (k+1)/K) of P(i) ∝ (1/i)^α, i.e. the 0-based ranks lo_k..hi_k (inclusive)
    whose probability intervals meet it. A heavy rank spans several segments (α = 1.2 gives
    rank 1 about a fifth of the mass), a segment of the tail many ranks. Returns (lo, hi), each
    a tuple of K ints, non-decreasing, lo_0 = 0, hi_{K-1} = capacity - 1."""
    cdf = np.cumsum(rank_probabilities(capacity, alpha))
    cdf[-1] = 1.0
    k = np.arange(buckets)
    lo = np.searchsorted(cdf, k / buckets, side="right")
    hi = np.searchsorted(cdf, (k + 1) / buckets, side="left")
    lo, hi = np.minimum(lo, capacity - 1), np.minimum(np.maximum(hi, lo), capacity - 1)
    return tuple(int(v) for v in lo), tuple(int(v) for v in hi)


def _select(policy: Any, mem: MemoryState, key: Array) -> tuple[Array, Array]:
    lo, hi = (
        jnp.asarray(b, INDEX_DTYPE)
        for b in segment_bounds(mem.capacity, policy.alpha, policy.buckets)
    )
    segment = mem.count % policy.buckets  # consecutive writes cycle through the segments
    low, span = lo[segment], hi[segment] - lo[segment] + 1
    rank = low + jnp.floor(jax.random.uniform(key) * span).astype(INDEX_DTYPE)
    rank = jnp.minimum(rank, hi[segment])
    return mem.aux.order[rank].astype(INDEX_DTYPE), jnp.bool_(True)


def _ranking(metric: Array, size: Array) -> Array:
    """Slots by ``metric`` ascending, filled slots first (an empty slot ranks last); ties to
    the lower slot. int32 (capacity,)."""
    filled = jnp.arange(metric.shape[0]) < size
    key = jnp.where(filled, metric.astype(jnp.float32), jnp.inf)
    return jnp.argsort(key, stable=True).astype(INDEX_DTYPE)


class _StochasticRank(RetentionPolicy):
    """What both stochastic-rank policies share; each says only which metric it ranks by."""

    alpha: float
    buckets: int
    name: ClassVar[str]

    def __post_init__(self) -> None:
        require_number(f"{self.name} alpha", self.alpha, 0.0)
        require_int(f"{self.name} buckets", self.buckets, 1)
        object.__setattr__(self, "alpha", float(self.alpha))

    def metric(self, mem: MemoryState) -> Array:
        """Each slot's usefulness, (capacity,); the smallest is overwritten most often."""
        raise NotImplementedError

    @property
    def refresh_period(self) -> int:
        """Offers between refreshes in :class:`~retain.memory.replay.ReplayMemory`."""
        return self.buckets

    def init_aux(self, capacity: int, state_dim: int, action_dim: int) -> RankAux:
        return RankAux(jnp.arange(capacity, dtype=INDEX_DTYPE))

    def select(self, mem: MemoryState, item: Experience, key: Array) -> tuple[Array, Array]:
        return _select(self, mem, key)

    def refresh(self, mem: MemoryState) -> RankAux:
        """The ranking of the memory's contents now (once per period)."""
        return RankAux(_ranking(self.metric(mem), mem.size))


@register_retention
@dataclasses.dataclass(frozen=True)
class Expl(_StochasticRank):
    """Exploration-based stochastic-rank retention: overwrite rank i ∝ (1/i)^α, ranked by the
    exploration effect ‖a - μ(s)‖₁ / A (smallest first). See the module.

    Args:
        alpha: rank exponent; 0 overwrites uniformly, larger concentrates on the least
            exploratory. The authors' standard is 1.2 (they also ran 0.25, 0.5, 1.0).
        buckets: K, the equal-probability segments and the refresh period in offers (the
            steps per episode: 200).
    """

    alpha: float = 1.2
    buckets: int = 200

    name: ClassVar[str] = "expl"
    needs_exploration: ClassVar[bool] = True

    def metric(self, mem: MemoryState) -> Array:
        return mem.storage.exploration


@register_retention
@dataclasses.dataclass(frozen=True)
class StochasticTDE(_StochasticRank):
    """TD-error stochastic-rank retention: overwrite rank i ∝ (1/i)^α, ranked by |TD error|
    (smallest first; a new experience's is +inf until it is replayed). See the module.

    Args:
        alpha: rank exponent (the authors': 1.2).
        buckets: K, the equal-probability segments and the refresh period in offers (200).
    """

    alpha: float = 1.2
    buckets: int = 200

    name: ClassVar[str] = "tde-rank"
    uses_td_errors: ClassVar[bool] = True

    def metric(self, mem: MemoryState) -> Array:
        return mem.td_error
