"""What the memories hold at the end of a run: whether a KDE memory's kernel still tells its
experiences apart (kernel_health on known point sets, on a ReplayMemory against eq. 7 written
in numpy, and in the engine's results), and whether a memory ever filled."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from retain.engine import TrainConfig
from retain.engine.driver import run
from retain.engine.results import read_result, write_result
from retain.memory import FIFO, KDE, ReplayMemory
from retain.memory.diagnostics import DEGENERATE_MASS, kernel_health


def eq7_densities(points: np.ndarray, C: float) -> np.ndarray:
    """(1/n) Σ_j exp(-C/2 |x_i - x_j|²) on normalized points (n, D), float64."""
    squared = ((points[:, None, :] - points[None, :, :]) ** 2).sum(-1)
    return np.exp(-0.5 * C * squared).mean(axis=1)


def test_three_points_give_their_neighbours_mass_and_isolated_share():
    # 0 and 1 sit 0.1 apart, 2 far from both: masses k01, k01 and ~0
    points = np.array([[0.0], [0.1], [1.0]])
    k01 = np.exp(-0.5 * 10 * 0.01)
    health = kernel_health(eq7_densities(points, 10.0))
    masses = sorted(
        [k01 + np.exp(-5 * 1.0), k01 + np.exp(-5 * 0.81), np.exp(-5) + np.exp(-5 * 0.81)]
    )
    assert health.neighbours == pytest.approx(masses[1])
    assert health.isolated == 0.0  # exp(-5) + exp(-4.05) > 0.01
    lonely = kernel_health(eq7_densities(points, 200.0))  # k01 = e^-1, point 2 alone
    assert lonely.isolated == pytest.approx(1 / 3)
    assert lonely.neighbours == pytest.approx(np.exp(-1.0) + np.exp(-100 * 0.81))
    assert kernel_health(eq7_densities(points, 1000.0)).isolated == 1.0  # e^-5 < 0.01


def test_a_uniform_memory_degenerates_with_the_dimension_at_c_10():
    """2,000 uniform points in [-1, 1]^d at C = 10 (issue: 9.5 at d = 5, 0.0005 at d = 13)."""
    rng = np.random.default_rng(0)
    low = kernel_health(eq7_densities(rng.uniform(-1, 1, (2000, 5)), 10.0))
    high = kernel_health(eq7_densities(rng.uniform(-1, 1, (2000, 13)), 10.0))
    assert 8.0 < low.neighbours < 11.0 and low.isolated == 0.0 and not low.degenerate
    assert high.neighbours < 1e-3 < DEGENERATE_MASS and high.isolated > 0.9 and high.degenerate
    assert "degenerate" in high.describe() and "degenerate" not in low.describe()


@pytest.mark.parametrize("bad", [np.zeros(0), np.ones((2, 2)), np.array([0.5, np.nan])])
def test_kernel_health_refuses_what_is_not_a_memorys_densities(bad):
    with pytest.raises(ValueError, match="kernel_health needs"):
        kernel_health(bad)


def test_a_replay_memorys_kernel_health_is_eq7s_on_its_contents():
    rng = np.random.default_rng(1)
    low, high = (-2.0, -1.0, -3.0), (2.0, 1.0, 3.0)
    memory = ReplayMemory(300, 2, 1, retention=KDE(low=low, high=high, C=10.0))
    with pytest.raises(ValueError, match="holds an experience"):
        _ = memory.kernel_health
    for _ in range(500):  # fills, then overwrites by eq. 7
        s, a = rng.uniform(low[:2], high[:2]), rng.uniform(low[2:], high[2:])
        memory.add(s, a, 0.0, s, False)
    stored = np.concatenate([memory.states, memory.actions], axis=1)
    normalized = 2 * (stored - np.array(low)) / (np.array(high) - np.array(low)) - 1
    want = kernel_health(eq7_densities(normalized, 10.0))
    got = memory.kernel_health
    assert got.neighbours == pytest.approx(want.neighbours, rel=1e-5)
    assert got.isolated == want.isolated
    fifo = ReplayMemory(10, 2, 1, retention=FIFO())
    fifo.add(np.zeros(2), np.zeros(1), 0.0, np.zeros(2), False)
    with pytest.raises(ValueError, match="densities exist only"):
        _ = fifo.kernel_health


SMALL = dict(trials=2, episodes=4, eval_every=2, steps=40)


def test_the_engine_reports_each_kde_memorys_kernel_at_the_end(tmp_path):
    config = TrainConfig(memory="dual", uniform_capacity=60, passive=True, **SMALL)
    result = run(config, progress=False)
    assert set(result.kernel) == {"memory-1-kde", "passive-kde"}  # FIFO and TDE keep none
    for health in result.kernel.values():
        assert health.shape == (2, 3) and np.all(health[:, 0] > 0) and np.all(health[:, 1] <= 1)
        np.testing.assert_array_equal(health[:, 2], 10.0)  # the given C, recorded
    # the trial-after-trial loop measures the same memories (its float32 programs round
    # differently from the vmapped ones: 1.3e-6 relative measured)
    looped = run(config, progress=False, vmapped=False)
    for name, health in result.kernel.items():
        np.testing.assert_allclose(looped.kernel[name], health, rtol=1e-4, err_msg=name)
    assert not np.allclose(health[0], health[1])  # each trial its own row
    assert "kernel of memory-1-kde: C 10, median neighbours' kernel mass" in result.summary()
    back = read_result(write_result(result, tmp_path / "run"))
    for name, health in result.kernel.items():
        np.testing.assert_array_equal(back.kernel[name], health)


def test_a_kernel_too_narrow_for_its_memory_is_called_degenerate():
    narrow = run(TrainConfig(memory="kde", kde_c=1e4, **SMALL), progress=False)
    assert np.all(narrow.kernel["memory-0-kde"][:, 1] == 1.0)  # every experience isolated
    assert "(degenerate" in narrow.summary()
    usual = run(dataclasses.replace(TrainConfig(memory="kde", **SMALL)), progress=False)
    assert not usual.kernel_health("memory-0-kde").degenerate
    assert "(degenerate" not in usual.summary()
    assert run(TrainConfig(memory="fifo", **SMALL), progress=False).kernel == {}


def test_a_memory_that_never_filled_is_said_to_have_never_chosen(tmp_path):
    """A memory larger than the run never overwrites anything: retention never decides, and
    the summary says so (a user's select is then never called)."""
    big = run(TrainConfig(memory="fifo", capacity=400, **SMALL), progress=False)
    np.testing.assert_array_equal(big.filled["memory-0-fifo"], [0.4, 0.4])  # 160 of 400
    assert "memory-0-fifo never filled (it held 40% of its slots" in big.summary()
    small = run(TrainConfig(memory="dual", capacity=100, uniform_capacity=400, **SMALL))
    assert small.filled["memory-0-fifo"].tolist() == [1.0, 1.0]
    assert "memory-0-fifo never" not in small.summary()
    assert "memory-1-kde never filled" in small.summary()
    back = read_result(write_result(big, tmp_path / "run"))
    np.testing.assert_array_equal(back.filled["memory-0-fifo"], big.filled["memory-0-fifo"])
