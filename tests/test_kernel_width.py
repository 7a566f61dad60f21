"""A kernel width chosen from the data (KDE and RunningKDE with C="auto"): the neighbours'-mass
rule against the same rule in numpy, the densities it keeps against eq. 7 under the chosen C,
its re-estimates in every facade and in the engine, and a given C left as it was."""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from retain.engine import TrainConfig
from retain.engine.driver import run
from retain.engine.results import read_result, write_result
from retain.memory import KDE, ReplayMemory, RunningKDE
from retain.memory.diagnostics import kernel_health
from retain.memory.retention import (
    AUTO_C_RANGE,
    AUTO_NEIGHBOURS_MASS,
    AUTO_PROBE_ROWS,
    AUTO_REFRESH_OFFERS,
    neighbours_mass_constant,
    retention_from_dict,
    retention_to_dict,
)


def mass_rule(points: np.ndarray) -> float:
    """C where the median over the probed rows (evenly spaced) of Σ_{j≠i} exp(-C/2 |x_i - x_j|²)
    is AUTO_NEIGHBOURS_MASS, by bisection over log C to 1e-9, in numpy float64 (n, D)."""
    n = len(points)
    rows = (np.arange(AUTO_PROBE_ROWS) * n) // AUTO_PROBE_ROWS
    squared = ((points[rows, None, :] - points[None, :, :]) ** 2).sum(-1)
    squared[np.arange(len(rows)), rows] = np.inf  # no self-term

    def mass(log_c: float) -> float:
        return float(np.median(np.exp(-0.5 * math.exp(log_c) * squared).sum(axis=1)))

    low, high = (math.log(c) for c in AUTO_C_RANGE)
    while high - low > 1e-9:
        middle = (low + high) / 2
        low, high = (middle, high) if mass(middle) > AUTO_NEIGHBOURS_MASS else (low, middle)
    return math.exp(low)


def eq7_sums(points: np.ndarray, C: float) -> np.ndarray:
    squared = ((points[:, None, :] - points[None, :, :]) ** 2).sum(-1)
    return np.exp(-0.5 * C * squared).sum(axis=1)


def chosen_c(points: np.ndarray, capacity: int | None = None) -> float:
    """neighbours_mass_constant of (n, D) ``points`` in a memory of ``capacity`` slots whose
    unfilled ones hold far-away junk (which must not count)."""
    n, dim = points.shape
    features = np.full((dim, capacity or n), 7.0, np.float32)
    features[:, :n] = points.T
    with jax.enable_x64(True):
        return float(neighbours_mass_constant(jnp.asarray(features), jnp.asarray(n)))


def test_the_mass_rule_is_its_definition_on_the_filled_slots_only():
    rng = np.random.default_rng(0)
    points = rng.normal(0, [0.3, 0.1, 0.5], (400, 3)).astype(np.float32)
    got = chosen_c(points, capacity=500)
    assert got == pytest.approx(mass_rule(points.astype(np.float64)), rel=0.01)
    # the rule's C gives the probed median its mass (a wider or narrower one would not)
    rows = (np.arange(AUTO_PROBE_ROWS) * 400) // AUTO_PROBE_ROWS
    probed = eq7_sums(points.astype(np.float64), got)[rows] - 1.0
    assert np.median(probed) == pytest.approx(AUTO_NEIGHBOURS_MASS, rel=0.02)
    # a memory of two far-apart experiences cannot reach the mass: the smallest C searched
    assert chosen_c(np.array([[-1.0, -1.0], [1.0, 1.0]], np.float32)) == pytest.approx(
        AUTO_C_RANGE[0], rel=0.01
    )


@pytest.mark.parametrize("dim", [2, 5, 13])
def test_auto_keeps_a_uniform_memory_apart_where_c_10_degenerates_at_high_dimension(dim):
    """2,000 uniform points in [-1, 1]^d: at C = 10 d = 13 is degenerate (the issue's
    0.0005); under the rule's C the median experience over the whole memory has about the
    target's mass (the probed rows are a sample of it), and almost none is isolated."""
    points = np.random.default_rng(dim).uniform(-1, 1, (2000, dim)).astype(np.float32)
    C = chosen_c(points)
    health = kernel_health(eq7_sums(points.astype(np.float64), C) / len(points), C)
    assert not health.degenerate and health.isolated < 0.01, health
    assert 0.6 < health.neighbours / AUTO_NEIGHBOURS_MASS < 1.6, health
    if dim == 13:
        assert kernel_health(eq7_sums(points, 10.0) / len(points)).degenerate
        assert C < 10.0  # a wider kernel than C = 10's
    if dim == 2:
        assert C > 100.0  # in few dimensions far narrower


def _filled(policy, capacity=300, offers=700, seed=0):
    rng = np.random.default_rng(seed)
    memory = ReplayMemory(capacity, 2, 1, retention=policy, seed=seed)
    low, high = np.array([-2.0, -1.0, -3.0]), np.array([2.0, 1.0, 3.0])
    # a cluster that drifts: the rule's C must follow it
    centre = np.linspace(-0.5, 0.5, offers)[:, None] * (high - low) / 2
    points = np.clip(centre + rng.normal(0, 0.2, (offers, 3)) * (high - low) / 2, low, high)
    memory.add_batch(
        points[:, :2], points[:, 2:], np.zeros(offers), points[:, :2], np.zeros(offers, bool)
    )
    normalized = 2 * (np.concatenate([memory.states, memory.actions], 1) - low) / (high - low) - 1
    return memory, normalized, (tuple(low), tuple(high))


def test_an_auto_kde_memory_keeps_eq7_under_the_c_its_rule_chose():
    """After 700 offers (refreshed at 200, 400, 600), 100 inserts since the last refresh: the
    densities are eq. 7's under the C chosen at 600, and a refresh now re-chooses from the
    contents now."""
    low, high = (-2.0, -1.0, -3.0), (2.0, 1.0, 3.0)
    memory, points, _ = _filled(KDE(low, high, C="auto"))
    health = memory.kernel_health
    assert math.isfinite(health.C) and health.C != 10.0
    np.testing.assert_allclose(memory.densities * len(memory), eq7_sums(points, health.C), 2e-6)
    memory._refresh()
    chosen = memory.kernel_health.C
    assert chosen == pytest.approx(mass_rule(points), rel=0.01)
    np.testing.assert_allclose(
        memory.densities * len(memory), eq7_sums(points, memory.kernel_health.C), 2e-6
    )


def test_an_auto_running_kde_chooses_under_its_running_range():
    memory, _, _ = _filled(RunningKDE(C="auto"), offers=600)  # refreshed at 600: now exact
    stored = np.concatenate([memory.states, memory.actions], 1)
    with jax.enable_x64(True):
        low, high = (np.asarray(v) for v in (memory._mem.aux.low, memory._mem.aux.high))
    normalized = 2 * (stored - low) / (high - low) - 1
    chosen = memory.kernel_health.C
    assert chosen == pytest.approx(mass_rule(normalized), rel=0.01)
    np.testing.assert_allclose(memory.densities * len(memory), eq7_sums(normalized, chosen), 2e-6)


def test_a_given_c_is_never_refreshed_and_auto_is_saved_by_name():
    low, high = (-1.0, -1.0), (1.0, 1.0)
    assert KDE(low, high).refresh_period is None and RunningKDE().refresh_period is None
    auto = KDE(low, high, C="auto")
    assert auto.refresh_period == AUTO_REFRESH_OFFERS
    assert retention_from_dict(retention_to_dict(auto)) == auto
    assert retention_from_dict(retention_to_dict(RunningKDE(C="auto"))) == RunningKDE(C="auto")
    given = KDE(low, high, C=10)
    with jax.enable_x64(True):
        mem = ReplayMemory(50, 1, 1, retention=given)._mem
        assert given.refresh(mem) is mem.aux
        assert float(given.kernel_constant(mem)) == 10.0


@pytest.mark.parametrize("bad", ["wide", "Auto", 0.0, -1.0, math.inf])
def test_a_kernel_constant_that_is_neither_positive_nor_auto_is_refused(bad):
    with pytest.raises(ValueError, match="C must be"):
        KDE((-1.0,), (1.0,), C=bad)
    with pytest.raises(ValueError, match="C must be"):
        RunningKDE(C=bad)
    with pytest.raises(ValueError, match="kde_c must be"):
        TrainConfig(memory="kde", kde_c=bad)


def test_the_flashbax_buffer_re_estimates_an_auto_kernel_as_it_fills():
    pytest.importorskip("flashbax")
    from retain.integrations import flashbax as fbx

    low, high = (-1.0, -1.0, -1.0), (1.0, 1.0, 1.0)
    auto = KDE(low, high, C="auto")
    buffer = fbx.make_retention_buffer(auto, 300, 8, 8, add_batches=True)
    rng = np.random.default_rng(2)
    example = {"obs": jnp.zeros(2), "action": jnp.zeros(1), "reward": jnp.zeros(())}
    state = buffer.init(example)
    add = jax.jit(buffer.add)
    seen = []
    for _ in range(12):  # 12 x 50 offers: refreshes after 200, 400, 600
        x = rng.uniform(-0.3, 0.3, (50, 3))
        state = add(state, {"obs": x[:, :2], "action": x[:, 2:], "reward": np.zeros(50)})
        seen.append(fbx.kernel_health(state, auto).C)
    assert seen[:3] == [10.0] * 3  # the paper's constant until the first refresh
    assert seen[3] != 10.0 and seen[3] == seen[6] != seen[7]  # re-chosen at 200 and 400 only
    with jax.enable_x64(True):
        index = state.memories[0].index
        np.testing.assert_allclose(index.aux.kernel_sums, auto.exact_kernel_sums(index), 1e-6)


SMALL = dict(trials=2, episodes=4, eval_every=2, steps=40)


def test_the_engine_re_estimates_an_auto_kernel_each_episode_and_records_it(tmp_path):
    result = run(TrainConfig(memory="kde", kde_c="auto", capacity=100, **SMALL), progress=False)
    held = result.kernel["memory-0-kde"]
    assert held.shape == (2, 3) and np.all(np.isfinite(held[:, 2])) and np.all(held[:, 2] != 10)
    assert held[0, 2] != held[1, 2]  # each trial's contents, its own width
    assert f"C {np.median(held[:, 2]):.3g}, median neighbours'" in result.summary()
    back = read_result(write_result(result, tmp_path / "run"))
    np.testing.assert_array_equal(back.kernel["memory-0-kde"], held)
    given = run(TrainConfig(memory="kde", capacity=100, **SMALL), progress=False)
    assert not np.array_equal(given.task, result.task)  # another kernel, another memory


def test_the_coverage_gap_is_the_mean_distance_to_the_nearest_stored_point():
    from retain.memory import coverage_gap

    box = ((-2.0,), (2.0,))  # normalized: x / 2
    # one point at the centre: E|U| over U(-1, 1) = 0.5
    assert coverage_gap(np.zeros((1, 1)), box, samples=20000) == pytest.approx(0.5, abs=0.01)
    # an even grid of 11 points 0.2 apart: the mean gap is a quarter of the spacing
    grid = np.linspace(-2.0, 2.0, 11)[:, None]
    assert coverage_gap(grid, box, samples=20000) == pytest.approx(0.05, abs=0.002)
    # in 13 dimensions a spread memory is nearer to the box than a clustered one of its size
    rng = np.random.default_rng(0)
    wide = ((-1.0,) * 13, (1.0,) * 13)
    spread, cluster = rng.uniform(-1, 1, (500, 13)), rng.normal(0, 0.1, (500, 13))
    assert coverage_gap(spread, wide) < coverage_gap(cluster, wide)
    assert coverage_gap(spread, wide, seed=3) == coverage_gap(spread, wide, seed=3)
    with pytest.raises(ValueError, match="at least one point"):
        coverage_gap(np.zeros((0, 1)), box)
    with pytest.raises(ValueError, match="shape"):
        coverage_gap(np.zeros((4, 2)), box)
