"""The training engine: determinism, trial independence, pure == driven, configs, results."""

from __future__ import annotations

import dataclasses
import json

import jax
import numpy as np
import pytest

import retain
from retain import cli
from retain.agents.ddpg import DDPGConfig
from retain.agents.learner import paper_settings
from retain.agents.td3 import TD3Config
from retain.engine import programs, training
from retain.engine.config import MEMORY_PRESETS, TrainConfig
from retain.engine.driver import run
from retain.engine.exploration import ExplorationConfig
from retain.engine.results import read_result, write_result
from retain.engine.training import train_trials

# Small but complete: every stage (rollout, writes, updates, evaluation) runs.
SMALL = TrainConfig(
    trials=3, episodes=4, eval_every=2, steps=30, ddpg=DDPGConfig(updates_per_episode=10)
)


def small(**changes) -> TrainConfig:
    return dataclasses.replace(SMALL, **changes)


def test_same_seed_bit_identical_and_trials_independent():
    first, second = run(SMALL, progress=False), run(SMALL, progress=False)
    for name in ("task", "generalization", "train_reward"):
        np.testing.assert_array_equal(getattr(first, name), getattr(second, name))
    assert first.task.shape == (3, 3) and first.train_reward.shape == (3, 4)
    # different trials of one vmapped run differ
    assert len({tuple(row) for row in first.train_reward.tolist()}) == 3
    other = run(small(seed=1), progress=False)
    assert not np.array_equal(first.train_reward, other.train_reward)


def test_driver_equals_pure_single_program():
    driven = run(SMALL, progress=False)
    pure = train_trials(SMALL)
    np.testing.assert_array_equal(driven.task, np.asarray(pure.task))
    np.testing.assert_array_equal(driven.generalization, np.asarray(pure.generalization))
    np.testing.assert_array_equal(driven.train_reward, np.asarray(pure.train_reward))


# Every field a stage could read, off its default: if programs.UNREAD_BY wrongly listed one as
# unread by a stage, the staged driver would train a different config than the single program.
EVERYTHING_CHANGED = dict(
    trials=2,
    episodes=4,
    eval_every=2,
    steps=25,
    n_coils=2,
    substeps=3,
    coil_origin=0.0,
    rail_bounce=0.001,
    rail_penalty=10.0,
    reward_scale=0.1,
    replacement=False,
    capacity=60,
    seed=3,
    ddpg=DDPGConfig(
        actor_hidden=(20, 10),
        critic_state_hidden=15,
        critic_hidden=(12, 8),
        actor_lr=3e-4,
        critic_lr=2e-3,
        gamma=0.9,
        tau=0.05,
        batch_size=8,
        updates_per_episode=7,
        learning_starts=40,  # episode 0 wholly, episode 1 partly within the warm-up
        last_layer_init="fan_in",
    ),
    exploration=ExplorationConfig(
        process="random_walk",
        walk_decay=0.01,
        walk_scale=0.4,
        schedule="linear",
        slope=0.2,
        floor=0.3,
        stop_episode=3,
    ),
)


@pytest.mark.parametrize(
    "layout",
    [
        dict(memory="dual", beta=0.4, uniform_capacity=40),
        dict(memory="hypothetical", alpha=0.3, passive=True),  # uniform_capacity is dual's
    ],
    ids=["dual", "hypothetical-passive"],
)
def test_staged_driver_equals_single_program_with_every_field_changed(layout):
    config = TrainConfig(**EVERYTHING_CHANGED, **layout)
    driven, pure = run(config, progress=False), train_trials(config)
    for name in ("task", "generalization", "train_reward", "saturation"):
        np.testing.assert_array_equal(getattr(driven, name), np.asarray(getattr(pure, name)))


def test_staged_driver_equals_single_program_for_td3_with_its_own_settings():
    """TD3's own group, every learner field off the paper's: the action at the critic's input,
    one update per step, a warm-up over two episodes and part of a third."""
    options = paper_settings(
        TD3Config,
        actor_hidden=(16, 12),
        critic_state_hidden=None,
        critic_hidden=(14, 10),
        batch_size=12,
        updates_per_episode=None,
        learning_starts=60,
        last_layer_init="fan_in",
        policy_delay=3,
    )
    config = TrainConfig(
        agent="td3", trials=2, episodes=4, eval_every=2, steps=25, memory="dual", td3=options
    )
    driven, pure = run(config, progress=False), train_trials(config)
    for name in ("task", "generalization", "train_reward", "saturation"):
        np.testing.assert_array_equal(getattr(driven, name), np.asarray(getattr(pure, name)))


def test_stages_are_shared_by_configs_that_differ_elsewhere():
    from retain.engine import driver

    driver.clear_compiled()
    linear = ExplorationConfig(schedule="linear", stop_episode=1)
    configs = (SMALL, small(memory="dual"), small(coil_origin=0.0), small(reward_scale=0.5))
    results = [
        run(c, progress=False) for c in (*configs, small(rail_bounce=0.001, exploration=linear))
    ]
    info = driver._compiled_stage.cache_info()
    # act: two (the coils, reward scale and schedule are its inputs; the rail bounce is built
    # in); remember: fifo, dual; update: fifo, dual; evaluate: one (all its task constants
    # are inputs)
    assert (info.misses, info.hits) == (2 + 2 + 2 + 1, 20 - 7)
    hypothetical = small(memory="hypothetical")
    for config in (hypothetical, dataclasses.replace(hypothetical, coil_origin=0.0)):
        run(config, progress=False)
    # its writer runs the model, with the task's constants as inputs: one more remember
    assert driver._compiled_stage.cache_info().misses == 7 + 1
    # and a shared program computes with each config's own constants, not the first one's
    # (found by the mutation pass: an evaluation that ignored its inputs survived)
    pure = train_trials(configs[2])
    for name in ("task", "generalization", "train_reward"):
        np.testing.assert_array_equal(getattr(results[2], name), np.asarray(getattr(pure, name)))


def test_the_update_stage_returns_the_memories_only_where_it_writes_them():
    """FIFO with uniform sampling writes nothing back, so its compiled update stage need not
    pass the memories through; prioritized sampling writes |TD errors| back. Found by the
    mutation pass: an update that always returned them survived."""
    for config, writes in (
        (small(trials=1), False),
        (small(trials=1, sampling="prioritized"), True),
    ):
        trial = training.init_trial(config, jax.random.key(0))
        stage = jax.jit(training.update, static_argnums=0)
        _, memories, done = stage(
            config, trial.agent, trial.memories, trial.knobs, trial.episode, jax.random.key(1)
        )
        assert training.updates_write_memories(config) == writes
        assert (memories is not None) == writes and int(done) == int(trial.episode) + 1


def test_a_writer_with_a_simulator_of_its_own_keeps_it():
    """The hypothetical writer takes the task's constants as inputs only when it simulates the
    config's own task; a user's simulator (here other coils, every experience synthetic) is
    left as it is: the staged driver trains what the single program trains."""
    import functools

    from retain.envs import magman

    layout = small(memory="hypothetical", alpha=1.0).layout
    elsewhere = functools.partial(magman.transition, magman.MagmanParams(coil_origin=0.0))
    custom = dataclasses.replace(
        layout, writer=dataclasses.replace(layout.writer, simulate=elsewhere)
    )
    config = small(memory="custom", memories=custom)
    driven, pure = run(config, progress=False), train_trials(config)
    for name in ("task", "generalization", "train_reward"):
        np.testing.assert_array_equal(getattr(driven, name), np.asarray(getattr(pure, name)))
    own = run(small(memory="hypothetical", alpha=1.0), progress=False)
    assert not np.array_equal(own.task, driven.task)  # the other coils do matter


def test_driver_init_equals_init_trial_and_shares_the_networks_program():
    import jax

    from retain.engine import driver
    from retain.engine.training import init_trial, knobs, trial_keys

    driver.clear_compiled()
    fan_in = small(ddpg=dataclasses.replace(SMALL.ddpg, last_layer_init="fan_in"))
    for config in (SMALL, small(memory="dual", beta=0.5), small(memory="kde"), fan_in):
        with jax.enable_x64(True):
            keys = trial_keys(config)
            parts = driver.compiled(config)[0](keys, knobs(config))
            whole = jax.jit(jax.vmap(lambda k, c=config: init_trial(c, k)))(keys)

        def raw(tree):
            return [
                np.asarray(
                    jax.random.key_data(x)
                    if jax.dtypes.issubdtype(x.dtype, jax.dtypes.prng_key)
                    else x
                )
                for x in jax.tree_util.tree_leaves(tree)
            ]

        for got, want in zip(raw(parts), raw(whole), strict=True):
            np.testing.assert_array_equal(got, want)
    # three memory layouts and two last-layer inits: the networks' init compiled once
    assert driver._compiled_agent_init.cache_info().misses == 1


@pytest.mark.parametrize("memory", sorted(MEMORY_PRESETS))
def test_every_memory_kind_trains(memory):
    result = run(small(memory=memory, trials=2), progress=False)
    assert np.all(np.isfinite(result.task)) and np.all(np.isfinite(result.train_reward))
    assert np.all(result.task <= 0)  # rewards are never positive


def test_prioritized_sampling_and_beta_schedule_train():
    for config in (
        small(sampling="prioritized", trials=2),
        small(memory="dual", beta=0.0, beta_final=1.0, trials=2),
    ):
        assert np.all(np.isfinite(run(config, progress=False).task))


def test_the_first_evaluation_depends_only_on_the_initial_actor():
    # Evaluation 0 happens before any exploring or learning: without exploration noise it is the
    # same, bit for bit; the later ones, after training on other experiences, are not.
    quiet = run(small(exploration=ExplorationConfig(epsilon0=0.0)), progress=False)
    noisy = run(SMALL, progress=False)
    np.testing.assert_array_equal(quiet.task[:, 0], noisy.task[:, 0])
    np.testing.assert_array_equal(quiet.generalization[:, 0], noisy.generalization[:, 0])
    assert not np.array_equal(quiet.task[:, 1:], noisy.task[:, 1:])


@pytest.mark.parametrize(
    ("changes", "match"),
    [
        ({"memory": "lifo"}, "unknown memory kind"),
        ({"sampling": "greedy"}, "unknown sampling"),
        ({"beta": 1.5}, "beta must be a finite number in"),
        ({"beta": -0.1}, "beta must be a finite number in"),
        ({"alpha": float("nan")}, "alpha must be a finite number in"),
        ({"capacity": 0}, "capacity must be an int in 1..2147483647"),
        ({"trials": -2}, "trials must be an int >= 1"),
        ({"episodes": 5, "eval_every": 2}, "multiple of eval_every"),
        ({"kde_c": 0.0}, "kde_c"),
        ({"n_coils": 7}, "n_coils"),
    ],
)
def test_bad_config_is_refused_before_any_work(changes, match):
    with pytest.raises(ValueError, match=match):
        dataclasses.replace(SMALL, **changes)


@pytest.mark.parametrize(
    ("changes", "match"),
    [
        ({"gamma": 1.0}, "gamma"),
        ({"tau": 0.0}, "tau"),
        ({"batch_size": 0}, "batch_size"),
        ({"actor_hidden": ()}, "actor_hidden"),
    ],
)
def test_bad_ddpg_config(changes, match):
    with pytest.raises(ValueError, match=match):
        DDPGConfig(**changes)


def test_results_directory_round_trip_and_corruption(tmp_path):
    result = run(SMALL, progress=False)
    out = write_result(result, tmp_path / "run")
    assert sorted(p.name for p in out.iterdir()) == [
        "config.json",
        "manifest.json",
        "metrics.csv.gz",
        "metrics.npz",
    ]
    assert [p.name for p in tmp_path.iterdir()] == ["run"]  # no staging left behind
    loaded = read_result(out)
    assert loaded.config == SMALL
    np.testing.assert_array_equal(loaded.task, result.task)
    manifest = json.loads((out / "manifest.json").read_text())
    assert manifest["trials"] == [0, 3] and manifest["episodes"] == 4
    write_result(result, out)  # replacing an existing result works
    metrics = out / "metrics.npz"
    damaged = bytearray(metrics.read_bytes())
    damaged[len(damaged) // 2] ^= 0xFF
    metrics.write_bytes(bytes(damaged))
    with pytest.raises(ValueError, match="corrupted"):
        read_result(out)
    (out / "manifest.json").unlink()
    with pytest.raises(ValueError, match="not a complete"):
        read_result(out)


def test_cli_train_writes_results(tmp_path, capsys):
    out = tmp_path / "cli-run"
    cli.main(
        [
            "train",
            "--memory",
            "dual",
            "--beta",
            "0.5",
            "--trials",
            "2",
            "--episodes",
            "4",
            "--eval-every",
            "2",
            "--steps",
            "30",
            "--ddpg.updates-per-episode",
            "5",
            "--no-progress",
            "--out",
            str(out),
        ]
    )
    printed = capsys.readouterr().out
    assert "dual: final task" in printed and "results written" in printed
    config = read_result(out).config
    assert config.memory == "dual" and config.beta == 0.5 and config.ddpg.updates_per_episode == 5


@pytest.mark.parametrize(
    "argv",
    [
        ["train", "--memory", "lifo"],
        ["train", "--beta", "2"],
        ["train", "--trials", "-1"],
        ["train", "--episodes", "abc"],
    ],
)
def test_cli_bad_train_arguments_exit_2(argv, capsys):
    with pytest.raises(SystemExit) as exit_info:
        cli.main(argv)
    assert exit_info.value.code == 2


def test_engine_leaves_x64_off():
    run(SMALL, progress=False)
    assert not jax.config.jax_enable_x64


def test_passive_memories_observe_without_changing_learning():
    """Fig. 4's passive memories see the stream but the learner's results stay bit-identical."""
    config = small(capacity=50)
    watched = run(dataclasses.replace(config, passive=True), progress=False)
    plain = run(config, progress=False)
    np.testing.assert_array_equal(watched.train_reward, plain.train_reward)
    np.testing.assert_array_equal(watched.task, plain.task)
    assert set(watched.passive) == {"fifo", "tde", "kde"}
    for states in watched.passive.values():
        assert states.shape == (3, 50, 2) and np.all(np.isfinite(states))
    assert not plain.passive


def test_trains_on_the_pendulum_swing_up():
    config = small(task="pendulum", memory="dual", uniform_capacity=100)
    assert isinstance(config.params, retain.envs.PendulumParams)
    result = run(config, progress=False)
    assert result.task.shape == (config.trials, config.evaluations)
    assert np.all(np.isfinite(result.task)) and np.all(np.isfinite(result.generalization))
    # The pendulum's score: reward per step, in (-(5π + 0.1·30 + 3)/100, 0]; hanging still
    # scores -5π/100 ≈ -0.157.
    assert np.all(result.task <= 0) and np.all(result.task > -0.3)
    assert result.first_trial == 0 and result.summary()
    with pytest.raises(ValueError, match="n_coils belong to the Magman task"):
        small(task="pendulum", n_coils=2)
    with pytest.raises(ValueError, match="unknown task"):
        small(task="cartpole")


def test_fused_configs_give_each_config_its_own_results():
    from retain.engine.driver import fusable, run_fused

    base = small(memory="dual", capacity=100, uniform_capacity=100)
    low, high = (dataclasses.replace(base, beta=b) for b in (0.25, 0.75))
    # one config fused alone: its knobs ride on the trials axis, bit-identical to run()
    alone = run_fused([low], progress=False)[0]
    expected = run(low, progress=False)
    for name in ("task", "generalization", "train_reward", "saturation"):
        np.testing.assert_array_equal(getattr(alone, name), getattr(expected, name))
    # several: each config's trials keep their keys and knobs, wherever they sit in the batch
    both, swapped = run_fused([low, high], progress=False), run_fused([high, low], progress=False)
    assert both[0].config == low and both[1].config == high
    np.testing.assert_array_equal(both[0].train_reward, swapped[1].train_reward)
    np.testing.assert_array_equal(both[1].task, swapped[0].task)
    assert not np.array_equal(both[0].train_reward, both[1].train_reward)  # β acts per trial
    # against running apart: a wider batch rounds matrix products differently (float32), so
    # results agree to rounding here and drift apart as training goes on
    np.testing.assert_allclose(both[0].train_reward, expected.train_reward, atol=1e-4)
    assert fusable(low, high) and not fusable(low, small(memory="fifo"))
    with pytest.raises(ValueError, match="differ only in traced values"):
        run_fused([low, small(memory="fifo")], progress=False)


def test_synthetic_state_experiences_use_the_current_policy_and_round_trip(tmp_path):
    config = small(memory="hypothetical", alpha=0.3, synthetic="S")
    assert config.layout.writer.synthetic == "S"
    result = run(config, progress=False)
    assert np.all(np.isfinite(result.task))
    write_result(result, tmp_path / "s")
    assert read_result(tmp_path / "s").config == config
    layout = config.layout
    assert type(layout).from_dict(layout.to_dict(), layout.writer.simulate) == layout


def test_stages_that_run_networks_keep_xla_defaults(monkeypatch):
    """The remember stage of a config with passive memories computes the critic's TD errors for
    the passive TDE memory: it must keep XLA's default compilation (wider vectors changed which
    experiences that memory keeps, measured), so its contents equal a build with no options;
    a dual config's writes get the memories' write options."""
    from retain.engine import driver
    from retain.memory import core

    # big enough (full 2,000-slot memories) for wider vectors to change the TDE memory's choice
    passive = small(passive=True, trials=2, episodes=20, eval_every=20, steps=200, capacity=2000)
    assert programs.compiler_options("remember", passive) is None
    assert programs.compiler_options("remember", small(memory="hypothetical")) is None
    assert programs.compiler_options("remember", SMALL) == core.WRITE_COMPILER_OPTIONS
    assert programs.compiler_options("update", small(memory="dual")) is None
    chosen = run(passive, progress=False)
    driver.clear_compiled()
    monkeypatch.setattr(driver, "compiler_options", lambda name, config: None)
    plain = run(passive, progress=False)
    driver.clear_compiled()
    assert set(chosen.passive) == {"fifo", "tde", "kde"}
    for name, states in plain.passive.items():
        np.testing.assert_array_equal(chosen.passive[name], states)
