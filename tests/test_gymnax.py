"""The gymnax adapter (retain[gymnax]) against gymnax's own step and Gymnasium's, its
terminations against truncations, and the agents training on it."""

from __future__ import annotations

import re

import gymnasium as gym
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from retain.engine.config import TrainConfig
from retain.engine.driver import run

gymnax = pytest.importorskip("gymnax", reason="the gymnax extra is not installed")
from retain.envs.gymnax_tasks import GYMNAX_TASKS, GymnaxTask  # noqa: E402

#: Per gymnax task: the Gymnasium id, and how its float64 state is set from the adapter's.
GYMNASIUM = {
    "Pendulum-v1": ("Pendulum-v1", lambda s: np.array([s.theta, s.theta_dot], np.float64)),
    "MountainCarContinuous-v0": (
        "MountainCarContinuous-v0",
        lambda s: np.array([s.position, s.velocity], np.float64),
    ),
}


def _random_steps(task: GymnaxTask, n: int, seed: int = 0):
    """n steps of the adapter from a reset under random actions (reset again whenever the
    episode ends), in the engine's x64 mode: states before, actions, and the step's outputs."""
    box = task.action_box
    low, high = np.asarray(box.low, np.float32), np.asarray(box.high, np.float32)

    def body(carry, key):
        state = carry
        k_act, k_step, k_reset = jax.random.split(key, 3)
        action = jax.random.uniform(k_act, low.shape, jnp.float32, low, high)
        out = task.step(k_step, state, action)
        ended = out[3] | out[4]
        fresh, _ = task.reset(k_reset)
        following = jax.tree.map(lambda f, o: jnp.where(ended, f, o), fresh, out[0])
        return following, (state, action, out)

    with jax.enable_x64(True):
        start, _ = task.reset(jax.random.key(seed))
        _, trace = jax.jit(lambda s: jax.lax.scan(body, s, jax.random.split(jax.random.key(1), n)))(
            start
        )
    return trace


@pytest.mark.parametrize("env_id", GYMNAX_TASKS)
def test_the_gymnax_adapter_steps_as_gymnax_and_gymnasium_do(env_id):
    task = GymnaxTask(env_id)
    states, actions, (next_states, obs, rewards, terminated, truncated) = _random_steps(task, 1000)
    env, params = gymnax.make(env_id)
    # gymnax's own step_env (float32, no x64), from the same states
    mine = [*jax.tree.leaves(next_states), obs, rewards]
    theirs = jax.vmap(lambda s, a: env.step_env(jax.random.key(0), s, a, params))(states, actions)
    theirs = [*jax.tree.leaves(theirs[1]), theirs[0], theirs[2]]
    gap_gymnax = max(
        float(np.max(np.abs(np.asarray(m, np.float64) - np.asarray(t, np.float64))))
        for m, t in zip(mine, theirs, strict=True)
    )
    # Gymnasium's float64 step, from the same states
    gym_id, set_state = GYMNASIUM[env_id]
    reference = gym.make(gym_id).unwrapped
    reference.reset(seed=0)
    gap_obs = gap_reward = 0.0
    for i in range(len(rewards)):
        reference.state = set_state(jax.tree.map(lambda x, i=i: np.asarray(x[i]), states))
        want_obs, want_reward, want_terminated, _, _ = reference.step(np.asarray(actions[i]))
        gap_obs = max(gap_obs, float(np.max(np.abs(np.asarray(obs[i]) - want_obs))))
        gap_reward = max(gap_reward, abs(float(rewards[i]) - float(want_reward)))
        assert bool(terminated[i]) == bool(want_terminated)
    print(f"{env_id}: max |diff| vs gymnax {gap_gymnax:.2e}; vs Gymnasium obs {gap_obs:.2e}, "
          f"reward {gap_reward:.2e}")  # fmt: skip
    # the engine's x64 mode rounds a few of gymnax's float32 steps by an ulp (its constants,
    # e.g. π, enter as float64 before the cast): measured 9.5e-7 on values up to 8
    scale = 1 + max(float(np.max(np.abs(np.asarray(t, np.float64)))) for t in theirs)
    assert gap_gymnax <= 2 * np.finfo(np.float32).eps * scale
    assert gap_obs < 1e-5 * (1 + np.max(np.abs(np.asarray(obs))))
    assert gap_reward < 1e-4
    # truncation is gymnax's step limit; termination only MountainCar's goal
    np.testing.assert_array_equal(
        np.asarray(truncated), np.asarray(next_states.time) >= task.max_steps
    )
    assert not np.any(np.asarray(terminated) & np.asarray(truncated))


def test_mountain_car_terminates_at_the_goal_even_on_its_last_step():
    task = GymnaxTask("MountainCarContinuous-v0")
    with jax.enable_x64(True):
        state, _ = task.reset(jax.random.key(0))
        at_goal = state.replace(position=jnp.float32(0.449), velocity=jnp.float32(0.05))
        for time, want_truncated in ((3, False), (task.max_steps - 1, True)):
            out = task.step(jax.random.key(1), at_goal.replace(time=jnp.int32(time)), jnp.ones(1))
            assert bool(out[3]) and bool(out[4]) == want_truncated
            assert float(out[2]) == pytest.approx(100 - 0.1, abs=1e-4)
        stuck = state.replace(time=jnp.int32(task.max_steps - 1))
        out = task.step(jax.random.key(1), stuck, jnp.zeros(1))
        assert not bool(out[3]) and bool(out[4])


def test_td3_trains_on_a_gymnax_task_with_both_memories(capsys):
    """SAC trains on gymnax/Pendulum-v1 in test_learning.py. The progress bar shows the
    evaluations as a return per episode (the task's unit), not the engine's reward per step."""
    config = TrainConfig(
        agent="td3", task="gymnax/Pendulum-v1", memory="dual", trials=2, episodes=2,
        eval_every=1, steps=50,
    )  # fmt: skip
    result = run(config, progress=True)
    assert result.task.shape == (2, 3) and np.all(np.isfinite(result.task))
    assert np.all(result.task < 0)  # Pendulum-v1's reward is a cost
    shown = re.findall(r"task=(-?[0-9.]+)", capsys.readouterr().err)[-1]
    assert float(shown) == pytest.approx(50 * float(result.task[:, -1].mean()), abs=0.06)


@pytest.mark.parametrize("name", ["gymnax/Pendulum-v1", "gymnax/MountainCarContinuous-v0"])
def test_task_env_is_a_gymnasium_env_over_a_gymnax_task(name):
    from gymnasium.utils.env_checker import check_env

    from retain.envs.env import TaskEnv
    from retain.envs.registry import task_params

    env = TaskEnv(task_params(name), max_steps=50)
    check_env(env, skip_render_check=True)
    obs, _ = env.reset(seed=3)
    again, _ = TaskEnv(task_params(name), max_steps=50).reset(seed=3)
    np.testing.assert_array_equal(obs, again)  # seeded resets
    steps, done = 0, False
    while not done:
        obs, _, terminated, truncated, _ = env.step(env.action_space.sample())
        steps, done = steps + 1, terminated or truncated
    assert steps <= 50 and (terminated or steps == 50)
    with pytest.raises(RuntimeError, match="call reset"):  # the episode is over
        env.step(env.action_space.sample())
    env.reset(seed=4)
    with pytest.raises(ValueError, match="outside the action box"):
        env.step(env.action_space.high * 2)


def test_the_episodic_rollout_stores_truncations_as_not_terminated():
    """Pendulum-v1 never terminates and truncates at 200 steps: a 450-step rollout crosses two
    truncations, and no experience may say terminated (a truncated experience bootstraps);
    the next observation stored at a truncation is the true one, not the reset's."""
    from retain.engine import training

    config = TrainConfig(task="gymnax/Pendulum-v1", trials=1, episodes=1, eval_every=1, steps=450)
    trial = training.init_trial(config, jax.random.key(0))
    with jax.enable_x64(True):
        experiences, _, _ = jax.jit(lambda t, k: training.rollout(config, t, k))(
            trial, jax.random.key(1)
        )
    assert not np.asarray(experiences.terminated).any()
    # the two truncations are there: the observation jumps to a reset after steps 200 and 400
    obs, next_obs = np.asarray(experiences.state), np.asarray(experiences.next_state)
    jumps = np.flatnonzero(np.any(np.abs(obs[1:] - next_obs[:-1]) > 1e-6, axis=-1)) + 1
    assert jumps.tolist() == [200, 400]
