"""The imperative ReplayMemory / MixtureMemory facade: contents, validation, persistence."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from conftest import assert_same_snapshot, memory_snapshot
from retain import FIFO, KDE, TDE, Full, MixtureMemory, Prioritized, ReplayMemory, Reservoir
from retain.memory import Linear

LOW = (-0.035, -0.4, 0.0, 0.0, 0.0)
HIGH = (0.105, 0.4, 0.6, 0.6, 0.6)


def kde() -> KDE:
    return KDE(low=LOW, high=HIGH, C=10.0)


def stream(count: int, seed: int = 0):
    rng = np.random.default_rng(seed)
    states = rng.uniform(LOW[:2], HIGH[:2], (count, 2))
    actions = rng.uniform(0.0, 0.6, (count, 3))
    rewards = rng.uniform(-5.0, 0.0, count)
    next_states = rng.uniform(LOW[:2], HIGH[:2], (count, 2))
    return states, actions, rewards, next_states


def filled(retention=None, capacity: int = 50, count: int = 80, seed: int = 0, **kwargs):
    mem = ReplayMemory(capacity, 2, 3, retention=retention, seed=seed, **kwargs)
    for s, a, r, n in zip(*stream(count, seed), strict=True):
        mem.add(s, a, r, n)
    return mem


# ----------------------------------------------------------------------------- contents


def test_add_and_contents():
    mem = ReplayMemory(capacity=3, state_dim=2, action_dim=3, seed=0)
    assert len(mem) == 0 and mem.capacity == 3
    for t in range(5):
        slot = mem.add([t, 0.0], [0.1, 0.2, 0.3], -float(t), [t + 1, 0.0], terminated=t == 4)
        assert slot == t % 3
    assert len(mem) == 3 and mem.offered == 5
    np.testing.assert_array_equal(mem.states[:, 0], [3.0, 4.0, 2.0])
    np.testing.assert_array_equal(mem.rewards, [-3.0, -4.0, -2.0])
    np.testing.assert_array_equal(mem.terminated, [False, True, False])
    assert mem.states.dtype == np.float32 and mem.actions.shape == (3, 3)
    assert np.all(np.isinf(mem.td_errors))


def test_add_batch_equals_repeated_add():
    one = ReplayMemory(20, 2, 3, retention=kde(), seed=1)
    many = ReplayMemory(20, 2, 3, retention=kde(), seed=1)
    data = stream(45)
    slots = [one.add(*row) for row in zip(*data, strict=True)]
    np.testing.assert_array_equal(many.add_batch(*data), slots)
    assert_same_snapshot(memory_snapshot(one), memory_snapshot(many))


def test_kde_densities_match_eq7():
    mem = filled(kde(), capacity=40, count=100)
    x = np.concatenate([mem.states, mem.actions], axis=1).astype(np.float64)
    z = 2 * (x - np.array(LOW)) / (np.array(HIGH) - np.array(LOW)) - 1
    expected = np.exp(-(((z[:, None] - z[None]) ** 2) / (2 / 10.0)).sum(-1)).mean(1)
    # float32 kernel rows (numerics version 2): each density within ~1e-7 of float64 eq. 7
    np.testing.assert_allclose(mem.densities, expected, rtol=1e-6)
    with pytest.raises(ValueError, match="only for a retention policy that keeps them"):
        _ = filled(FIFO()).densities


def test_sampling_and_td_errors():
    mem = filled(TDE(), capacity=10, count=10, sampling=Prioritized(alpha=1.0, beta=1.0))
    batch = mem.sample(16)
    assert batch.state.shape == (16, 2) and batch.indices.shape == (16,)
    assert batch.weights.shape == (16,)
    mem.update_td_errors(np.arange(10), np.r_[np.zeros(9), 100.0])
    counts = np.bincount(mem.sample(2000).indices, minlength=10)
    assert counts[9] > 1900  # priority ~ |δ|: slot 9 dominates
    slot = mem.add(*(x[0] for x in stream(1, seed=9)))
    assert slot == 0  # TDE: lowest |δ| (first of the zeros) is overwritten


def test_reservoir_and_full_report_dropped_experiences():
    for retention in (Reservoir(), Full()):
        mem = ReplayMemory(5, 2, 3, retention=retention, seed=3)
        slots = mem.add_batch(*stream(200))
        assert len(mem) == 5 and (slots == -1).sum() > 150


def test_same_seed_same_results_different_seed_differs():
    a, b, c = (filled(Reservoir(), seed=s) for s in (7, 7, 8))
    assert_same_snapshot(memory_snapshot(a), memory_snapshot(b))
    np.testing.assert_array_equal(a.sample(32).indices, b.sample(32).indices)
    assert not np.array_equal(a.sample(32).indices, c.sample(32).indices)


# --------------------------------------------------------------------------- bad input

GOOD = (np.zeros(2), np.zeros(3), 0.0, np.zeros(2))


@pytest.mark.parametrize(
    ("position", "value", "match"),
    [
        (0, np.array([np.nan, 0.0]), "state must be finite"),
        (0, np.zeros(3), r"state must have shape \(2,\)"),
        (0, "ab", "real numbers"),
        (1, np.array([0.0, np.inf, 0.0]), "action must be finite"),
        (1, np.zeros((1, 3)), r"action must have shape \(3,\)"),
        (1, [None, 0, 0], "real numbers"),
        (2, np.inf, "reward must be finite"),
        (2, 1e39, "reward must be finite"),  # overflows float32
        (2, [0.0], r"reward must have shape \(\)"),
        (2, 1j, "real numbers"),
        (3, np.array([0.0, -np.inf]), "next_state must be finite"),
        (4, 2, "terminated must be booleans"),
        (4, "yes", "terminated must be booleans"),
    ],
)
def test_bad_experience_is_rejected_and_changes_nothing(position, value, match):
    mem = filled(kde(), capacity=10, count=15)
    before = memory_snapshot(mem)
    args = [*GOOD, False]
    args[position] = value
    with pytest.raises(ValueError, match=match):
        mem.add(*args)
    assert_same_snapshot(before, memory_snapshot(mem))


@pytest.mark.parametrize(
    ("change", "match"),
    [
        ({"rewards": np.zeros(3)}, r"states must have shape \(3, 2\)"),
        ({"states": np.zeros((4, 2)), "rewards": []}, r"rewards must have shape \(B,\)"),
        ({"terminated": np.zeros(5)}, r"terminated must have shape \(4,\)"),
        ({"terminated": np.full(4, 0.5)}, r"terminated must be booleans \(0/1\)"),
        ({"actions": np.full((4, 3), np.nan)}, "actions must be finite"),
    ],
)
def test_bad_batch_is_rejected_and_changes_nothing(change, match):
    mem = filled(FIFO(), capacity=10, count=3)
    before = memory_snapshot(mem)
    states, actions, rewards, next_states = stream(4)
    args = {"states": states, "actions": actions, "rewards": rewards, "next_states": next_states}
    args.update(change)
    with pytest.raises(ValueError, match=match):
        mem.add_batch(**args)
    assert_same_snapshot(before, memory_snapshot(mem))


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"capacity": 0}, "capacity"),
        ({"capacity": -3}, "capacity"),
        ({"capacity": 1.5}, "capacity"),
        ({"state_dim": 0}, "state_dim"),
        ({"seed": -1}, "seed"),
        ({"retention": "kde"}, "retention"),
        ({"sampling": 3}, "sampling"),
        ({"retention": KDE(low=(0, 0), high=(1, 1))}, "state_dim \\+ action_dim"),
    ],
)
def test_bad_construction(kwargs, match):
    args = {"capacity": 10, "state_dim": 2, "action_dim": 3} | kwargs
    with pytest.raises(ValueError, match=match):
        ReplayMemory(**args)


def test_bad_kde_parameters():
    with pytest.raises(ValueError, match="C must"):
        KDE(low=LOW, high=HIGH, C=-1.0)
    with pytest.raises(ValueError, match="low < high"):
        KDE(low=HIGH, high=LOW)


def test_bad_sampling_and_updates_change_nothing():
    empty = ReplayMemory(10, 2, 3)
    with pytest.raises(ValueError, match="empty memory"):
        empty.sample(4)
    mem = filled(TDE(), capacity=10, count=6)
    before = memory_snapshot(mem)
    for call, match in (
        (lambda: mem.sample(0), "batch_size"),
        (lambda: mem.update_td_errors([0, 6], [1.0, 1.0]), r"indices must lie in \[0, 6\)"),
        (lambda: mem.update_td_errors([0.5], [1.0]), "integer"),
        (lambda: mem.update_td_errors([0, 1], [1.0, np.nan]), "td_errors must be finite"),
        (lambda: mem.update_td_errors([0, 1], [1.0]), "td_errors must have shape"),
    ):
        with pytest.raises(ValueError, match=match):
            call()
        assert_same_snapshot(before, memory_snapshot(mem))


# -------------------------------------------------------------------------- persistence


@pytest.mark.parametrize(
    "retention", [FIFO(), kde(), TDE(), Reservoir(), Full()], ids=lambda r: r.name
)
def test_save_load_round_trip_is_exact(tmp_path, retention):
    mem = filled(retention, capacity=30, count=70, sampling=Prioritized())
    mem.update_td_errors(np.arange(10), np.linspace(0, 1, 10))
    mem.sample(8)
    path = mem.save(tmp_path / "memory.npz")
    loaded = ReplayMemory.load(path)
    assert repr(loaded) == repr(mem)
    assert_same_snapshot(memory_snapshot(mem), memory_snapshot(loaded))
    # ... and both continue identically.
    extra = stream(20, seed=5)
    np.testing.assert_array_equal(mem.add_batch(*extra), loaded.add_batch(*extra))
    np.testing.assert_array_equal(mem.sample(16).indices, loaded.sample(16).indices)
    assert_same_snapshot(memory_snapshot(mem), memory_snapshot(loaded))


def test_corrupted_or_foreign_files_are_refused(tmp_path):
    path = filled(kde(), capacity=20, count=30).save(tmp_path / "m.npz")
    payload = bytearray(path.read_bytes())

    truncated = tmp_path / "truncated.npz"
    truncated.write_bytes(payload[: len(payload) // 2])
    with pytest.raises(ValueError, match=r"damaged|not a readable"):
        ReplayMemory.load(truncated)

    # Flip one byte inside the stored arrays (npz members are stored uncompressed).
    flipped = tmp_path / "flipped.npz"
    marker = payload.find(b"storage.reward")
    damaged = bytearray(payload)
    damaged[marker + 400] ^= 0xFF
    flipped.write_bytes(bytes(damaged))
    with pytest.raises(ValueError, match=r"corrupted|damaged|not a readable"):
        ReplayMemory.load(flipped)

    foreign = tmp_path / "foreign.npz"
    np.savez(foreign, meta=np.array('{"format": "something else"}'))
    with pytest.raises(ValueError, match="not a retain memory file"):
        ReplayMemory.load(foreign)
    with pytest.raises(ValueError, match="not a readable"):
        ReplayMemory.load(tmp_path / "missing.npz")


def test_save_is_atomic_and_leaves_no_temporary(tmp_path):
    mem = filled(FIFO(), capacity=5, count=5)
    path = mem.save(tmp_path / "nested" / "m.npz")
    mem.add(*GOOD)
    mem.save(path)  # overwrite in place
    assert [p.name for p in path.parent.iterdir()] == ["m.npz"]
    assert ReplayMemory.load(path).offered == 6


# ------------------------------------------------------------------------------ mixture


def test_mixture_memory_mixes_and_routes_td_errors():
    fifo = ReplayMemory(50, 2, 3, retention=FIFO(), seed=1)
    uniform = ReplayMemory(50, 2, 3, retention=kde(), seed=2)
    mixture = MixtureMemory([fifo, uniform], probabilities=[0.75, 0.25], seed=3)
    for row in zip(*stream(120), strict=True):
        mixture.add(*row)
    assert len(fifo) == len(uniform) == 50
    batch = mixture.sample(4000)
    assert abs(batch.source.mean() - 0.25) < 0.03
    mixture.update_td_errors(batch, np.ones(4000))
    assert np.isfinite(uniform.td_errors).sum() > 0 and np.isfinite(fifo.td_errors).sum() > 0


def test_mixture_schedule_and_validation():
    a, b = ReplayMemory(5, 2, 3), ReplayMemory(5, 2, 3)
    mixture = MixtureMemory([a, b], Linear(start=0.0, end=1.0, steps=10))
    np.testing.assert_allclose(mixture.probabilities(5), [0.5, 0.5])
    with pytest.raises(ValueError, match="sum to 1"):
        MixtureMemory([a, b], [0.5, 0.6])
    with pytest.raises(ValueError, match="empty memories"):
        mixture.sample(4)
    with pytest.raises(ValueError, match="share state/action dims"):
        MixtureMemory([a, ReplayMemory(5, 3, 3)], [0.5, 0.5])
    before_a, before_b = memory_snapshot(a), memory_snapshot(b)
    with pytest.raises(ValueError, match="state must be finite"):
        mixture.add([np.nan, 0], [0, 0, 0], 0.0, [0, 0])
    assert_same_snapshot(before_a, memory_snapshot(a))
    assert_same_snapshot(before_b, memory_snapshot(b))


def test_add_batch_without_waiting_gives_the_same_memory():
    waited = ReplayMemory(20, 2, 3, retention=kde(), seed=4)
    background = ReplayMemory(20, 2, 3, retention=kde(), seed=4)
    states, actions, rewards, next_states = stream(50, seed=2)
    waited_slots, background_slots = [], []
    for i in range(50):
        one = (states[i : i + 1], actions[i : i + 1], rewards[i : i + 1], next_states[i : i + 1])
        waited_slots.append(waited.add_batch(*one))
        background_slots.append(background.add_batch(*one, wait=False))  # not waited for
    np.testing.assert_array_equal(np.concatenate(background_slots), np.concatenate(waited_slots))
    assert len(background) == len(waited) == 20 and background.offered == 50
    assert_same_snapshot(memory_snapshot(waited), memory_snapshot(background))
    np.testing.assert_array_equal(waited.sample(8).indices, background.sample(8).indices)


def test_a_mixture_says_what_it_mixes():
    # before: the default <retain.memory.replay.MixtureMemory object at 0x...>
    fifo, kde_memory = ReplayMemory(10, 2, 3, seed=0), ReplayMemory(10, 2, 3, retention=kde())
    mixed = MixtureMemory([fifo, kde_memory], [0.75, 0.25], seed=3)
    assert repr(mixed) == (
        f"MixtureMemory([{fifo!r}, {kde_memory!r}], probabilities=[0.75, 0.25], seed=3)"
    )
    ramp = MixtureMemory([fifo, kde_memory], Linear(0.25, 0.5, 100))
    assert "schedule=Linear(start=0.25, end=0.5, steps=100" in repr(ramp)


def test_a_functional_step_on_the_memory_state_is_kept_and_a_foreign_state_refused():
    import jax

    from retain.memory import core

    memory = ReplayMemory(4, 2, 3, retention=KDE(low=(0,) * 5, high=(1,) * 5), seed=0)
    memory.add(np.zeros(2), np.full(3, 0.5), -1.0, np.zeros(2))
    with jax.enable_x64(True):
        item = core.as_experience(np.ones((2, 2)), np.ones((2, 3)), np.zeros(2), np.ones((2, 2)))
        mem, _ = core.add(memory.retention, memory.memory_state, item, jax.random.key(1))
    memory.replace_state(mem)
    assert len(memory) == 3 and memory.offered == 3
    np.testing.assert_array_equal(memory.states[1:], np.ones((2, 2)))
    before = memory_snapshot(memory)
    other = ReplayMemory(5, 2, 3, retention=KDE(low=(0,) * 5, high=(1,) * 5))
    with pytest.raises(ValueError, match=r"structure, shapes and dtypes \(capacity 4, S = 2"):
        memory.replace_state(other.memory_state)  # capacity 5: other shapes
    with pytest.raises(ValueError, match="structure, shapes and dtypes"):
        memory.replace_state(ReplayMemory(4, 2, 3).memory_state)  # FIFO: no KDE state
    with pytest.raises(ValueError, match="size 4 with 3 offers does not fit"):
        memory.replace_state(mem._replace(size=mem.size + 1))
    assert_same_snapshot(before, memory_snapshot(memory))


def test_a_kde_memory_saved_under_numerics_version_1_loads():
    """tests/data/memory-files/kde-numerics-v1.npz: 64 slots after 100 uniform inserts, saved
    by numerics version 1 (float64 features). It loads with float32 features (the float64 ones
    rounded) and its densities, and it keeps choosing eq. 7's slots."""
    path = Path(__file__).parent / "data" / "memory-files" / "kde-numerics-v1.npz"
    mem = ReplayMemory.load(path)
    features = np.asarray(mem.memory_state.aux.features)
    assert features.dtype == np.float32 and len(mem) == 64
    x = np.concatenate([mem.states, mem.actions], axis=1).astype(np.float64)
    low, high = np.array(mem.retention.low), np.array(mem.retention.high)  # [-1, 1]^5
    z = 2 * (x - low) / (high - low) - 1
    np.testing.assert_array_equal(features, z.T.astype(np.float32))
    eq7 = np.exp(-(((z[:, None] - z[None]) ** 2) / (2 / 10.0)).sum(-1)).mean(1)
    np.testing.assert_allclose(mem.densities, eq7, rtol=1e-6)
    state, action = np.full(2, 0.1), np.full(3, -0.2)
    assert mem.add(state, action, 0.0, state, False) == int(np.argmax(eq7))
