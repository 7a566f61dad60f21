"""Episodic tasks through the engine: resets, terminations against truncations, evaluation on
held-out resets, and the gymnax adapter against gymnax's own step and Gymnasium's."""

from __future__ import annotations

import dataclasses
from typing import ClassVar

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from retain.box import Box
from retain.engine import training
from retain.engine.config import TrainConfig
from retain.engine.driver import run
from retain.engine.exploration import ExplorationConfig
from retain.envs.registry import register_task, task_names
from retain.envs.task import EVALUATION_RESETS, EpisodicTask, has_model


@dataclasses.dataclass(frozen=True)
class Track:
    """A double integrator on a track: x'' = u, a reset at x ~ U(-0.5, 0.5) at rest, and the
    episode terminates (reward -10) when the cart leaves |x| < 1."""

    dt: float = 0.1

    name: ClassVar[str] = "test-track"

    @property
    def state_box(self) -> Box:
        return Box((-1.0, -2.0), (1.0, 2.0))

    @property
    def action_box(self) -> Box:
        return Box((-1.0,), (1.0,))

    def reset(self, key):
        state = {"x": jax.random.uniform(key, (), jnp.float32, -0.5, 0.5), "v": jnp.float32(0.0)}
        return state, jnp.stack([state["x"], state["v"]])

    def step(self, key, state, action):
        v = state["v"] + self.dt * action[0]
        x = state["x"] + self.dt * v
        terminated = jnp.abs(x) >= 1.0
        reward = jnp.where(terminated, -10.0, -(x**2) - 0.1 * action[0] ** 2).astype(jnp.float32)
        return {"x": x, "v": v}, jnp.stack([x, v]), reward, terminated, jnp.asarray(False)


register_task(Track)


def _config(**changes) -> TrainConfig:
    values = {"trials": 2, "episodes": 4, "eval_every": 2, "steps": 100} | changes
    return TrainConfig(task="test-track", **values)


def test_an_episodic_task_is_a_registered_name_without_a_model():
    assert "test-track" in task_names()
    task = _config().params
    assert isinstance(task, EpisodicTask) and not has_model(task)
    assert training.evaluation_episodes(task) == sum(EVALUATION_RESETS)
    with pytest.raises(ValueError, match=r"memory='hypothetical'.*task='test-track' has none"):
        _config(memory="hypothetical")
    with pytest.raises(ValueError, match="substeps belongs to the magman and pendulum"):
        _config(substeps=4)
    with pytest.raises(ValueError, match=r"n_coils.*belong to the Magman task"):
        _config(n_coils=2)
    with pytest.raises(ValueError, match=r"unknown task 'cartpole'; choose one of \[.*'magman'"):
        TrainConfig(task="cartpole")


def test_the_rollout_resets_on_termination_and_keeps_the_true_next_observation():
    # wide Gaussian noise: the cart leaves the track several times in 400 steps
    noise = ExplorationConfig(process="gaussian", sigma=1.0, decay=1.0)
    config = _config(steps=400, exploration=noise)
    with jax.enable_x64(True):
        trial = training.init_trial(config, jax.random.key(0))
        episode, reward, _ = jax.jit(lambda t, k: training.rollout(config, t, k))(
            trial, jax.random.key(1)
        )
    state, next_state = np.asarray(episode.state), np.asarray(episode.next_state)
    terminated, rewards = np.asarray(episode.terminated), np.asarray(episode.reward)
    assert terminated.sum() >= 2, "the test needs terminations"
    np.testing.assert_array_equal(np.abs(next_state[terminated, 0]) >= 1.0, True)  # true next
    np.testing.assert_array_equal(rewards[terminated], -10.0)
    after = np.flatnonzero(terminated[:-1]) + 1  # a reset follows each termination
    assert np.all(np.abs(state[after, 0]) <= 0.5) and np.all(state[after, 1] == 0.0)
    chained = np.flatnonzero(~terminated[:-1])
    np.testing.assert_array_equal(state[chained + 1], next_state[chained])
    assert float(reward) == pytest.approx(rewards.mean(), rel=1e-6)
    # each step records how far it explored, |a - π(s)| (one action dimension, and the action
    # box is [-1, 1]): what exploration-ranked retention reads (found by the mutation pass)
    agent = training.setup(config).agent
    greedy = training.policy(agent, config.params, agent.acting(trial.agent), episode.state)
    explored = np.abs(np.asarray(episode.action) - np.asarray(greedy))[:, 0]
    assert explored.min() > 0
    np.testing.assert_allclose(np.asarray(episode.exploration), explored, rtol=1e-5, atol=1e-6)


def test_training_stores_terminations_and_evaluates_on_held_out_resets():
    config = _config(memory="dual", exploration=ExplorationConfig(process="gaussian", sigma=1.0))
    result = run(config, progress=False)
    assert result.task.shape == (2, 3) and np.all(result.task <= 0)
    # the untrained evaluation depends on the networks only, not on the trial's resets
    with jax.enable_x64(True):
        trial = training.init_trial(config, jax.random.key(5))
        actor = training.setup(config).agent.acting(trial.agent)
        first = training.evaluate(config, actor)
        again = training.evaluate(config, actor)
    assert [float(x) for x in first[:2]] == [float(x) for x in again[:2]]
    assert float(first[0]) != float(first[1])  # task and generalization resets differ


def test_the_reference_refuses_a_task_without_a_model(capsys):
    from retain.cli import main

    with pytest.raises(SystemExit) as stop:
        main(["optimal", "--task", "test-track"])
    assert stop.value.code == 2
    assert "task 'test-track' has none (magman and pendulum do)" in capsys.readouterr().err


def test_task_env_runs_an_episodic_task_and_a_model_task():
    from gymnasium.utils.env_checker import check_env

    from retain.envs.env import TaskEnv
    from retain.envs.magman import MagmanParams

    env = TaskEnv(Track(), max_steps=500)
    check_env(env, skip_render_check=True)
    env.reset(seed=0)
    for _ in range(500):  # full thrust one way: the cart leaves the track, a termination
        _, reward, terminated, truncated, _ = env.step(np.ones(1, np.float32))
        if terminated or truncated:
            break
    assert terminated and not truncated and reward == -10.0
    magman = TaskEnv(MagmanParams(), max_steps=20)
    obs, _ = magman.reset(seed=0)
    np.testing.assert_array_equal(obs, np.asarray(MagmanParams().task_start, np.float32))
    with pytest.raises(ValueError, match="needs a ControlTask or an EpisodicTask"):
        TaskEnv(object())


def test_the_model_envs_are_the_task_env_over_their_task():
    from retain.envs.env import TaskEnv
    from retain.envs.magman import MagmanEnv
    from retain.envs.pendulum import PendulumSwingupEnv

    for cls in (MagmanEnv, PendulumSwingupEnv):
        assert issubclass(cls, TaskEnv)
        assert not {"reset", "step", "state"} & set(vars(cls))  # one copy of the episode logic


def test_task_vector_env_autoresets_an_episodic_task_on_the_next_step():
    from retain.envs.env import TaskEnv
    from retain.envs.vector import TaskVectorEnv

    envs = TaskVectorEnv(3, TaskEnv(Track(), max_steps=30))
    obs, _ = envs.reset(seed=0)
    assert obs.shape == (3, 2) and obs.dtype == np.float32
    assert np.all(np.abs(obs[:, 0]) <= 0.5) and np.all(obs[:, 1] == 0.0)
    again, _ = TaskVectorEnv(3, TaskEnv(Track(), max_steps=30)).reset(seed=0)
    np.testing.assert_array_equal(obs, again)
    thrust = np.ones((3, 1), np.float32)
    ended = np.zeros(3, bool)
    for _ in range(30):  # full thrust: every cart leaves the track within 30 steps
        obs, reward, terminated, truncated, _ = envs.step(thrust)
        assert not np.any(truncated)
        np.testing.assert_array_equal(reward[terminated], -10.0)
        ended |= terminated
        if terminated.any():
            break
    assert terminated.any()
    restarted, reward, terminated_next, _, _ = envs.step(thrust)
    # NEXT_STEP: the ended environments restart (reward 0, the action ignored), the others move
    assert np.all(np.abs(restarted[terminated, 0]) <= 0.5)
    np.testing.assert_array_equal(restarted[terminated, 1], 0.0)
    np.testing.assert_array_equal(reward[terminated], 0.0)
    assert not terminated_next[terminated].any()
    before = (envs._obs.copy(), envs._steps.copy())
    with pytest.raises(ValueError, match="outside the action box"):
        envs.step(thrust * 2)
    np.testing.assert_array_equal(envs._obs, before[0])
    np.testing.assert_array_equal(envs._steps, before[1])
    with pytest.raises(ValueError, match="unknown reset option"):
        envs.reset(options={"state": (0.0, 0.0)})  # an episodic task resets from keys only
    mask = np.array([True, False, False])
    held = envs.step(np.zeros((3, 1), np.float32))[0]
    after, _ = envs.reset(options={"reset_mask": mask})
    np.testing.assert_array_equal(after[1:], held[1:])
    assert envs._steps[0] == 0 and after[0, 1] == 0.0


def test_task_vector_env_truncates_an_episodic_task_at_its_length():
    from retain.envs.env import TaskEnv
    from retain.envs.vector import TaskVectorEnv

    envs = TaskVectorEnv(2, TaskEnv(Track(), max_steps=4))
    envs.reset(seed=1)
    for step in range(4):
        _, _, terminated, truncated, _ = envs.step(np.zeros((2, 1), np.float32))
        assert not terminated.any()
        assert truncated.all() == (step == 3)


def test_task_params_hold_the_tasks_own_params_and_round_trip():
    import json

    from retain.engine.programs import program_keys

    config = _config(task_params=Track(dt=0.05), trials=1, episodes=2, eval_every=1, steps=20)
    assert config.params == Track(dt=0.05)
    assert TrainConfig.from_dict(json.loads(json.dumps(config.to_dict()))) == config
    assert TrainConfig().to_dict()["task_params"] is None  # every field is written
    default = dataclasses.replace(config, task_params=None)
    differ = {k for k, v in program_keys(config).items() if v != program_keys(default)[k]}
    assert {"act", "evaluate", "update"} <= differ  # every stage that reads the task
    slow, fast = run(config, progress=False), run(default, progress=False)
    assert not np.array_equal(slow.train_reward, fast.train_reward)  # dt reached the rollout


def test_task_params_are_refused_unless_they_are_the_tasks():
    from retain.envs.magman import MagmanParams

    with pytest.raises(ValueError, match="not params of task='test-track'"):
        _config(task_params=MagmanParams())
    with pytest.raises(ValueError, match="task_params must be a task's params"):
        _config(task_params={"dt": 0.05})
    with pytest.raises(ValueError, match="n_coils and task_params both set the task"):
        TrainConfig(task="magman", task_params=MagmanParams(mass=0.04), n_coils=2)
    assert TrainConfig(task_params=MagmanParams(mass=0.04)).params.mass == 0.04
    with pytest.raises(ValueError, match=r"unknown Track field\(s\): \['mass'\]"):
        TrainConfig.from_dict({"task": "test-track", "task_params": {"mass": 1.0}})
