"""Sampling of the JMLR 2018 study: rank-based PER (stratified, importance weights annealed)
and FIS weights from replay counts; in the functional core, the facade and the engine."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy import stats

from retain.agents.ddpg import DDPGConfig
from retain.engine import training
from retain.engine.config import TrainConfig
from retain.engine.driver import run
from retain.memory import (
    FIFO,
    RankPrioritized,
    ReplayCorrected,
    ReplayMemory,
    Uniform,
    core,
    counts_replays,
)
from retain.memory.sampling import draw, fis_weights, plan_episode, sample_mixture


def memory_with_td(td: np.ndarray, capacity: int | None = None) -> core.MemoryState:
    """A FIFO memory holding len(td) experiences whose slot i has |TD error| td[i]."""
    n = len(td)
    mem = core.init(FIFO(), capacity or n, 2, 1)
    states = jnp.arange(2 * n, dtype=jnp.float32).reshape(n, 2)
    items = core.as_experience(states, jnp.zeros((n, 1)), jnp.zeros(n), states)
    mem, _ = core.add(FIFO(), mem, items, jax.random.key(0))
    return core.update_td_errors(mem, jnp.arange(n, dtype=jnp.int32), jnp.asarray(td))


def ranks_of(td: np.ndarray, slots: np.ndarray) -> np.ndarray:
    """0-based rank (largest |TD| first) of each drawn slot."""
    rank_of_slot = np.argsort(np.argsort(-td, kind="stable"), kind="stable")
    return rank_of_slot[slots]


def planned(mem, sampler, draws: int, key: int = 1, progress: float = 0.0):
    source, slots, weights = plan_episode(
        (mem,), (sampler,), jnp.ones(1), jax.random.key(key), 1, draws, progress
    )
    assert np.all(np.asarray(source) == 0)
    return np.asarray(slots[0]), np.asarray(weights[0])


@pytest.mark.parametrize("alpha", [0.7, 1.2])
def test_rank_based_draws_follow_one_over_rank_to_the_alpha(alpha):
    n, draws = 60, 30_000
    td = np.random.default_rng(0).permutation(n).astype(np.float32) + 1.0
    mem = memory_with_td(td)
    slots, _ = planned(mem, RankPrioritized(alpha=alpha, importance=False), draws)
    counts = np.bincount(ranks_of(td, slots), minlength=n)
    expected = (1.0 / np.arange(1, n + 1)) ** alpha
    expected = expected / expected.sum() * draws
    # stratified draws deviate less than independent ones: a chi-square test must pass easily
    assert stats.chisquare(counts, expected).pvalue > 0.01
    assert counts[0] > counts[n // 2] > 0


def test_an_episodes_draws_are_stratified_one_per_equal_probability_segment():
    n, draws = 500, 1600  # the protocol: 16 x 100 draws from one segment each
    td = np.random.default_rng(1).gamma(1.0, size=n).astype(np.float32)
    mem = memory_with_td(td)
    slots, _ = planned(mem, RankPrioritized(importance=False), draws)
    ranks = ranks_of(td, slots)
    cdf = np.cumsum((1.0 / np.arange(1, n + 1)) ** 0.7)
    cdf /= cdf[-1]
    # one draw per segment [j/D, (j+1)/D): the draws up to rank r number D·cdf(r) within 1
    at_most = np.array([(ranks <= r).sum() for r in range(n)])
    assert np.all(np.abs(at_most - draws * cdf) <= 1.0 + 1e-6)
    # independent draws would not be this even (a control for the test's power)
    loose = np.random.default_rng(2).choice(n, draws, p=np.diff(cdf, prepend=0.0))
    spread = np.array([(loose <= r).sum() for r in range(n)])
    assert np.max(np.abs(spread - draws * cdf)) > 3.0


def test_a_single_planned_draw_follows_one_over_rank_to_the_alpha():
    """A memory that gets one draw of an episode (a mixture's rarely chosen memory) draws it
    from the whole distribution, its one segment being [0, 1). Found by the mutation pass:
    the segments' count floored at 2 (the draw from the top half only) survived."""
    n, keys = 8, 4000
    td = np.random.default_rng(5).permutation(n).astype(np.float32) + 1.0
    mem = memory_with_td(td)
    sampler = RankPrioritized(alpha=0.7, importance=False)
    one_draw = jax.vmap(
        lambda k: plan_episode((mem,), (sampler,), jnp.ones(1), k, 1, 1, 0.0)[1][0]
    )  # the slots of an episode of one update of one draw, (keys, 1)
    slots = np.asarray(jax.jit(one_draw)(jax.random.split(jax.random.key(0), keys))).ravel()
    counts = np.bincount(ranks_of(td, slots), minlength=n)
    expected = (1.0 / np.arange(1, n + 1)) ** 0.7
    assert stats.chisquare(counts, expected / expected.sum() * keys).pvalue > 0.001
    assert counts[-1] > 0  # the least likely rank too


def test_a_facade_batch_is_stratified_over_its_own_draws():
    n, batch = 200, 16
    td = np.random.default_rng(3).permutation(n).astype(np.float32)
    mem = memory_with_td(td)
    sampler = RankPrioritized(importance=False)
    cdf = np.cumsum((1.0 / np.arange(1, n + 1)) ** 0.7)
    cdf /= cdf[-1]
    for seed in range(5):
        slots, _ = sampler.draw(mem, jax.random.key(seed), batch)
        ranks = ranks_of(td, np.asarray(slots))
        at_most = np.array([(ranks <= r).sum() for r in range(n)])
        assert np.all(np.abs(at_most - batch * cdf) <= 1.0 + 1e-6)


@pytest.mark.parametrize(("progress", "beta"), [(0.0, 0.5), (0.5, 0.75), (1.0, 1.0)])
def test_importance_weights_match_the_direct_formula_with_beta_annealed(progress, beta):
    n = 80
    td = np.random.default_rng(4).permutation(n).astype(np.float32)
    with jax.enable_x64(True):
        mem = memory_with_td(td, capacity=100)  # 80 of 100 slots filled: N = 80
        slots, weights = planned(mem, RankPrioritized(alpha=0.7), 400, progress=progress)
    p = (1.0 / np.arange(1, n + 1)) ** 0.7
    p /= p.sum()
    w = (n * p) ** -beta
    direct = (w / w.max())[ranks_of(td, slots)]
    np.testing.assert_allclose(weights, direct, rtol=1e-5)
    assert weights.max() <= 1.0


def test_never_replayed_experiences_rank_first():
    td = np.array([0.5, np.inf, 2.0, 0.1], np.float32)
    mem = memory_with_td(td)
    order, _ = RankPrioritized().ranked(mem)
    assert np.asarray(order).tolist() == [1, 2, 0, 3]


def test_only_filled_slots_are_drawn():
    mem = memory_with_td(np.arange(5, dtype=np.float32), capacity=64)
    slots, _ = planned(mem, RankPrioritized(), 999)
    assert set(np.unique(slots)) <= set(range(5))


@pytest.mark.parametrize(("episodes", "counts"), [(3, [0, 1, 2, 5]), (200, [0, 3, 8, 20])])
def test_fis_weights_match_a_direct_binomial_computation(episodes, counts):
    capacity, steps, reuse = 10_000, 200, 8.0
    n = min(episodes, capacity // steps)
    p = min(reuse / n, 1.0)
    direct = stats.binom.sf(np.array(counts) + 1, n, p)
    with jax.enable_x64(True):
        ours = fis_weights(jnp.asarray(counts), jnp.asarray(episodes), capacity, steps, reuse)
    np.testing.assert_allclose(np.asarray(ours), direct, rtol=1e-4, atol=1e-7)


@pytest.mark.parametrize(
    ("episodes", "capacity", "steps", "reuse"),
    [
        (0, 10_000, 200, 0.5),  # before the first episode: n is 1, not 0
        (7, 100, 200, 0.5),  # a memory smaller than an episode: n is still 1
        (50, 1000, 300, 0.5),  # capacity / steps = 3.33: n is its floor, 3
        (3, 10_000, 200, 8.0),  # reuse / n > 1: p is 1, X = n surely
        (2.5, 10_000, 200, 1.0),  # a fractional episode count is floored
    ],
)
def test_fis_weights_follow_the_binomial_at_the_edges_of_n_and_p(episodes, capacity, steps, reuse):
    """The docstring's n = floor(clip(episodes, 1, max(capacity / steps, 1))) and
    p = min(reuse / n, 1), at each clip and the floor, against scipy's binomial survival
    function, with counts below, at and above n."""
    n = int(np.floor(np.clip(episodes, 1.0, max(capacity / steps, 1.0))))
    p = min(reuse / n, 1.0)
    counts = np.array([0, 1, 2, 3, 5], np.int32)
    direct = stats.binom.sf(counts + 1, n, p)
    with jax.enable_x64(True):
        ours = fis_weights(jnp.asarray(counts), jnp.asarray(episodes), capacity, steps, reuse)
    np.testing.assert_allclose(np.asarray(ours), direct, rtol=1e-4, atol=1e-7)


def test_fis_sampler_normalizes_by_the_least_replayed_and_anneals_beta():
    capacity, steps = 1000, 10
    mem = memory_with_td(np.zeros(capacity, np.float32))
    replays = np.random.default_rng(5).integers(0, 12, capacity).astype(np.int32)
    mem = mem._replace(replays=jnp.asarray(replays), count=jnp.asarray(5000, jnp.int32))
    sampler = ReplayCorrected(reuse=8.0, steps_per_episode=steps)
    indices = jnp.arange(capacity, dtype=jnp.int32)
    n, p = capacity // steps, 8.0 / (capacity // steps)  # 500 episodes: n = N / steps = 100
    raw = stats.binom.sf(replays + 1, n, p)
    for progress, beta in ((0.0, 0.5), (1.0, 1.0)):
        with jax.enable_x64(True):
            w = np.asarray(sampler.weights(mem, indices, jnp.asarray(progress)))
        np.testing.assert_allclose(w, (raw / raw.max()) ** beta, rtol=1e-4, atol=1e-7)
    assert w[replays == replays.min()].min() == pytest.approx(1.0)


def test_fis_weights_of_a_memory_not_yet_full_ignore_its_empty_slots():
    """Only filled slots normalize: the least replayed *filled* slot gets weight 1, however
    many empty slots (replays 0) follow it."""
    capacity, filled, steps = 1000, 600, 10
    mem = memory_with_td(np.zeros(filled, np.float32), capacity=capacity)
    replays = np.zeros(capacity, np.int32)
    replays[:filled] = np.random.default_rng(6).integers(3, 12, filled)
    mem = mem._replace(replays=jnp.asarray(replays), count=jnp.asarray(filled, jnp.int32))
    sampler = ReplayCorrected(reuse=8.0, steps_per_episode=steps, beta=1.0, beta_final=1.0)
    indices = jnp.arange(filled, dtype=jnp.int32)
    with jax.enable_x64(True):
        w = np.asarray(sampler.weights(mem, indices, jnp.asarray(0.0)))
    n = filled // steps  # 60 episodes so far, fewer than capacity / steps
    raw = stats.binom.sf(replays[:filled] + 1, n, 8.0 / n)
    np.testing.assert_allclose(w, raw / raw.max(), rtol=1e-4, atol=1e-7)
    assert w[replays[:filled] == 3].min() == pytest.approx(1.0)


def test_fis_weights_are_uniform_when_no_slot_has_anything_to_undo():
    """Every slot replayed so often that P(X > c + 1) = 0: the weights are all 1 (no 0 / 0)."""
    capacity, steps = 100, 10
    mem = memory_with_td(np.zeros(capacity, np.float32))
    mem = mem._replace(
        replays=jnp.full(capacity, 50, jnp.int32), count=jnp.asarray(1000, jnp.int32)
    )
    sampler = ReplayCorrected(reuse=8.0, steps_per_episode=steps)
    w = np.asarray(sampler.weights(mem, jnp.arange(capacity, dtype=jnp.int32), jnp.asarray(0.5)))
    np.testing.assert_array_equal(w, np.ones(capacity, np.float32))


def test_draw_hands_the_training_progress_to_a_sampler_that_anneals():
    """``sampling.draw`` passes ``progress`` to an annealing sampler (its β moves from beta to
    beta_final) and draws the same slots whatever the progress; a sampler's own draw starts at
    progress 0."""
    capacity, steps = 200, 10
    mem = memory_with_td(np.zeros(capacity, np.float32))
    replays = np.random.default_rng(8).integers(0, 12, capacity).astype(np.int32)
    mem = mem._replace(replays=jnp.asarray(replays), count=jnp.asarray(2000, jnp.int32))
    sampler = ReplayCorrected(reuse=8.0, steps_per_episode=steps, beta=0.5, beta_final=1.0)
    key = jax.random.key(3)
    for progress in (0.0, 1.0):
        got = draw(mem, sampler, key, 64, progress=progress)
        expected = sampler.draw(mem, key, 64, progress=progress)
        for a, b in zip(got, expected, strict=True):
            np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    early, late = (draw(mem, sampler, key, 64, progress=p)[1] for p in (0.0, 1.0))
    np.testing.assert_array_equal(np.asarray(sampler.draw(mem, key, 64)[1]), np.asarray(early))
    assert np.all(np.asarray(late) <= np.asarray(early)) and np.any(late < early)


def test_replays_are_counted_by_sampling_and_reset_when_a_slot_is_overwritten():
    assert counts_replays(ReplayCorrected(steps_per_episode=4))
    assert not counts_replays(Uniform()) and not counts_replays(RankPrioritized())
    mem = ReplayMemory(8, 2, 1, sampling=ReplayCorrected(steps_per_episode=4), seed=0)
    for i in range(8):
        mem.add([i, 0.0], [0.0], 0.0, [i, 1.0])
    drawn = np.concatenate([mem.sample(16).indices for _ in range(5)])
    replays = np.asarray(mem.memory_state.replays)
    np.testing.assert_array_equal(replays, np.bincount(drawn, minlength=8))
    mem.add([9.0, 0.0], [0.0], 0.0, [9.0, 1.0])  # FIFO overwrites slot 0
    assert np.asarray(mem.memory_state.replays)[0] == 0
    assert np.asarray(mem.memory_state.replays)[1:].tolist() == replays[1:].tolist()
    again = ReplayMemory.from_bytes(mem.to_bytes())  # counts are saved
    np.testing.assert_array_equal(again.memory_state.replays, mem.memory_state.replays)


def test_uniform_sampling_counts_nothing():
    mem = ReplayMemory(8, 2, 1, seed=0)
    for i in range(8):
        mem.add([i, 0.0], [0.0], 0.0, [i, 1.0])
    mem.sample(16)
    assert not np.asarray(mem.memory_state.replays).any()


def test_a_mixture_stratifies_each_memory_over_the_draws_it_got():
    n = 300
    td = np.random.default_rng(6).permutation(n).astype(np.float32)
    a, b = memory_with_td(td), memory_with_td(td[::-1].copy())
    sampler = RankPrioritized(importance=False)
    source, slots, _ = plan_episode(
        (a, b), (sampler, sampler), jnp.asarray([0.75, 0.25]), jax.random.key(7), 100, 16
    )
    source, slots = np.asarray(source).ravel(), np.asarray(slots).ravel()
    assert 0.7 < np.mean(source == 0) < 0.8
    cdf = np.cumsum((1.0 / np.arange(1, n + 1)) ** 0.7)
    cdf /= cdf[-1]
    for k, metric in ((0, td), (1, td[::-1])):
        ranks = ranks_of(metric, slots[source == k])
        at_most = np.array([(ranks <= r).sum() for r in range(n)])
        assert np.all(np.abs(at_most - len(ranks) * cdf) <= 1.0 + 1e-6)


@pytest.mark.parametrize("bad", [-0.1, 1.5, "half", True])
def test_a_bad_progress_is_refused_and_changes_nothing(bad):
    mem = ReplayMemory(8, 2, 1, sampling=ReplayCorrected(steps_per_episode=4), seed=0)
    mem.add([0.0, 0.0], [0.0], 0.0, [0.0, 1.0])
    before = mem.to_bytes()
    with pytest.raises(ValueError, match="progress"):
        mem.sample(4, progress=bad)
    assert mem.to_bytes() == before


@pytest.mark.parametrize(
    ("make", "field"),
    [
        (lambda: RankPrioritized(alpha=-1.0), "alpha"),
        (lambda: RankPrioritized(importance=1), "importance"),
        (lambda: ReplayCorrected(reuse=0.0), "reuse"),
        (lambda: ReplayCorrected(steps_per_episode=0), "steps_per_episode"),
        (lambda: TrainConfig(sampling="rank-is", is_beta=-1.0), "is_beta"),
        (lambda: TrainConfig(sampling="per"), "sampling"),
    ],
)
def test_bad_sampler_settings_are_refused_by_name(make, field):
    with pytest.raises(ValueError, match=field):
        make()


@pytest.mark.slow
def test_the_engine_runs_every_new_sampler_reproducibly_and_counts_replays():
    base = dict(trials=2, episodes=6, eval_every=3, capacity=400, steps=50)
    for sampling in ("rank", "rank-is", "fis"):
        config = TrainConfig(memory="expl", sampling=sampling, **base)
        first, second = run(config, progress=False), run(config, progress=False)
        for field in ("task", "generalization", "train_reward"):
            np.testing.assert_array_equal(getattr(first, field), getattr(second, field))
        assert np.all(np.isfinite(first.task))
    # the weights and draws matter: uniform sampling gives other results
    uniform = run(TrainConfig(memory="expl", **base), progress=False)
    assert not np.array_equal(uniform.train_reward, first.train_reward)


def test_the_engine_counts_each_draw_in_the_memory_it_came_from():
    """An episode's updates add one replay per batch element to its own memory's slot (what
    FIS weights read), in both memories of a dual layout. Found by the mutation pass: the
    engine passing no sources to count_replays (every count dropped) survived."""
    learner = DDPGConfig(updates_per_episode=4, batch_size=8)
    config = TrainConfig(
        memory="dual", sampling="fis", beta=0.5, trials=1, episodes=3, eval_every=3,
        capacity=400, uniform_capacity=400, steps=50, ddpg=learner,
    )  # fmt: skip
    trial = training.init_trial(config, jax.random.key(0))
    trial, _ = jax.jit(training.episode, static_argnums=0)(config, trial)
    counts = [np.asarray(m.replays) for m in trial.memories]
    assert sum(int(c.sum()) for c in counts) == 4 * 8
    assert all(c.sum() > 0 for c in counts)  # both memories were drawn from
    assert all(np.all(c[50:] == 0) for c in counts)  # only the 50 slots written


def test_ranked_and_its_weights_have_the_documented_shapes_and_dtypes():
    """ranked's order and CDF are (capacity,), the CDF 1 from the last filled rank on; a draw's
    weights are float32 also under x64, with or without importance weights. Found by the
    mutation pass: a CDF one entry longer and weights in the default dtype survived."""
    mem = memory_with_td(np.asarray([0.3, 2.0, 0.1, 1.0], np.float32), capacity=6)
    order, cdf = RankPrioritized().ranked(mem)
    assert order.shape == cdf.shape == (6,) and order.dtype == jnp.int32
    np.testing.assert_array_equal(np.asarray(cdf)[3:], 1.0)  # ranks 4 (the size) to 6
    assert np.all(np.diff(np.asarray(cdf)[:4]) > 0)
    with jax.enable_x64(True):
        for importance in (False, True):
            sampler = RankPrioritized(importance=importance)
            _, weights = sampler.draw(mem, jax.random.key(0), 8, 0.5)
            assert weights.dtype == jnp.float32, importance


def test_a_mixture_needs_one_sampler_per_memory():
    """Found by the mutation pass: the check passing a count mismatch (`or` → `and`)."""
    mem = memory_with_td(np.asarray([1.0, 2.0], np.float32))
    for mems, samplers in (((mem, mem), (Uniform(),)), ((mem,), (Uniform(), Uniform())), ((), ())):
        match = f"need one sampler per memory, got {len(mems)} and {len(samplers)}"
        with pytest.raises(ValueError, match=match):
            sample_mixture(mems, samplers, jnp.ones(max(len(mems), 1)), jax.random.key(0), 4)
        with pytest.raises(ValueError, match=match):
            plan_episode(mems, samplers, jnp.ones(max(len(mems), 1)), jax.random.key(0), 1, 4)
