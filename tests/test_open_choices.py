"""Every open choice of docs/protocol.md does what it claims, and the defaults did not move."""

from __future__ import annotations

import dataclasses
import math
import typing

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from retain.agents import ddpg, sac
from retain.agents.ddpg import DDPGConfig
from retain.engine import training as engine
from retain.engine.config import TrainConfig
from retain.engine.driver import run
from retain.engine.exploration import ExplorationConfig, scheduled_scale
from retain.engine.profiles import FACTORS, PROFILES, ProfileName, apply_overrides, profile_config
from retain.envs import magman
from retain.envs.magman import MagmanParams
from retain.memory import core
from retain.memory.retention import FIFO
from retain.memory.sampling import gather_mixture, plan_without_replacement

# ----------------------------------------------------------------------------- simulator


def test_coil_origin_moves_every_coil():
    assert MagmanParams().coil_positions == pytest.approx((0.025, 0.05, 0.075))
    moved = MagmanParams(coil_origin=0.0, n_coils=4)
    assert moved.coil_positions == pytest.approx((0.0, 0.025, 0.05, 0.075))
    forces = np.asarray(magman.coil_forces(moved, jnp.asarray(0.0)))
    assert forces[0] == 0.0 and np.all(forces[1:] > 0)  # coil 1 sits under the ball


def test_rail_penalty_appears_exactly_when_a_rail_end_is_hit():
    params = MagmanParams(rail_bounce=0.001, rail_penalty=10.0)
    states = jnp.asarray([[0.104, 0.4], [-0.034, -0.4], [0.05, 0.0], [0.1, -0.1]])
    currents = jnp.zeros((4, 3))
    moved = magman.integrate(params, states, currents)
    hit = np.asarray(magman.off_rail(params, moved))
    assert hit.tolist() == [True, True, False, False]
    next_states, rewards = magman.transition(params, states, currents)
    expected = np.asarray(magman.performance(params, next_states)) - 10.0 * hit
    np.testing.assert_allclose(np.asarray(rewards), expected, rtol=0, atol=1e-6)
    # the ball leaves each end inward at the bounce speed, not stopped
    np.testing.assert_allclose(np.asarray(next_states[:2]), [[0.105, -0.001], [-0.035, 0.001]])
    # paper text: stopped, no penalty
    plain_states, plain = magman.transition(MagmanParams(), states, currents)
    np.testing.assert_array_equal(np.asarray(plain_states[:2, 1]), [0.0, 0.0])
    np.testing.assert_array_equal(plain, magman.performance(MagmanParams(), plain_states))


def test_reward_scale_scales_the_learner_reward_but_not_the_performance():
    state = jnp.asarray([0.01, 0.2])
    scaled = MagmanParams(reward_scale=0.1)
    assert float(magman.reward(scaled, state)) == pytest.approx(0.1 * -(100 * 0.025 + 5 * 0.2))
    assert float(magman.performance(scaled, state)) == pytest.approx(-(100 * 0.025 + 5 * 0.2))
    # evaluations report eq. 10 whatever the reward: same actor, same scores
    base = TrainConfig(trials=1, episodes=2, eval_every=1, steps=30)
    actor = ddpg.init_actor(jax.random.key(3), base.ddpg, 2, 3)
    plain = engine.evaluate(base, actor)
    other = engine.evaluate(dataclasses.replace(base, reward_scale=0.1, rail_penalty=10.0), actor)
    np.testing.assert_array_equal(np.asarray(plain[:2]), np.asarray(other[:2]))


def test_gymnasium_env_takes_the_simulator_choices():
    env = magman.MagmanEnv(coil_origin=0.0, reward_scale=0.1)
    env.reset(options={"state": (0.035, 0.0)})
    _, reward, *_ = env.step(np.zeros(3))
    assert reward == pytest.approx(0.0, abs=1e-6)
    assert env.params.coil_positions[0] == 0.0


# ----------------------------------------------------------------------------- exploration


def test_linear_schedule_with_floor_and_stop_episode():
    linear = ExplorationConfig(schedule="linear")
    values = np.asarray(linear.scale(jnp.asarray([0, 1, 250, 500, 1500])))
    np.testing.assert_allclose(values, [1.0, 0.9982, 0.55, 0.1, 0.1], rtol=1e-6)
    stopped = ExplorationConfig(stop_episode=1000)
    values = np.asarray(stopped.scale(jnp.asarray([999, 1000, 1800])))
    assert values[0] == pytest.approx(0.998**999, rel=1e-4)  # float32 λ
    # ε is 0 from the stop episode on (this had been folded into the comment above by the
    # formatter, so a stop one episode late survived the mutation pass)
    assert values[1] == values[2] == 0.0
    assert float(ExplorationConfig(decay=0.995).scale(600)) == pytest.approx(0.995**600, 1e-4)


def test_ou_step_follows_its_time_step():
    """n ← n - θ n dt + σ √dt ξ at a dt other than 1 (every other test runs dt = 1, where
    σ √dt and σ / √dt, or θ n dt and θ n / dt, agree)."""
    ou = ExplorationConfig(theta=0.15, sigma=0.2, dt=0.25)
    noise, key = jnp.asarray([0.5, -1.0, 2.0], jnp.float32), jax.random.key(3)
    xi = np.asarray(jax.random.normal(key, (3,), jnp.float32), np.float64)
    expected = np.asarray(noise) * (1 - 0.15 * 0.25) + 0.2 * np.sqrt(0.25) * xi
    np.testing.assert_allclose(np.asarray(ou.step(noise, key)), expected, rtol=1e-6)


@pytest.mark.parametrize(
    "exploration",
    [
        ExplorationConfig(),
        ExplorationConfig(decay=0.995, epsilon0=0.7),
        ExplorationConfig(schedule="linear"),
        ExplorationConfig(stop_episode=1000),
        ExplorationConfig(schedule="linear", slope=0.01, floor=0.05, stop_episode=37),
    ],
    ids=["paper", "decay-eps0", "linear", "stop", "linear-stop"],
)
def test_schedule_as_inputs_gives_the_schedules_bits(exploration):
    """The rollout takes ε_k's schedule as inputs (one program for every schedule): in a
    compiled program they give exactly what the schedule built in as constants gives."""
    k = jnp.arange(2001, dtype=jnp.int32)
    with jax.enable_x64(True):
        built_in = jax.jit(jax.vmap(exploration.scale))(k)
        as_inputs = jax.jit(jax.vmap(scheduled_scale, in_axes=(None, 0)))(
            exploration.schedule_values(), k
        )
    np.testing.assert_array_equal(np.asarray(as_inputs), np.asarray(built_in))


def test_task_constants_as_inputs_give_the_constants_bits():
    """A program that takes MagmanParams.INPUTS as inputs computes the same transitions as
    the params with them built in, rail hits included; other names are refused."""
    params = MagmanParams(coil_origin=0.0, rail_bounce=0.001, rail_penalty=10.0, reward_scale=0.1)
    rng = np.random.default_rng(0)
    states = rng.uniform([-0.04, -0.5], [0.11, 0.5], (4096, 2)).astype(np.float32)
    currents = rng.uniform(0.0, 0.6, (4096, 3)).astype(np.float32)
    with jax.enable_x64(True):
        built_in = jax.jit(params.transition)(states, currents)
        traced = jax.jit(lambda v, s, a: MagmanParams().with_inputs(v).transition(s, a))
        as_inputs = traced(params.inputs(), states, currents)
    hits = magman.off_rail(params, magman.integrate(params, states, currents))
    assert 0 < int(np.sum(hits)) < len(states)  # both kinds of step are compared
    for got, want in zip(as_inputs, built_in, strict=True):
        assert got.dtype == want.dtype == jnp.float32
        np.testing.assert_array_equal(np.asarray(got), np.asarray(want))
    with pytest.raises(ValueError, match=r"MagmanParams inputs are .*\['mass'\]"):
        MagmanParams().with_inputs({"mass": 1.0})


def test_random_walk_is_clipped_and_carried_across_episodes_while_ou_is_reset():
    walk = ExplorationConfig(process="random_walk")
    noise = jnp.zeros(3)
    for k in jax.random.split(jax.random.key(0), 2000):
        noise = walk.step(noise, k)
        assert float(jnp.max(jnp.abs(noise))) <= 1.0
    carried = jnp.asarray([0.5, -0.5, 0.9])
    np.testing.assert_array_equal(walk.start(carried), carried)
    np.testing.assert_array_equal(ExplorationConfig().start(carried), jnp.zeros(3))
    # in the engine: the second episode starts from the first episode's final noise
    config = TrainConfig(trials=1, episodes=2, eval_every=1, steps=20, exploration=walk)
    with jax.enable_x64(True):
        trial = engine.init_trial(config, jax.random.key(1))
        k_roll = jax.random.split(trial.key, 5)[1]  # the key episode() gives its rollout
        _, _, end = engine.rollout(config, trial, k_roll)
        assert float(jnp.max(jnp.abs(end))) > 0.0
        after, _ = engine.episode(config, trial)
        np.testing.assert_array_equal(after.noise, end)  # what the next rollout starts from
        zero = after._replace(noise=jnp.zeros(3, jnp.float32))
        first = engine.rollout(config, after, jax.random.key(5))[0].action[0]
        from_zero = engine.rollout(config, zero, jax.random.key(5))[0].action[0]
        assert not np.array_equal(first, from_zero)
        ou = dataclasses.replace(config, exploration=ExplorationConfig())
        a = engine.rollout(ou, after, jax.random.key(5))[0].action
        b = engine.rollout(ou, zero, jax.random.key(5))[0].action
        np.testing.assert_array_equal(a, b)  # OU ignores the carried noise: reset


# ------------------------------------------------------------------------------ networks


def test_last_layer_init_small_or_fan_in():
    for kind, check in (("small", lambda b, n: b <= 3e-3), ("fan_in", lambda b, n: b > 3e-3)):
        config = DDPGConfig(last_layer_init=kind)
        actor = ddpg.init_actor(jax.random.key(0), config, 2, 3)
        critic = ddpg.init_critic(jax.random.key(0), config, 2, 3)
        for params in (actor, critic):
            w, _ = params[-1]
            bound = float(jnp.max(jnp.abs(w)))
            assert check(bound, w.shape[0]) and bound <= 1 / math.sqrt(w.shape[0])
            hidden, _ = params[0]  # other layers are fan-in either way
            assert float(jnp.max(jnp.abs(hidden))) > 3e-3
    with pytest.raises(ValueError, match="last_layer_init"):
        DDPGConfig(last_layer_init="xavier")


# ------------------------------------------------------------------------------ sampling


def _memory(size: int, capacity: int = 2000):
    mem = core.init(FIFO(), capacity, 2, 3)
    episode = core.as_experience(
        jnp.zeros((size, 2)),
        jnp.zeros((size, 3)),
        jnp.arange(size, dtype=jnp.float32),
        jnp.zeros((size, 2)),
        False,
    )
    return core.add(FIFO(), mem, episode, jax.random.key(0))[0]


def test_batches_without_replacement_draw_each_experience_evenly():
    full, small = _memory(2000), _memory(200)
    source, indices = plan_without_replacement([full], jnp.ones(1), jax.random.key(0), 100, 16)
    assert source.shape == indices.shape == (100, 16)
    assert len(np.unique(np.asarray(indices))) == 1600  # 1600 draws from 2000: all distinct
    _, indices = plan_without_replacement([small], jnp.ones(1), jax.random.key(1), 100, 16)
    counts = np.bincount(np.asarray(indices).ravel(), minlength=2000)
    assert np.all(counts[:200] == 8) and np.all(counts[200:] == 0)  # only filled slots, 8 each
    # a mixture: each memory's draws are without replacement, sources follow the weights
    source, indices = plan_without_replacement(
        [full, small], jnp.asarray([0.75, 0.25]), jax.random.key(2), 100, 16
    )
    source, indices = np.asarray(source).ravel(), np.asarray(indices).ravel()
    assert abs(np.mean(source == 1) - 0.25) < 0.04
    assert len(np.unique(indices[source == 0])) == np.sum(source == 0)
    assert np.all(indices[source == 1] < 200)
    batch = gather_mixture([full, small], jnp.asarray(source[:16]), jnp.asarray(indices[:16]))
    np.testing.assert_array_equal(batch.reward, indices[:16].astype(np.float32))


def test_without_replacement_trains_and_needs_uniform_sampling():
    config = TrainConfig(memory="dual", trials=2, episodes=4, eval_every=2, steps=30)
    plain = run(config, progress=False)
    shuffled = run(dataclasses.replace(config, replacement=False), progress=False)
    assert np.all(np.isfinite(shuffled.task)) and not np.array_equal(plain.task, shuffled.task)
    with pytest.raises(ValueError, match="replacement=False"):
        TrainConfig(replacement=False, sampling="prioritized")


def test_saturation_is_recorded_per_evaluation():
    config = TrainConfig(trials=2, episodes=4, eval_every=2, steps=30)
    result = run(config, progress=False)
    assert result.saturation.shape == result.task.shape
    assert np.all((result.saturation >= 0) & (result.saturation <= 1))
    # a huge output layer saturates everywhere; a zero one nowhere
    actor = ddpg.init_actor(jax.random.key(0), DDPGConfig(), 2, 3)
    w, b = actor[-1]
    assert float(engine.saturation(ddpg.DDPG(), [*actor[:-1], (w * 0, b * 0)])) == 0.0
    assert float(engine.saturation(ddpg.DDPG(), [*actor[:-1], (w * 0, b * 0 + 10.0)])) == 1.0
    # saturated means |pre-tanh| > 3, not >= (found by the mutation pass)
    assert float(engine.saturation(ddpg.DDPG(), [*actor[:-1], (w * 0, b * 0 + 3.0)])) == 0.0
    # an agent without a pre-tanh output reports a float32 NaN, as the others report float32,
    # also in x64 mode, where the engine runs (found by the mutation pass)
    with jax.enable_x64(True):
        none = engine.saturation(sac.SAC(), None)
    assert none.dtype == np.float32 and np.isnan(none)


# ------------------------------------------------------------------------------ profiles


def test_every_factor_and_the_authors_profile_build_valid_configs():
    base = TrainConfig()
    for factor in FACTORS:
        changed = apply_overrides(base, factor.overrides, factor.name)
        assert changed != base, factor.name
    authors = profile_config(base, "authors-code")
    assert authors.coil_origin == 0.0 and authors.reward_scale == 0.1
    assert authors.exploration.process == "random_walk"
    assert authors.exploration.schedule == "linear"
    assert authors.ddpg.last_layer_init == "fan_in" and not authors.replacement
    assert authors.rail_penalty == 10.0 and authors.rail_bounce == 0.001
    assert profile_config(base, "paper-text") == base
    assert set(PROFILES) == set(typing.get_args(ProfileName))  # the CLI's choices
    assert profile_config(base, "updates-400") == apply_overrides(
        base, {"ddpg.updates_per_episode": 400}, "updates-400"
    )


@pytest.mark.parametrize(
    ("overrides", "match"),
    [
        ({"coil_orgin": 0.0}, "unknown config field 'coil_orgin'"),
        ({"exploration.proces": "ou"}, "unknown config field 'exploration.proces'"),
        ({"exploration": {"process": "levy"}}, "exploration process"),
        ({"ddpg": 3}, "'ddpg' is a group"),
        ({"capacity": "many"}, "capacity"),
        ({"trials": 3}, "set by the scale"),
        ({"reward_scale": 0.0}, "reward_scale"),
        ({"coil_origin.x": 1}, "unknown config field 'coil_origin.x'"),
    ],
)
def test_bad_overrides_are_refused_naming_them(overrides, match):
    with pytest.raises(ValueError, match=match) as error:
        apply_overrides(TrainConfig(), overrides, "variant 'v'")
    assert "variant 'v'" in str(error.value)
