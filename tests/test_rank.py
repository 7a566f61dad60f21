"""Stochastic-rank retention (JMLR 2018): Expl(α), StochasticTDE(α), the exploration field."""

from __future__ import annotations

import io
import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from retain.engine.config import TrainConfig
from retain.engine.driver import run
from retain.memory import FIFO, Expl, ReplayMemory, StochasticTDE, core
from retain.memory.memory_file import digest as _digest
from retain.memory.rank import rank_probabilities, segment_bounds


def full_memory(policy, capacity: int, exploration: np.ndarray) -> core.MemoryState:
    """A full memory whose slot i holds exploration effect ``exploration[i]``, refreshed."""
    mem = core.init(policy, capacity, 2, 1)
    states, actions = jnp.zeros((capacity, 2)), jnp.zeros((capacity, 1))
    rewards, explored = jnp.zeros(capacity), jnp.asarray(exploration, jnp.float32)
    items = core.as_experience(states, actions, rewards, states, False, explored)
    mem, _ = core.add(policy, mem, items, jax.random.key(0))
    return core.refresh(policy, mem)


@pytest.mark.parametrize(("capacity", "alpha", "buckets"), [(1000, 1.2, 50), (300, 0.5, 200)])
def test_segments_cover_the_ranks_by_equal_probability_mass(capacity, alpha, buckets):
    lo, hi = (np.array(b) for b in segment_bounds(capacity, alpha, buckets))
    assert lo[0] == 0 and hi[-1] == capacity - 1 and np.all(lo <= hi)
    assert np.all(np.diff(lo) >= 0) and np.all(np.diff(hi) >= 0)
    assert np.all(lo[1:] <= hi[:-1] + 1)  # no rank is left out
    cdf = np.cumsum(rank_probabilities(capacity, alpha))
    for k in range(buckets):  # segment k's mass interval meets exactly the ranks lo..hi
        below = cdf[lo[k] - 1] if lo[k] else 0.0
        assert below <= k / buckets < cdf[lo[k]] or lo[k] == capacity - 1
        assert cdf[hi[k]] >= (k + 1) / buckets - 1e-12
    # α = 1.2: rank 1 holds ~a fifth of the mass, so it alone fills the first segments
    assert (hi == 0).sum() >= 5 if alpha == 1.2 else True


@pytest.mark.parametrize("alpha", [0.5, 1.2])
def test_overwritten_ranks_follow_one_over_i_to_the_alpha(alpha):
    capacity, buckets, draws = 400, 20, 20_000
    rng = np.random.default_rng(0)
    exploration = rng.permutation(capacity).astype(np.float32)  # slot -> metric (unique)
    policy = Expl(alpha, buckets)
    mem = full_memory(policy, capacity, exploration)
    rank_of_slot = np.argsort(np.argsort(exploration))  # 0 = least exploratory

    @jax.jit
    def chosen(count, key):
        return policy.select(mem._replace(count=count), None, key)[0]

    counts = jnp.arange(draws, dtype=jnp.int32)
    slots = jax.vmap(chosen)(counts, jax.random.split(jax.random.key(1), draws))
    ranks = rank_of_slot[np.asarray(slots)]
    # the empirical CDF of the ranks against the CDF of P(i) ∝ (1/i)^α: within what the
    # stratification allows (1/K) plus sampling error (Kolmogorov-Smirnov, ~5 sigma)
    empirical = np.cumsum(np.bincount(ranks, minlength=capacity)) / draws
    expected = np.cumsum(rank_probabilities(capacity, alpha))
    assert np.max(np.abs(empirical - expected)) < 1 / buckets + 1.63 / np.sqrt(draws) * 3
    # consecutive writes cycle through the segments: write t draws within segment t mod K
    lo, hi = (np.array(b) for b in segment_bounds(capacity, alpha, buckets))
    segment = np.arange(draws) % buckets
    assert np.all((lo[segment] <= ranks) & (ranks <= hi[segment]))


def test_alpha_zero_overwrites_uniformly_and_expl_keeps_exploratory_experiences():
    rng = np.random.default_rng(2)
    capacity, offers = 100, 3000
    stream = rng.exponential(size=offers).astype(np.float32)
    kept = {}
    for name, policy in (("expl", Expl(1.2, 50)), ("uniform", Expl(0.0, 50)), ("fifo", FIFO())):
        memory = ReplayMemory(capacity, 1, 1, retention=policy, seed=0)
        zeros = np.zeros((offers, 1), np.float32)
        memory.add_batch(zeros, zeros, np.zeros(offers), zeros, exploration=stream)
        kept[name] = np.asarray(memory.memory_state.storage.exploration)
    # FIFO keeps the last 100; α = 0 overwrites uniform ranks (like reservoir-less random
    # overwrites: a mix of old and new); α = 1.2 keeps the most exploratory far more often.
    np.testing.assert_array_equal(np.sort(kept["fifo"]), np.sort(stream[-capacity:]))
    assert kept["expl"].mean() > 2.0 * kept["uniform"].mean() > 2.0 * 0.5
    assert np.median(kept["expl"]) > np.quantile(stream, 0.8)


def test_facade_refreshes_every_period_also_inside_a_batch():
    rng = np.random.default_rng(3)
    values = rng.uniform(size=95).astype(np.float32)
    zeros = np.zeros((95, 1), np.float32)
    batched = ReplayMemory(30, 1, 1, retention=Expl(1.2, 10), seed=0)
    batched.add_batch(zeros, zeros, np.zeros(95), zeros, exploration=values)
    single = ReplayMemory(30, 1, 1, retention=Expl(1.2, 10), seed=0)
    for i in range(95):
        single.add(zeros[i], zeros[i], 0.0, zeros[i], exploration=values[i])
    # both refreshed after offer 90: the order is the ranking of the contents at that point
    for memory in (batched, single):
        state = memory.memory_state
        order = np.asarray(state.aux.order)
        at_90 = np.asarray(state.storage.exploration).copy()
        assert len(memory) == 30 and memory.offered == 95
        # the 5 writes since offer 90 changed 5 slots at most; the others are ranked in order
        ranked = at_90[order]
        assert np.sum(np.diff(ranked) < 0) <= 10


def test_stochastic_tde_and_expl_train_in_the_engine():
    base = TrainConfig(trials=2, episodes=6, eval_every=3, steps=20, capacity=50)
    for memory in ("expl", "tde-rank"):
        config = TrainConfig(**{**base.__dict__, "memory": memory, "rank_alpha": 0.5})
        result = run(config, progress=False)
        assert np.all(np.isfinite(result.task))
    assert isinstance(config.layout.memories[0].retention, StochasticTDE)
    assert config.layout.memories[0].retention == StochasticTDE(0.5, 20)
    with pytest.raises(ValueError, match="rank_alpha"):
        TrainConfig(memory="expl", rank_alpha=-1.0)


def test_engine_rollouts_record_the_exploration_effect():
    config = TrainConfig(trials=1, episodes=2, eval_every=1, steps=20, capacity=100)
    from retain.engine.training import init_trial, rollout

    trial = init_trial(config, jax.random.key(0))
    episode, _, _ = rollout(config, trial, jax.random.key(1))
    explored = np.asarray(episode.exploration)
    assert explored.shape == (20,) and np.all(explored >= 0) and np.any(explored > 0)
    assert np.all(explored <= 2.0)  # |a - μ| <= 2 per dimension in [-1, 1] units


def test_policies_validate_and_round_trip_through_a_saved_memory(tmp_path):
    with pytest.raises(ValueError, match="expl alpha"):
        Expl(-0.5)
    with pytest.raises(ValueError, match="tde-rank buckets"):
        StochasticTDE(1.2, 0)
    memory = ReplayMemory(20, 2, 1, retention=Expl(0.5, 5), seed=1)
    rng = np.random.default_rng(4)
    for _ in range(33):
        memory.add(rng.normal(size=2), rng.normal(size=1), 0.0, rng.normal(size=2),
                   exploration=rng.uniform())  # fmt: skip
    loaded = ReplayMemory.load(memory.save(tmp_path / "m.npz"))
    assert loaded.retention == Expl(0.5, 5)
    np.testing.assert_array_equal(
        loaded.memory_state.storage.exploration, memory.memory_state.storage.exploration
    )
    np.testing.assert_array_equal(loaded.memory_state.aux.order, memory.memory_state.aux.order)


def test_memory_files_from_before_the_exploration_field_still_load():
    memory = ReplayMemory(10, 2, 1, retention=FIFO(), seed=0)
    memory.add([0.1, 0.2], [0.3], 1.0, [0.4, 0.5])
    with np.load(io.BytesIO(memory.to_bytes())) as data:
        meta = json.loads(str(data["meta"]))
        arrays = {k: data[k] for k in data.files if k not in ("meta", "storage.exploration")}
    meta["sha256"] = _digest(arrays)
    old = io.BytesIO()
    np.savez(old, meta=np.array(json.dumps(meta)), **arrays)
    loaded = ReplayMemory.from_bytes(old.getvalue())
    np.testing.assert_array_equal(loaded.states, memory.states)
    assert np.all(np.asarray(loaded.memory_state.storage.exploration) == 0)
