"""The seams: memory layouts, TD-error routing, one Box, one persistence path, module names."""

from __future__ import annotations

import dataclasses
import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from retain.agents.ddpg import DDPG
from retain.agents.registry import register_agent
from retain.box import Box
from retain.engine import programs, training
from retain.engine.config import MEMORY_PRESETS, TrainConfig
from retain.engine.driver import run
from retain.envs.magman import MagmanParams
from retain.memory import core
from retain.memory.layout import MemoryLayout, MemorySpec
from retain.memory.retention import FIFO, KDE, TDE
from retain.memory.sampling import Constant, Linear, Prioritized
from retain.persist import check_record, read_checked, write_atomic, write_atomic_dir, write_json


def test_an_explicit_layout_equals_its_preset_bit_for_bit():
    preset = TrainConfig(memory="dual", beta=0.5, trials=2, episodes=4, eval_every=2, steps=30)
    custom = preset.explicit()
    assert custom.memory == "custom" and custom.beta == TrainConfig().beta
    a, b = run(preset, progress=False), run(custom, progress=False)
    np.testing.assert_array_equal(a.task, b.task)
    np.testing.assert_array_equal(a.train_reward, b.train_reward)


# ------------------------------------------------------------------------ TD-error routing


@dataclasses.dataclass(frozen=True)
class _RewardAsTD(DDPG):
    """DDPG reporting 10 × reward as each element's |TD error|."""

    def update(self, state, batch, weights, index):
        state, _, metrics = super().update(state, batch, weights, index)
        return state, 10.0 * batch.reward, metrics


register_agent("test-reward-as-td", lambda c: _RewardAsTD(c.ddpg))


def test_td_errors_reach_the_memory_each_element_came_from_when_slots_collide():
    """Two one-slot memories: every batch element has slot 0, whichever memory it came from.

    The engine used to write, per memory, "this element's error if it is mine, else the stored
    value" at every element's slot: with slot 0 repeated, the scatter kept an arbitrary one of
    those writes, so the error of a memory's own element was lost (here: left at +inf).
    """
    config = TrainConfig(
        memory="dual",
        beta=0.5,
        capacity=1,
        uniform_capacity=1,
        sampling="prioritized",
        trials=1,
        episodes=2,
        eval_every=1,
        steps=4,
    )
    config = dataclasses.replace(
        config, ddpg=dataclasses.replace(config.ddpg, updates_per_episode=1, batch_size=32)
    )
    # the seam: an agent whose |TD error| names the memory each element came from
    config = dataclasses.replace(config, agent="test-reward-as-td")
    # each memory holds one experience, with reward 1 (FIFO) and 2 (KDE)
    trial = training.init_trial(config, jax.random.key(0))
    memories = []
    for mem, reward in zip(trial.memories, (1.0, 2.0), strict=True):
        item = core.as_experience(jnp.zeros(2), jnp.zeros(3), reward, jnp.zeros(2), False)
        memories.append(core.add_one(FIFO(), mem, item, jax.random.key(1))[0])
    trial = trial._replace(memories=tuple(memories))

    with jax.enable_x64(True):
        learned = training.learn(config, trial, jax.random.key(2))
    assert float(learned.memories[0].td_error[0]) == 10.0
    assert float(learned.memories[1].td_error[0]) == 20.0


def test_route_td_errors_updates_only_the_source_memory():
    mems = tuple(core.init(FIFO(), 4, 1, 1) for _ in range(2))
    source = jnp.asarray([0, 1, 1, 0], jnp.int32)
    indices = jnp.asarray([2, 2, 3, 0], jnp.int32)
    routed = core.route_td_errors(mems, source, indices, jnp.asarray([-1.0, 2.0, 3.0, 4.0]))
    np.testing.assert_array_equal(routed[0].td_error, [4.0, 0.0, 1.0, 0.0])  # 0: never written
    np.testing.assert_array_equal(routed[1].td_error, [0.0, 0.0, 2.0, 3.0])


# ------------------------------------------------------------------------------- layouts


def test_presets_are_layouts_and_traced_values_come_from_the_layout():
    config = TrainConfig(memory="dual", beta=0.3, beta_final=0.6, beta_ramp_episodes=10)
    layout = config.layout
    assert [type(m.retention) for m in layout.memories] == [FIFO, KDE]
    assert layout.mixture == Linear(0.3, 0.6, 10)
    knobs = layout.knobs()
    assert float(knobs.beta) == pytest.approx(0.3) and float(knobs.beta_final) == pytest.approx(0.6)
    p = layout.probabilities(jnp.asarray(5), knobs)
    np.testing.assert_allclose(p, [0.55, 0.45], rtol=1e-6)
    # configs that differ only in traced values share one compiled program
    other = dataclasses.replace(config, beta=0.1, beta_final=0.9)
    assert programs.structural(config) == programs.structural(other)
    assert programs.structural(config) != programs.structural(
        dataclasses.replace(config, capacity=9)
    )
    hyp = TrainConfig(memory="hypothetical", alpha=0.7)
    assert float(hyp.layout.knobs().alpha) == pytest.approx(0.7)
    assert programs.structural(hyp) == programs.structural(dataclasses.replace(hyp, alpha=0.2))
    assert set(MEMORY_PRESETS) == {
        "fifo",
        "kde",
        "tde",
        "expl",
        "tde-rank",
        "reservoir",
        "full",
        "dual",
        "hypothetical",
    }


def test_a_three_memory_layout_trains_and_round_trips_through_config_json(tmp_path):
    box = MagmanParams().state_box + MagmanParams().action_box
    layout = MemoryLayout(
        memories=(
            MemorySpec(FIFO(), 500),
            MemorySpec(KDE.from_box(box), 300),
            MemorySpec(TDE(), 200, Prioritized()),
        ),
        mixture=(0.5, 0.3, 0.2),
    )
    config = TrainConfig(
        memory="custom", memories=layout, trials=2, episodes=4, eval_every=2, steps=30
    )
    assert TrainConfig.from_dict(json.loads(json.dumps(config.to_dict()))) == config
    result = run(config, progress=False)
    assert np.all(np.isfinite(result.task))
    hyp = TrainConfig(memory="hypothetical", alpha=0.5)
    custom = hyp.explicit()
    assert TrainConfig.from_dict(json.loads(json.dumps(custom.to_dict()))) == custom


@pytest.mark.parametrize(
    ("build", "match"),
    [
        (lambda: MemoryLayout(()), "one or more MemorySpec"),
        (lambda: MemoryLayout((MemorySpec(FIFO(), 10), MemorySpec(FIFO(), 10))), "need a mixture"),
        (lambda: MemoryLayout((MemorySpec(FIFO(), 10),), mixture=Constant(0.5)), "exactly two"),
        (
            lambda: MemoryLayout(
                (MemorySpec(FIFO(), 10), MemorySpec(FIFO(), 10)), mixture=(0.5, 0.6)
            ),
            "summing to 1",
        ),
        (lambda: MemorySpec(FIFO, 10), "RetentionPolicy"),
        (lambda: MemorySpec(FIFO(), 0), "capacity"),
        (lambda: MemorySpec(FIFO(), 10, sampler="uniform"), "SamplingPolicy"),
        (lambda: TrainConfig(memory="custom"), "memory='custom' needs memories="),
        (lambda: TrainConfig(memories=TrainConfig().layout), "goes with memory='custom'"),
    ],
)
def test_bad_layouts_are_refused_naming_the_problem(build, match):
    with pytest.raises(ValueError, match=match):
        build()


# ---------------------------------------------------------------------------------- Box


def test_box_maps_to_minus_one_one_and_back_and_refuses_bad_bounds():
    box = Box((0.0, -2.0), (4.0, 2.0))
    x = jnp.asarray([[1.0, 1.0], [4.0, -2.0]], jnp.float32)
    u = box.normalize(x)
    np.testing.assert_allclose(u, [[-0.5, 0.5], [1.0, -1.0]])
    np.testing.assert_allclose(box.denormalize(u), x)
    np.testing.assert_allclose(box.normalize_exact(x, jnp.float32), u)
    assert isinstance(box.normalize(np.asarray(x)), np.ndarray)
    assert (box + Box((1.0,), (2.0,))).dim == 3
    assert MagmanParams().state_box.low == MagmanParams().state_low
    for low, high, match in (
        ((0.0,), (0.0,), "low < high"),
        ((0.0, 1.0), (1.0,), "differ in length"),
        ((0.0,), (np.inf,), "finite"),
        (("a",), (1.0,), "numbers"),
        ((), (), "at least one"),
    ):
        with pytest.raises(ValueError, match=match):
            Box.of(low, high, "test box")


# --------------------------------------------------------------------------- persistence


def test_write_atomic_replaces_and_cleans_what_killed_writers_left(tmp_path):
    stale = tmp_path / ".a.json.tmp-999999999"
    stale.write_bytes(b"half")
    write_json(tmp_path / "a.json", {"format": "x", "version": 2})
    assert not stale.exists()
    assert read_checked(tmp_path / "a.json", "x", 2, "thing") == {"format": "x", "version": 2}
    with pytest.raises(ValueError, match="version 2; this retain reads version 3"):
        read_checked(tmp_path / "a.json", "x", 3, "thing")
    with pytest.raises(ValueError, match="not a retain thing"):
        read_checked(tmp_path / "a.json", "y", 2, "thing")
    write_atomic(tmp_path / "a.json", b"{not json")
    with pytest.raises(ValueError, match="damaged"):
        read_checked(tmp_path / "a.json", "x", 2, "thing")
    with pytest.raises(ValueError, match="holds no retain thing"):
        read_checked(tmp_path / "missing.json", "x", 2, "thing")
    with pytest.raises(ValueError, match="fields are damaged"):
        check_record({"format": "x"}, "here", "x", 1, "thing", lambda r: "seed" in r)
    out = write_atomic_dir(tmp_path / "dir", {"one": b"1"})
    write_atomic_dir(out, {"two": b"2"})
    assert sorted(p.name for p in out.iterdir()) == ["two"]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.json", "dir"]


def test_no_package_attribute_hides_a_submodule():
    """``from retain.engine import train`` must not give a function where a module of that
    name exists (users could not reach the module's other names)."""
    import importlib
    import importlib.util
    import pkgutil

    import retain

    hidden = []
    for info in pkgutil.walk_packages(retain.__path__, "retain."):
        parent_name, _, child = info.name.rpartition(".")
        try:
            module = importlib.import_module(info.name)
        except ImportError as error:  # an optional extra (SB3, Ray) not installed
            extras = ("torch", "stable_baselines3", "ray")
            assert any(importlib.util.find_spec(name) is None for name in extras), error
            continue
        attribute = getattr(importlib.import_module(parent_name), child, module)
        if attribute is not module:
            hidden.append(info.name)
    assert not hidden, hidden


def test_engine_modules_and_functions_are_both_reachable():
    import retain.engine as engine
    from retain.engine import driver, results
    from retain.engine import training as module

    # the package's names are the modules' own objects, not copies or wrappers
    assert engine.train is module.train and engine.train_trials is module.train_trials
    assert engine.Metrics is module.Metrics
    assert driver.run is engine.run and results.read_result is engine.read_result
