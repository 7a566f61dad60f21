"""The Brax adapter (retain[brax]) against Brax's own step, its terminations, its Gymnasium env,
and an agent learning on it."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from retain.engine.config import TrainConfig, paper_learner
from retain.engine.driver import run
from retain.engine.exploration import ExplorationConfig

pytest.importorskip("brax", reason="the brax extra is not installed")
from retain.envs.brax_tasks import BRAX_TASKS, OBSERVATION_BOXES, BraxTask

#: Largest difference between the adapter (in the engine's x64 mode, inside one scan) and
#: Brax's own jitted step from the same states, over 1,000 random steps; measured maxima are in
#: docs/protocol.md ("Brax tasks"), these are about ten times them.
TOLERANCE = {"inverted_pendulum": 2e-6, "inverted_double_pendulum": 5e-5, "reacher": 5e-5}


def _random_steps(task: BraxTask, n: int):
    """n steps of the adapter from a reset under uniform random actions (reset again whenever
    the task terminates), in x64 mode as the engine runs it: states before, actions, outputs."""
    size = task.action_box.dim

    def body(state, key):
        k_act, k_step, k_reset = jax.random.split(key, 3)
        action = jax.random.uniform(k_act, (size,), jnp.float32, -1.0, 1.0)
        out = task.step(k_step, state, action)
        fresh, _ = task.reset(k_reset)
        following = jax.tree.map(lambda f, o: jnp.where(out[3], f, o), fresh, out[0])
        return following, (state, action, out)

    with jax.enable_x64(True):
        start, _ = task.reset(jax.random.key(0))
        keys = jax.random.split(jax.random.key(1), n)
        _, trace = jax.jit(lambda s: jax.lax.scan(body, s, keys))(start)
    return trace


@pytest.mark.parametrize("name", BRAX_TASKS)
def test_the_brax_adapter_steps_as_brax_does(name):
    task = BraxTask(name)
    states, actions, (_, obs, rewards, terminated, truncated) = _random_steps(task, 1000)
    # Brax's own step (its default float32 mode), from the same states and actions
    theirs = jax.jit(jax.vmap(task.env.step))(states, actions)
    obs_error = float(jnp.max(jnp.abs(obs - theirs.obs)))
    reward_error = float(jnp.max(jnp.abs(rewards - theirs.reward)))
    print(
        f"{name}: max |obs| difference {obs_error:.2g}, max |reward| difference {reward_error:.2g}"
    )
    assert obs_error <= TOLERANCE[name] and reward_error <= TOLERANCE[name]
    np.testing.assert_array_equal(np.asarray(terminated), np.asarray(theirs.done) > 0.5)
    assert not np.any(truncated)  # the bare tasks have no step limit: the engine cuts episodes
    assert obs.dtype == jnp.float32 and rewards.dtype == jnp.float32
    if name != "reacher":  # random actions drop the pendulums: terminations happen and reset
        assert 0 < int(terminated.sum()) < 1000
    low, high = (np.asarray(b) for b in OBSERVATION_BOXES[name])
    assert obs.shape[1] == task.state_box.dim == low.size
    inside = np.mean((np.asarray(obs) >= low) & (np.asarray(obs) <= high))
    assert inside > 0.99  # the declared box holds what random actions visit


def test_brax_tasks_are_registered_and_refuse_what_they_do_not_support():
    from retain.envs.registry import task_names, task_params
    from retain.envs.task import EpisodicTask, has_model

    assert {f"brax/{name}" for name in BRAX_TASKS} <= set(task_names())
    task = task_params("brax/reacher")
    assert isinstance(task, EpisodicTask) and not has_model(task)
    assert task.action_box.dim == 2 and task.state_box.dim == 11
    with pytest.raises(ValueError, match="brax task 'ant' is not supported"):
        BraxTask("ant")
    with pytest.raises(ValueError, match="brax backend must be one of"):
        BraxTask("reacher", backend="warp")


def test_task_env_is_a_gymnasium_env_over_a_brax_task():
    from gymnasium.utils.env_checker import check_env

    from retain.envs.env import TaskEnv

    env = TaskEnv(BraxTask("inverted_pendulum"), max_steps=100)
    check_env(env, skip_render_check=True)
    env.reset(seed=0)
    steps, done = 0, False
    while not done:  # full push one way: the pole falls, a termination
        _, reward, terminated, truncated, _ = env.step(np.ones(1, np.float32))
        steps, done = steps + 1, terminated or truncated
    assert terminated and steps < 100 and reward == 1.0


def test_td3_learns_to_balance_brax_inverted_pendulum():
    """The learning check: TD3 keeps the pole up longer than its untrained policy (reward 1
    per step while up: the evaluation is the fraction of the episode survived). Measured over
    seeds 0-3 at these settings (the 2016 paper's learner, OU noise), 2 trials each: on an
    AVX2 EPYC, untrained 0.64-0.69 and trained 1.0 in every trial (a gain of 0.31-0.36); on an
    AVX-512 EPYC, 7 of the 8 trials trained to 0.98-1.0, and seed 0's second trial to 0.77 (a
    gain of 0.12). So the check is on the trials' mean gain (smallest over those seeds and
    CPUs: 0.21, seed 0 on AVX-512); the margin is under three quarters of it. (Longer runs
    are no safer: at 80 episodes the FIFO of 20 episodes forgets, and most trials fall back.)"""
    config = TrainConfig(
        agent="td3", task="brax/inverted_pendulum", trials=2, episodes=40, eval_every=20,
        steps=100, exploration=ExplorationConfig(), **paper_learner("td3"),
    )  # fmt: skip
    result = run(config, progress=False)
    untrained, trained = result.task[:, 0], result.task[:, -1]
    print(f"fraction of the episode up: untrained {untrained}, trained {trained}")
    assert np.mean(trained - untrained) > 0.15
