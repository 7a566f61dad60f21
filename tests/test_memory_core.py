"""Functional memory core: retention policies, sampling, mixture, hypothetical experiences."""

from __future__ import annotations

import dataclasses
import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from retain.envs import magman
from retain.memory import core
from retain.memory.hypothetical import Hypothetical
from retain.memory.retention import FIFO, KDE, TDE, Full, Reservoir, resync
from retain.memory.sampling import (
    Constant,
    Linear,
    Prioritized,
    Uniform,
    mixture_sources,
    sample,
    sample_mixture,
)
from retain.memory.storage import Experience, first_index_of_max, first_index_of_min

S, A = 2, 1
LOW, HIGH = (-1.0, -2.0, 0.0), (1.0, 2.0, 1.0)
POLICIES = {
    "fifo": FIFO(),
    "full": Full(),
    "reservoir": Reservoir(),
    "tde": TDE(),
    "kde": KDE(low=LOW, high=HIGH, C=10.0),
}


@functools.cache
def add_one_jit(retention):
    return jax.jit(functools.partial(core.add_one, retention))


def experience(value: float) -> Experience:
    """A recognizable experience: every field derived from ``value``."""
    return core.as_experience(
        jnp.array([value, -value]) / 100.0,
        jnp.array([abs(value) % 1.0]),
        value,
        jnp.array([value, value]) / 100.0,
        False,
    )


def run_stream(retention, capacity: int, values, seed: int = 0):
    with jax.enable_x64(True):
        mem = core.init(retention, capacity, S, A)
        slots = []
        for t, v in enumerate(values):
            mem, slot = add_one_jit(retention)(mem, experience(v), jax.random.key(seed * 7919 + t))
            slots.append(int(slot))
    return mem, slots


# ------------------------------------------------------------------------- all policies

CAPACITIES = st.sampled_from([1, 3, 8])
STREAMS = st.lists(st.integers(-99, 99).map(float), min_size=0, max_size=30)


@settings(max_examples=25, deadline=None)
@given(name=st.sampled_from(sorted(POLICIES)), capacity=CAPACITIES, values=STREAMS)
def test_size_never_exceeds_capacity(name, capacity, values):
    mem, slots = run_stream(POLICIES[name], capacity, values)
    assert int(mem.size) == min(len(values), capacity)  # every policy fills first
    assert int(mem.count) == len(values)
    assert all(-1 <= s < capacity for s in slots)
    # slots beyond size hold nothing; stored rewards are values that were offered
    rewards = np.asarray(mem.storage.reward)
    assert set(rewards[: int(mem.size)].tolist()) <= set(values)
    assert np.all(rewards[int(mem.size) :] == 0)


@settings(max_examples=25, deadline=None)
@given(capacity=CAPACITIES, values=STREAMS)
def test_fifo_keeps_the_last_capacity_in_order(capacity, values):
    mem, slots = run_stream(FIFO(), capacity, values)
    assert slots == [t % capacity for t in range(len(values))]
    kept = values[-capacity:] if values else []
    oldest = len(values) % capacity if len(values) >= capacity else 0
    rewards = np.asarray(mem.storage.reward)[: int(mem.size)]
    in_age_order = np.roll(rewards, -oldest).tolist()
    assert in_age_order == kept


@settings(max_examples=25, deadline=None)
@given(capacity=CAPACITIES, values=STREAMS)
def test_full_never_overwrites(capacity, values):
    mem, slots = run_stream(Full(), capacity, values)
    assert np.asarray(mem.storage.reward)[: int(mem.size)].tolist() == values[:capacity]
    assert slots[capacity:] == [-1] * max(0, len(values) - capacity)


@settings(max_examples=25, deadline=None)
@given(
    capacity=CAPACITIES,
    values=st.lists(st.integers(-99, 99).map(float), min_size=1, max_size=20),
    errors=st.lists(st.floats(0, 10, allow_nan=False), min_size=8, max_size=8),
    newcomer=st.integers(-99, 99).map(float),
)
def test_tde_overwrites_the_minimum(capacity, values, errors, newcomer):
    retention = TDE()
    mem, _ = run_stream(retention, capacity, values)
    size = int(mem.size)
    replayed = np.arange(size)[: max(size - 1, 0)]  # the last slot stays un-replayed (+inf)
    with jax.enable_x64(True):
        mem = core.update_td_errors(mem, replayed, jnp.asarray(errors[: len(replayed)]))
        td = np.asarray(mem.td_error)
        mem2, slot = add_one_jit(retention)(mem, experience(newcomer), jax.random.key(0))
    if size < capacity:
        assert int(slot) == size
    else:
        assert int(slot) == int(np.argmin(td))  # numpy's argmin: first of the minima
        assert np.isinf(np.asarray(mem2.td_error)[int(slot)])  # new: +inf until replayed


def test_tde_prefers_replayed_over_new():
    mem, _ = run_stream(TDE(), 4, [1.0, 2.0, 3.0, 4.0])
    with jax.enable_x64(True):
        mem = core.update_td_errors(mem, jnp.array([2]), jnp.array([-0.5]))  # |δ| is stored
        assert float(mem.td_error[2]) == 0.5
        mem, slot = add_one_jit(TDE())(mem, experience(9.0), jax.random.key(0))
    assert int(slot) == 2


def test_reservoir_keeps_each_item_with_probability_n_over_t():
    """Over many independent runs each of t items is kept in ~N/t of them."""
    capacity, items, runs = 10, 50, 4000
    retention = Reservoir()
    stream = core.as_experience(
        jnp.zeros((items, S)),
        jnp.zeros((items, A)),
        jnp.arange(items, dtype=jnp.float32),
        jnp.zeros((items, S)),
        False,
    )

    @jax.jit
    def kept(key):
        mem = core.init(retention, capacity, S, A)
        mem, _ = core.add(retention, mem, stream, key)
        return jnp.zeros(items, jnp.int32).at[mem.storage.reward.astype(jnp.int32)].set(1)

    counts = np.asarray(jax.vmap(kept)(jax.random.split(jax.random.key(42), runs))).sum(0)
    p = capacity / items
    z = (counts - runs * p) / np.sqrt(runs * p * (1 - p))
    assert np.all(np.abs(z) < 4.5), z
    assert abs(np.mean(z**2) - 1.0) < 0.5  # the spread matches a binomial's
    # and the first ``capacity`` items are not favoured over the last ones
    assert abs(counts[:10].mean() - counts[-10:].mean()) < 0.1 * runs * p


def test_first_index_helpers_match_numpy():
    rng = np.random.default_rng(0)
    for _ in range(50):
        values = rng.integers(0, 5, size=17).astype(np.float32)
        assert int(first_index_of_max(jnp.asarray(values))) == int(np.argmax(values))
        assert int(first_index_of_min(jnp.asarray(values))) == int(np.argmin(values))
    assert int(first_index_of_min(jnp.array([jnp.inf, 1.0, jnp.inf]))) == 1


@pytest.mark.parametrize("n", [1, 5, 31, 32, 33, 64, 65, 100, 2000])
def test_first_index_of_max_two_level_search_equals_a_flat_one(n):
    """Lengths below one row of 32, whole rows, a shorter last row (holding a larger value, or
    a tie, or less); batched; with ties (few distinct values) and -inf (KDE's empty slots)."""
    rng = np.random.default_rng(n)
    with jax.enable_x64(True):
        search = jax.jit(first_index_of_max)
        search_min = jax.jit(first_index_of_min)
        for levels in (1, 2, 3, 6, 1000):
            values = rng.integers(0, levels, size=(3, n)).astype(np.float64)
            values[rng.random((3, n)) < 0.1] = -np.inf
            expected = np.argmax(values, axis=-1)
            np.testing.assert_array_equal(np.asarray(search(jnp.asarray(values))), expected)
            np.testing.assert_array_equal(np.asarray(search_min(jnp.asarray(-values))), expected)
            one = np.asarray(first_index_of_max(jnp.asarray(values[0], jnp.float32)))
            assert int(one) == expected[0]
        last = np.zeros((2, n))
        last[:, -1] = 1.0  # the maximum in the last slot (a shorter last row, for some n)
        last[1, 0] = 1.0  # ... or tied with the first slot
        np.testing.assert_array_equal(np.asarray(search(jnp.asarray(last))), [n - 1, 0])


# ---------------------------------------------------------------------------------- KDE


def naive_eq7_densities(stored: np.ndarray, retention: KDE) -> np.ndarray:
    """(1/|D|) Σ_j exp(-Σ_d (x_id - x_jd)² / C_d) for every i, from scratch, float64."""
    low, high = np.array(retention.low), np.array(retention.high)
    x = 2.0 * (stored.astype(np.float64) - low) / (high - low) - 1.0
    c_d = 2.0 / retention.C
    return np.exp(-(((x[:, None, :] - x[None, :, :]) ** 2) / c_d).sum(-1)).mean(1)


@settings(max_examples=20, deadline=None)
@given(
    capacity=st.sampled_from([2, 5, 12]),
    points=st.lists(
        st.tuples(st.floats(-1, 1), st.floats(-2, 2), st.floats(0, 1)), min_size=1, max_size=40
    ),
)
def test_kde_slots_equal_naive_eq7_small(capacity, points):
    retention = POLICIES["kde"]
    with jax.enable_x64(True):
        mem = core.init(retention, capacity, S, A)
        stored: list[np.ndarray] = []
        for p in points:
            item = core.as_experience(jnp.array(p[:2]), jnp.array(p[2:]), 0.0, jnp.zeros(2))
            x = np.concatenate([np.asarray(item.state), np.asarray(item.action)])
            mem, slot = add_one_jit(retention)(mem, item, jax.random.key(0))
            if len(stored) < capacity:
                assert int(slot) == len(stored)
                stored.append(x)
            else:
                density = naive_eq7_densities(np.array(stored), retention)
                # Hypothesis builds exact ties (symmetric points); there any maximizer is eq. 7's
                # argmax, and the tie is broken by rounding. Otherwise the slot is the argmax.
                assert density[int(slot)] >= density.max() * (1 - 1e-12)
                stored[int(slot)] = x


def drifting_stream(count: int, seed: int = 0) -> Experience:
    """A non-stationary stream: a cloud whose centre wanders and narrows, like a learner whose
    exploration decays, plus 5% uniform outliers. Shapes (count, 2) and (count, 3)."""
    rng = np.random.default_rng(seed)
    t = np.linspace(0.0, 1.0, count)[:, None]
    centre = np.concatenate(
        [np.sin(6 * t), 0.5 * np.cos(4 * t), np.sin(3 * t) ** 2, 0.5 + 0 * t, 0.3 + 0.2 * t], axis=1
    )
    spread = 0.4 * (1.0 - 0.9 * t)
    x = centre + spread * rng.standard_normal((count, 5))
    outliers = rng.random(count) < 0.05
    x[outliers] = rng.uniform(-1, 1, (outliers.sum(), 5))
    return core.as_experience(x[:, :2], x[:, 2:], np.zeros(count), x[:, :2], False)


KDE5 = KDE(low=(-1.0,) * 5, high=(1.0,) * 5, C=10.0)


def test_kde_slots_agree_with_float64_eq7_on_20000_inserts_at_n_1000():
    """The library's slot (float32 kernel rows, float64 sums) against eq. 7 evaluated in full
    in float64 on the same contents before every insert: docs/protocol.md's bound, at most 1e-4
    of the inserts choosing another slot, each a near-tie (relative density gap <= 1e-5)."""
    capacity, inserts = 1000, 20_000
    stream = drifting_stream(inserts)
    with jax.enable_x64(True):
        mem = core.init(KDE5, capacity, 2, 3)
        mem, slots = jax.jit(functools.partial(core.add, KDE5))(mem, stream, jax.random.key(0))
    slots = np.asarray(slots)
    # The kernel matrix is cached, each entry computed once in float64 from the stored float32
    # values; the reference writes the library's slot, so both always hold the same contents.
    x = np.concatenate([np.asarray(stream.state), np.asarray(stream.action)], 1).astype(np.float64)
    c_d = 2.0 / KDE5.C
    stored = x[:capacity].copy()
    gram = np.exp(-(((stored[:, None] - stored[None]) ** 2) / c_d).sum(-1))
    np.testing.assert_array_equal(slots[:capacity], np.arange(capacity))
    gaps = []
    for t in range(capacity, inserts):
        sums = gram.sum(axis=1)
        chosen = int(slots[t])
        if sums[chosen] != sums.max():
            gaps.append((sums.max() - sums[chosen]) / sums.max())
        stored[chosen] = x[t]
        row = np.exp(-(((stored - x[t]) ** 2) / c_d).sum(-1))
        gram[chosen, :] = row
        gram[:, chosen] = row
    assert len(gaps) <= 1e-4 * (inserts - capacity), gaps
    assert max(gaps, default=0.0) <= 1e-5, gaps
    # The slots really moved around (not a degenerate always-the-same choice).
    assert len(np.unique(slots[capacity:])) > 500


def test_kde_densities_stay_exact_after_250000_inserts():
    capacity, inserts = 1000, 250_000
    stream = drifting_stream(inserts, seed=1)
    with jax.enable_x64(True):
        mem = core.init(KDE5, capacity, 2, 3)
        mem, _ = jax.jit(functools.partial(core.add, KDE5))(mem, stream, jax.random.key(0))
        incremental = np.asarray(mem.aux.kernel_sums)
        exact = np.asarray(KDE5.exact_kernel_sums(mem))
        resynced = np.asarray(resync(KDE5, mem).aux.kernel_sums)
    assert incremental.dtype == np.float64
    relative = np.max(np.abs(incremental - exact) / exact)
    assert relative < 1e-6, relative
    np.testing.assert_array_equal(resynced, exact)


@pytest.mark.parametrize("filled_slots", [1, 3])
def test_kde_densities_of_a_partly_filled_memory_are_eq7_over_what_it_holds(filled_slots):
    """Before the memory is full: eq. 7 averages over the stored experiences only (one alone
    has density k(x, x) = 1), empty slots read 0, and the exact recomputation agrees with the
    incremental sums (it must not count an empty slot)."""
    retention = POLICIES["kde"]
    with jax.enable_x64(True):
        mem = core.init(retention, 8, S, A)
        stored = []
        for value in (3.0, -40.0, 71.0)[:filled_slots]:
            item = experience(value)
            mem, _ = add_one_jit(retention)(mem, item, jax.random.key(0))
            stored.append(np.concatenate([np.asarray(item.state), np.asarray(item.action)]))
        densities = np.asarray(retention.densities(mem))
        exact = np.asarray(retention.exact_kernel_sums(mem))
    np.testing.assert_allclose(
        densities[:filled_slots], naive_eq7_densities(np.array(stored), retention), rtol=1e-6
    )  # float32 kernel rows: within ~1e-7 of float64 eq. 7
    np.testing.assert_array_equal(densities[filled_slots:], 0.0)
    np.testing.assert_allclose(exact, np.asarray(mem.aux.kernel_sums), rtol=1e-12)
    if filled_slots == 1:
        assert densities[0] == 1.0


def test_kde_spreads_contents_more_than_fifo():
    stream = drifting_stream(6000, seed=2)
    with jax.enable_x64(True):
        kept = {}
        for name, retention in (("fifo", FIFO()), ("kde", KDE5)):
            mem = core.init(retention, 300, 2, 3)
            mem, _ = core.add(retention, mem, stream, jax.random.key(0))
            kept[name] = np.asarray(mem.storage.state)
    from retain.memory.diagnostics import coverage

    fifo, kde = (coverage(kept[n], ((-1, -1), (1, 1)), bins=10) for n in ("fifo", "kde"))
    assert kde > 1.5 * fifo


def test_kde_float32_mode_with_resync():
    """Outside x64 the densities are float32; resync() restores them exactly."""
    stream = drifting_stream(3000, seed=3)
    mem = core.init(KDE5, 200, 2, 3)
    assert mem.aux.kernel_sums.dtype == jnp.float32
    mem, _ = core.add(KDE5, mem, stream, jax.random.key(0))
    synced = resync(KDE5, mem)
    np.testing.assert_allclose(mem.aux.kernel_sums, synced.aux.kernel_sums, rtol=1e-4)


def test_kde_rejects_bad_configuration():
    with pytest.raises(ValueError, match=r"C must be a finite number in \(0, inf\)"):
        KDE(low=(0.0,), high=(1.0,), C=0.0)
    with pytest.raises(ValueError, match=r"C must be a finite number in \(0, inf\)"):
        KDE(low=(0.0,), high=(1.0,), C=float("nan"))
    with pytest.raises(ValueError, match="low < high"):
        KDE(low=(0.0, 1.0), high=(1.0, 1.0))
    with pytest.raises(ValueError, match="differ in length"):
        KDE(low=(0.0, 0.0), high=(1.0,))
    with pytest.raises(ValueError, match="finite"):
        KDE(low=(0.0, -np.inf), high=(1.0, 1.0))
    with pytest.raises(ValueError, match="state_dim \\+ action_dim"):
        core.init(KDE(low=(0.0,), high=(1.0,)), 10, 2, 3)


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"capacity": 0}, "capacity"),
        ({"state_dim": 0}, "state_dim"),
        ({"capacity": 2.5}, "capacity"),
        # above the int32 slot indices: refused by name, before the size estimate's MemoryError
        ({"capacity": core.MAX_CAPACITY + 1}, r"capacity must be an int in 1\.\.2147483647"),
    ],
)
def test_init_rejects_bad_sizes(kwargs, match):
    args = {"capacity": 4, "state_dim": 2, "action_dim": 1, **kwargs}
    with pytest.raises(ValueError, match=match):
        core.init(FIFO(), **args)


# ----------------------------------------------------------------------------- vmap/jit


def test_vmapped_memories_equal_separate_runs():
    retention = KDE5
    streams = [drifting_stream(300, seed=s) for s in range(3)]
    stacked = jax.tree_util.tree_map(lambda *xs: jnp.stack(xs), *streams)
    keys = jax.random.split(jax.random.key(0), 3)
    with jax.enable_x64(True):
        empty = core.init(retention, 50, 2, 3)
        batched = jax.tree_util.tree_map(lambda x: jnp.stack([x] * 3), empty)
        run = jax.jit(jax.vmap(functools.partial(core.add, retention)))
        together, slots = run(batched, stacked, keys)
        for i in range(3):
            alone, alone_slots = core.add(retention, empty, streams[i], keys[i])
            np.testing.assert_array_equal(slots[i], alone_slots)
            np.testing.assert_array_equal(together.aux.kernel_sums[i], alone.aux.kernel_sums)


@pytest.mark.parametrize("name", ["fifo", "reservoir", "tde", "kde", "running-kde"])
def test_write_compiler_options_keep_the_bits(name):
    """core.WRITE_COMPILER_OPTIONS (wider vectors) gives the default compilation's bits, for
    10 vmapped memories of 700 slots over 2,000 inserts each (the memories fill, then retain;
    RunningKDE, O(N²) per insert under vmap: 100 slots, 400 inserts)."""
    from retain.memory.retention import RunningKDE

    retention = {**POLICIES, "kde": KDE5, "running-kde": RunningKDE()}[name]
    capacity, inserts = (100, 400) if name == "running-kde" else (700, 2000)
    streams = [drifting_stream(inserts, seed=s) for s in range(10)]
    stacked = jax.tree_util.tree_map(lambda *xs: jnp.stack(xs), *streams)
    keys = jax.random.split(jax.random.key(3), 10)
    with jax.enable_x64(True):
        empty = core.init(retention, capacity, 2, 3)
        batched = jax.tree_util.tree_map(lambda x: jnp.stack([x] * 10), empty)
        write = jax.vmap(functools.partial(core.add, retention))
        default = jax.jit(write)(batched, stacked, keys)
        wide = jax.jit(write, compiler_options=core.WRITE_COMPILER_OPTIONS)(batched, stacked, keys)
    for got, want in zip(
        jax.tree_util.tree_leaves(wide), jax.tree_util.tree_leaves(default), strict=True
    ):
        np.testing.assert_array_equal(got, want)


# ------------------------------------------------------------------------------ sampling


def filled(capacity: int, size: int, retention=None):
    retention = FIFO() if retention is None else retention
    values = [float(v) for v in range(size)]
    mem, _ = run_stream(retention, capacity, values)
    return mem


def test_uniform_sampling_covers_filled_slots_only():
    mem = filled(10, 6)
    batch = sample(mem, Uniform(), jax.random.key(0), 6000)
    counts = np.bincount(np.asarray(batch.indices), minlength=10)
    assert counts[6:].sum() == 0
    assert np.all(np.abs(counts[:6] - 1000) < 150)
    np.testing.assert_array_equal(batch.reward, np.asarray(batch.indices, np.float32))
    np.testing.assert_array_equal(batch.weights, 1.0)


def test_prioritized_sampling_frequencies_and_weights():
    mem = filled(8, 5)
    td = jnp.array([0.1, 1.0, 2.0, 4.0], jnp.float32)  # slot 4 stays +inf: gets the max, 4.0
    mem = core.update_td_errors(mem, jnp.arange(4), td)
    sampler = Prioritized(alpha=0.7, beta=0.5, eps=1e-6)
    priority = (np.array([0.1, 1.0, 2.0, 4.0, 4.0]) + 1e-6) ** 0.7
    probability = priority / priority.sum()
    batch = sample(mem, sampler, jax.random.key(1), 40_000)
    frequency = np.bincount(np.asarray(batch.indices), minlength=8) / 40_000
    np.testing.assert_allclose(frequency[:5], probability, atol=0.01)
    assert frequency[5:].sum() == 0
    expected = (5 * probability) ** -0.5 / (5 * probability.min()) ** -0.5
    np.testing.assert_allclose(
        np.asarray(batch.weights), expected[np.asarray(batch.indices)], rtol=1e-4
    )


def test_prioritized_without_known_errors_is_uniform():
    mem = filled(8, 8)
    batch = sample(mem, Prioritized(), jax.random.key(2), 8000)
    counts = np.bincount(np.asarray(batch.indices), minlength=8)
    assert np.all(np.abs(counts - 1000) < 150)
    np.testing.assert_allclose(batch.weights, 1.0, rtol=1e-5)


def test_bad_sampler_configuration():
    with pytest.raises(ValueError, match="alpha"):
        Prioritized(alpha=-1.0)
    with pytest.raises(ValueError, match="eps"):
        Prioritized(eps=0.0)
    with pytest.raises(ValueError, match="steps"):
        Linear(0.0, 1.0, steps=0)


@pytest.mark.parametrize("beta", [0.0, 0.25, 0.75, 1.0])
def test_mixture_draws_each_memory_with_its_probability(beta):
    first, second = filled(10, 10), filled(20, 20)
    second = second._replace(storage=second.storage._replace(reward=second.storage.reward + 100))
    batch = sample_mixture(
        (first, second),
        (Uniform(), Uniform()),
        jnp.array([1 - beta, beta]),
        jax.random.key(3),
        20_000,
    )
    source = np.asarray(batch.source)
    assert abs(source.mean() - beta) < 0.015
    rewards = np.asarray(batch.reward)
    np.testing.assert_array_equal(rewards >= 100, source == 1)  # fields come from their memory
    np.testing.assert_array_equal(rewards - 100 * source, np.asarray(batch.indices))


def test_mixture_skips_empty_memories():
    with jax.enable_x64(True):
        empty = core.init(FIFO(), 5, S, A)
    batch = sample_mixture(
        (filled(5, 5), empty), (Uniform(), Uniform()), jnp.array([0.5, 0.5]), jax.random.key(4), 500
    )
    assert np.all(np.asarray(batch.source) == 0)


def test_a_mixture_draws_its_sources_with_mixture_sources_which_the_facades_share():
    with jax.enable_x64(True):
        empty = core.init(FIFO(), 5, S, A)
    mems, p, key = (
        (filled(5, 5), empty, filled(8, 8)),
        jnp.array([0.2, 0.3, 0.5]),
        jax.random.key(9),
    )
    batch = sample_mixture(mems, (Uniform(),) * 3, p, key, 400)
    # the engine's and every facade's choice of memory: the first of K + 1 split keys
    sources = mixture_sources(jnp.array([5, 0, 8]), p, jax.random.split(key, 4)[0], (400,))
    np.testing.assert_array_equal(np.asarray(batch.source), np.asarray(sources))
    assert set(np.unique(np.asarray(sources))) == {0, 2}  # the empty memory never drawn
    assert abs(float(np.mean(np.asarray(sources) == 2)) - 0.5 / 0.7) < 0.06
    with pytest.raises(ValueError, match="shape"):
        mixture_sources(jnp.array([5, 8]), p, key, (4,))


def test_draw_sources_is_the_core_mixture_keyed_by_seed_and_count_and_refuses_bad_input():
    from retain.memory.mixture import draw_sources
    from retain.memory.replay import SOURCE_DOMAIN, derived_key

    drawn = draw_sources((10, 3), (0.75, 0.25), 7, 2, 300)
    with jax.enable_x64(True):
        key = derived_key(7, SOURCE_DOMAIN, 2)
        expected = mixture_sources(jnp.array([10, 3]), jnp.array([0.75, 0.25]), key, (300,))
    np.testing.assert_array_equal(drawn, np.asarray(expected))
    assert drawn.dtype == np.int32 and drawn.shape == (300,)
    assert not np.array_equal(drawn, draw_sources((10, 3), (0.75, 0.25), 7, 3, 300))
    assert not draw_sources((10, 0), (0.5, 0.5), 7, 0, 50).any()
    with pytest.raises(ValueError, match="sum to 1"):
        draw_sources((10, 3), (0.5, 0.25), 7, 0, 8)
    with pytest.raises(ValueError, match="empty"):
        draw_sources((0, 0), (0.5, 0.5), 7, 0, 8)
    with pytest.raises(ValueError, match="batch_size"):
        draw_sources((1, 1), (0.5, 0.5), 7, 0, 0)


def test_schedules():
    linear = Linear(start=0.1, end=0.5, steps=100, begin=50)
    np.testing.assert_allclose(
        linear(jnp.array([0, 50, 100, 150, 1000])), [0.1, 0.1, 0.3, 0.5, 0.5], rtol=1e-6
    )
    assert float(Constant(0.25)(jnp.asarray(7))) == 0.25
    # Both schedules answer an array of steps with an array of that shape (β per episode).
    steps = jnp.arange(6).reshape(2, 3)
    for schedule in (Constant(0.25), linear):
        values = schedule(steps)
        assert values.shape == (2, 3) and values.dtype == jnp.float32
    np.testing.assert_array_equal(Constant(0.25)(steps), np.full((2, 3), 0.25, np.float32))


# -------------------------------------------------------------------------- hypothetical


def magman_writer(alpha: float) -> Hypothetical:
    params = magman.MagmanParams()
    return Hypothetical(
        alpha=alpha,
        state_box=params.state_box,
        action_box=params.action_box,
        simulate=functools.partial(magman.transition, params),
    )


def real_batch(count: int) -> Experience:
    return core.as_experience(
        jnp.full((count, 2), 0.01),
        jnp.full((count, 3), 0.3),
        jnp.full((count,), -3.0),
        jnp.full((count, 2), 0.02),
        False,
    )


@pytest.mark.parametrize("alpha", [0.0, 0.5, 1.0])
def test_hypothetical_replacement(alpha):
    params = magman.MagmanParams()
    writer = magman_writer(alpha)
    item, replaced = jax.jit(writer)(jax.random.key(5), real_batch(4000))
    replaced = np.asarray(replaced)
    assert abs(replaced.mean() - alpha) < 0.03
    real = real_batch(4000)
    np.testing.assert_array_equal(
        np.asarray(item.state)[~replaced], np.asarray(real.state)[~replaced]
    )
    fake_states = np.asarray(item.state)[replaced]
    fake_actions = np.asarray(item.action)[replaced]
    if replaced.any():
        assert np.all((fake_states >= params.state_low) & (fake_states <= params.state_high))
        assert np.all((fake_actions >= 0.0) & (fake_actions <= 0.6))
        next_state, reward = magman.transition(params, fake_states, fake_actions)
        # float32 physics on both sides; compared to float32 rounding
        np.testing.assert_allclose(
            np.asarray(item.next_state)[replaced], next_state, rtol=1e-5, atol=1e-7
        )
        np.testing.assert_allclose(np.asarray(item.reward)[replaced], reward, rtol=1e-5, atol=1e-6)


def test_hypothetical_rejects_bad_alpha():
    with pytest.raises(ValueError, match="alpha"):
        magman_writer(1.5)
    with pytest.raises(ValueError, match="synthetic must be one of"):
        dataclasses.replace(magman_writer(0.5), synthetic="B")


@pytest.mark.parametrize("kind", ["A", "S"])
def test_synthetic_kinds_draw_only_their_part(kind):
    params = magman.MagmanParams()
    writer = dataclasses.replace(magman_writer(0.1), synthetic=kind)

    def policy(states):  # a stand-in for the actor: currents from the position
        return jnp.clip(jnp.stack([states[..., 0] * 4 + 0.3] * 3, axis=-1), 0.0, 0.6)

    real = real_batch(20_000)
    item, replaced = jax.jit(lambda k, x: writer(k, x, policy=policy))(jax.random.key(7), real)
    replaced = np.asarray(replaced)
    # the fraction: Binomial(20000, 0.1), within 5 standard deviations
    assert abs(replaced.sum() - 2000) < 5 * np.sqrt(20_000 * 0.1 * 0.9)
    states, actions = np.asarray(item.state)[replaced], np.asarray(item.action)[replaced]
    if kind == "A":  # the visited state, a uniform action
        np.testing.assert_array_equal(states, np.asarray(real.state)[replaced])
        assert actions.std(axis=0).min() > 0.15  # uniform on [0, 0.6]: sd 0.17
    else:  # a uniform state, the policy's action there
        assert states.std(axis=0)[0] > 0.03  # uniform over the rail: sd 0.04
        np.testing.assert_allclose(actions, policy(states), rtol=1e-6)
    next_state, reward = magman.transition(params, states, actions)
    np.testing.assert_allclose(
        np.asarray(item.next_state)[replaced], next_state, rtol=1e-5, atol=1e-7
    )
    np.testing.assert_allclose(np.asarray(item.reward)[replaced], reward, rtol=1e-5, atol=1e-6)
    np.testing.assert_array_equal(
        np.asarray(item.state)[~replaced], np.asarray(real.state)[~replaced]
    )
    if kind == "S":
        with pytest.raises(ValueError, match="needs the policy"):
            writer(jax.random.key(0), real_batch(4))


# -------------------------------------------------------------------------- running KDE


def _running_normalized(x: np.ndarray, low: np.ndarray, high: np.ndarray) -> np.ndarray:
    width = high - low
    ok = np.isfinite(width) & (width > 0)
    centre = np.where(ok, (low + high) / 2, 0.0)
    scale = np.where(ok, 2.0 / np.where(ok, width, 1.0), 0.0)
    return (x - centre) * scale


@pytest.mark.parametrize("drift", [0.0, 0.02])
def test_running_kde_retains_what_naive_eq7_retains_under_the_running_range(drift):
    """Every eviction equals argmax of eq. 7 computed from scratch, with each dimension
    normalized by the range of everything offered before (stationary and drifting streams,
    so the range grows rarely and often)."""
    from retain.memory import ReplayMemory, RunningKDE

    rng = np.random.default_rng(1)
    capacity, count = 25, 300
    points = rng.normal(size=(count, 3)) * [1.0, 5.0, 0.2] + drift * np.arange(count)[:, None]
    points = points.astype(np.float32).astype(np.float64)  # what the memory stores
    memory = ReplayMemory(capacity, 2, 1, retention=RunningKDE(C=10.0), seed=0)
    stored: list[np.ndarray] = []
    low, high = np.full(3, np.inf), np.full(3, -np.inf)
    for point in points:
        if len(stored) < capacity:
            slot = len(stored)
            stored.append(point)
        else:
            x = _running_normalized(np.array(stored), low, high)
            density = np.exp(-5.0 * ((x[:, None] - x[None]) ** 2).sum(-1)).sum(1)
            slot = int(np.argmax(density))
            stored[slot] = point
        low, high = np.minimum(low, point), np.maximum(high, point)
        assert memory.add(point[:2], point[2:], 0.0, point[:2]) == slot
    kept = np.concatenate([memory.states, memory.actions], axis=1)
    np.testing.assert_array_equal(kept, np.array(stored, np.float32))
    x = _running_normalized(np.array(stored), low, high)
    naive = np.exp(-5.0 * ((x[:, None] - x[None]) ** 2).sum(-1)).sum(1) / capacity
    np.testing.assert_allclose(memory.densities, naive, rtol=1e-9)


def test_running_kde_maps_a_dimension_that_never_varied_to_zero():
    """A dimension with no spread yet (one experience, or an action that is always the same)
    separates no points: it is mapped to 0, never divided by its zero width, and a single
    experience has density k(x, x) = 1."""
    from retain.memory import ReplayMemory, RunningKDE

    memory = ReplayMemory(4, 2, 1, retention=RunningKDE(C=10.0), seed=0)
    memory.add([0.1, 0.2], [0.5], 0.0, [0.1, 0.2])
    np.testing.assert_array_equal(memory.densities, [1.0])
    rng = np.random.default_rng(2)
    points = np.concatenate([rng.normal(size=(3, 2)), np.full((3, 1), 0.5)], axis=1)
    for point in points.astype(np.float32).astype(np.float64):
        memory.add(point[:2], point[2:], 0.0, point[:2])
    kept = np.concatenate([memory.states, memory.actions], axis=1).astype(np.float64)
    low, high = kept.min(0), kept.max(0)
    x = _running_normalized(kept, low, high)
    assert np.all(x[:, 2] == 0.0)  # the constant action
    naive = np.exp(-5.0 * ((x[:, None] - x[None]) ** 2).sum(-1)).mean(1)
    np.testing.assert_allclose(memory.densities, naive, rtol=1e-9)


def test_running_kde_updates_incrementally_while_the_range_holds():
    """An experience inside the range seen so far updates the densities by the O(N·D)
    incremental step; only one that widens the range pays the O(N²·D) exact recomputation
    (the branch the class docstring's cost argument rests on). The stored sums are offset by
    1,000 first, so the two branches give different sums: the incremental step keeps the
    offset, the recomputation drops it."""
    from retain.memory.retention import RunningKDE, exact_kernel_sums, incremental_kernel_sums

    retention = RunningKDE(C=10.0)
    stream = drifting_stream(60, seed=4)
    with jax.enable_x64(True):
        mem = core.add(retention, core.init(retention, 30, 2, 3), stream, jax.random.key(0))[0]
        raw, sums, low, high = mem.aux
        sums = sums + 1000.0
        mem = mem._replace(aux=mem.aux._replace(kernel_sums=sums))
        slot = first_index_of_max(sums)
        inside = (low + 0.25 * (high - low), low + 0.75 * (high - low))  # within every range
        outside = (low - 1.0, high + 1.0)  # widens every range
        for point in inside:
            item = core.as_experience(point[:2], point[2:], 0.0, point[:2], False)
            x = jnp.concatenate([item.state, item.action]).astype(raw.dtype)  # as stored
            got = retention.update_aux(mem, slot, jnp.bool_(True), item).kernel_sums
            want = incremental_kernel_sums(
                retention._normalize(raw, low, high),
                retention._normalize(x, low, high),
                slot,
                mem.size,
                sums,
                retention.C,
            )
            np.testing.assert_allclose(got, want, rtol=1e-12)
        for point in outside:
            item = core.as_experience(point[:2], point[2:], 0.0, point[:2], False)
            got = retention.update_aux(mem, slot, jnp.bool_(True), item)
            features = retention._normalize(got.raw, got.low, got.high)
            want = exact_kernel_sums(features, jnp.ones(30, bool), retention.C)
            np.testing.assert_allclose(got.kernel_sums, want, rtol=1e-12)


def test_kde_kernel_rows_stay_float32_under_x64():
    """Numerics version 2 keeps the kernel rows in float32 (twice the lanes, a cheaper exp)
    even where the library runs memories, in x64 mode; only the running sums are float64."""
    from retain.memory.retention import KERNEL_DTYPE, kernel_row

    with jax.enable_x64(True):
        features = jnp.linspace(-1.0, 1.0, 15, dtype=KERNEL_DTYPE).reshape(3, 5)
        row = kernel_row(features, features[:, 2], 10.0)
        assert row.dtype == jnp.float32 == KERNEL_DTYPE
        empty = core.init(KDE5, 5, 2, 3)
        assert empty.aux.features.dtype == KERNEL_DTYPE
        assert empty.aux.kernel_sums.dtype == jnp.float64


def test_kde_from_box_keeps_the_kernel_constant_it_is_given():
    from retain.box import Box

    box = Box(low=(-1.0, 0.0, -2.0), high=(1.0, 3.0, 2.0))
    assert KDE.from_box(box, C=3.0) == KDE(low=box.low, high=box.high, C=3.0)
    assert KDE.from_box(box).C == 10.0  # the paper's C


def test_a_kde_whose_bounds_do_not_fit_the_memory_says_both_sizes():
    kde = KDE(low=(0.0,) * 5, high=(1.0,) * 5)
    with pytest.raises(ValueError, match=r"KDE has 5 bounds .* = 2 \+ 2 = 4\b"):
        core.init(kde, 10, 2, 2)


# ------------------------------------------------------------ found by the mutation pass


def _with_td(td_errors, capacity: int = 4):
    """A FIFO memory of ``capacity`` holding len(td_errors) experiences with these |TD|."""
    n = len(td_errors)
    mem = core.init(FIFO(), capacity, 1, 1)
    items = core.as_experience(np.zeros((n, 1)), np.zeros((n, 1)), np.arange(n), np.zeros((n, 1)))
    mem, _ = core.add(FIFO(), mem, items, jax.random.key(0))
    td = jnp.full(capacity, jnp.inf).at[:n].set(jnp.asarray(td_errors, jnp.float32))
    return mem._replace(td_error=td)


def test_prioritized_gives_a_new_experience_the_largest_known_priority_and_zero_td_eps():
    # |TD| all below 1: a never-replayed experience gets the largest known, 0.5 (not 1);
    # a zero |TD| keeps eps, so it can still be drawn
    per = Prioritized(alpha=0.6, eps=1e-3)
    got = np.asarray(per.priorities(_with_td([0.2, 0.5, np.inf, 0.0])))
    want = np.array([0.2 + 1e-3, 0.5 + 1e-3, 0.5 + 1e-3, 1e-3]) ** 0.6
    np.testing.assert_allclose(got, want, rtol=1e-6)


def test_a_mixture_batch_holds_each_elements_own_memorys_experience():
    # two memories with different rewards: every element's reward is its source's, at its slot
    first, second = (core.init(FIFO(), 5, 1, 1) for _ in range(2))
    items = lambda r: core.as_experience(np.zeros((5, 1)), np.zeros((5, 1)), r, np.zeros((5, 1)))  # noqa: E731
    first, _ = core.add(FIFO(), first, items(np.arange(5.0)), jax.random.key(0))
    second, _ = core.add(FIFO(), second, items(100.0 + np.arange(5.0)), jax.random.key(0))
    batch = sample_mixture(
        (first, second), (Uniform(), Uniform()), jnp.array([0.5, 0.5]), jax.random.key(1), 64
    )
    source, indices = np.asarray(batch.source), np.asarray(batch.indices)
    assert 0 < source.sum() < 64  # both memories drawn from
    np.testing.assert_array_equal(np.asarray(batch.reward), 100.0 * source + indices)
    from retain.memory.sampling import gather_mixture

    again = gather_mixture((first, second), batch.source, batch.indices)
    np.testing.assert_array_equal(np.asarray(again.reward), np.asarray(batch.reward))
    np.testing.assert_array_equal(np.asarray(again.weights), np.ones(64))
    np.testing.assert_array_equal(np.asarray(again.source), source)
    # a gathered batch's weights are float32 like a sampled one's, also under x64 (found by
    # the mutation pass: ones in the default dtype survived)
    with jax.enable_x64(True):
        again = gather_mixture((first, second), batch.source, batch.indices)
    assert again.weights.dtype == batch.weights.dtype == jnp.float32


def test_a_mixture_passes_training_progress_to_every_sampler():
    # an annealing sampler inside a mixture gets the same exponent as on its own
    from retain.memory.sampling import RankPrioritized

    rank = RankPrioritized(alpha=0.7, importance=True, beta=0.2, beta_final=1.0)
    mem = _with_td([0.1, 0.9, 0.4, 2.0])
    key = jax.random.key(3)
    alone = sample(mem, rank, jax.random.split(key, 2)[1], 32, 1.0)
    mixed = sample_mixture((mem,), (rank,), jnp.array([1.0]), key, 32, 1.0)
    np.testing.assert_array_equal(np.asarray(mixed.weights), np.asarray(alone.weights))
    start = sample(mem, rank, jax.random.split(key, 2)[1], 32)  # default: the start
    np.testing.assert_array_equal(
        np.asarray(start.weights),
        np.asarray(sample(mem, rank, jax.random.split(key, 2)[1], 32, 0.0).weights),
    )
    assert not np.array_equal(np.asarray(start.weights), np.asarray(alone.weights))
    default, first = rank.draw(mem, key, 32), rank.draw(mem, key, 32, 0.0)  # draw's own default
    np.testing.assert_array_equal(np.asarray(default[1]), np.asarray(first[1]))
    assert not np.array_equal(np.asarray(default[1]), np.asarray(rank.draw(mem, key, 32, 1.0)[1]))


def test_slot_agreement_measures_the_library_and_bounds_its_disagreement():
    """retain.memory.precision follows the slots a KDE memory chooses (the same code path) and
    finds them eq. 7's except on near-ties: at most 1e-4 of the inserts, each within 1e-5."""
    from retain.memory import precision

    capacity, count = 500, 20_500
    with jax.enable_x64(True):
        points = precision.drifting_stream(jax.random.key(3), count)
        found = precision.slot_agreement(points, capacity)
        library_slots, _, _, _ = precision._compare(jnp.asarray(points), capacity, KDE5.C)
        stream = core.as_experience(points[:, :2], points[:, 2:], np.zeros(count), points[:, :2])
        mem = core.init(KDE5, capacity, 2, 3)
        _, slots = jax.jit(functools.partial(core.add, KDE5))(mem, stream, jax.random.key(0))
    np.testing.assert_array_equal(np.asarray(slots)[capacity:], np.asarray(library_slots))
    assert found.inserts == count - capacity
    assert found.disagreements <= 1e-4 * found.inserts, found
    assert found.max_relative_gap <= 1e-5, found
    assert found.max_sum_error < 1e-6, found  # no drift in the running sums
    with jax.enable_x64(True), pytest.raises(ValueError, match="M > capacity = 500"):
        precision.slot_agreement(points[:500], capacity)
    with pytest.raises(ValueError, match="x64 mode"):
        precision.slot_agreement(points, capacity)
