"""The vector env and the functional interface against the single Gymnasium env."""

from __future__ import annotations

import gymnasium as gym
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import retain  # noqa: F401  (registers the env)
from retain.envs import ENV_ID, FunctionalMagman, MagmanEnv, MagmanParams, MagmanVectorEnv

STARTS = np.array([[0.0, 0.0], [0.07, 0.0], [0.035, -0.1], [0.0, 0.3]])


def test_make_vec_builds_the_jax_vector_env():
    envs = gym.make_vec(ENV_ID, num_envs=3)
    assert isinstance(envs.unwrapped, MagmanVectorEnv)
    assert envs.observation_space.shape == (3, 2)
    assert envs.action_space.shape == (3, 3)
    obs, info = envs.reset(seed=0)
    assert obs.shape == (3, 2) and obs.dtype == np.float64 and info == {}


def test_vector_env_equals_single_envs_with_next_step_autoreset():
    n, max_steps, steps = len(STARTS), 50, 130
    rng = np.random.default_rng(0)
    currents = rng.uniform(0.0, 0.6, size=(steps, n, 3))
    vec = MagmanVectorEnv(num_envs=n, max_steps=max_steps)
    singles = [MagmanEnv(max_steps=max_steps) for _ in range(n)]
    obs, _ = vec.reset(options={"state": STARTS})
    single_obs = [
        env.reset(options={"state": s})[0] for env, s in zip(singles, STARTS, strict=True)
    ]
    np.testing.assert_array_equal(obs, np.stack(single_obs))
    ended = np.zeros(n, bool)
    resets = 0
    for t in range(steps):
        obs, rewards, terminated, truncated, _ = vec.step(currents[t])
        for i, env in enumerate(singles):
            if ended[i]:  # NEXT_STEP: this step restarts env i at its start state
                expected, _ = env.reset(options={"state": STARTS[i]})
                assert rewards[i] == 0.0 and not truncated[i]
                resets += 1
            else:
                expected, reward, _, trunc, _ = env.step(currents[t, i])
                assert rewards[i] == pytest.approx(reward, abs=1e-12)
                assert truncated[i] == trunc
            np.testing.assert_allclose(obs[i], expected, rtol=0, atol=1e-12)
        assert not terminated.any()
        ended = terminated | truncated
    assert resets == 2 * n  # two episode ends of 50 steps each within 130 steps


def test_reset_mask_resets_only_masked_envs():
    vec = MagmanVectorEnv(num_envs=2)
    vec.reset()
    moved, *_ = vec.step(np.full((2, 3), 0.4))
    obs, _ = vec.reset(options={"reset_mask": np.array([True, False])})
    np.testing.assert_array_equal(obs[0], [0.0, 0.0])
    np.testing.assert_array_equal(obs[1], moved[1])


@pytest.mark.parametrize(
    ("action", "message"),
    [
        (np.full((2, 3), np.nan), "finite"),
        (np.full((2, 3), 0.7), r"\[0, 0.6\]"),
        (np.full((3,), 0.1), "shape"),
        (np.full((2, 3), "a"), "real numbers"),
    ],
)
def test_bad_actions_are_refused_and_change_nothing(action, message):
    vec = MagmanVectorEnv(num_envs=2)
    vec.reset()
    with pytest.raises(ValueError, match=message):
        vec.step(action)
    obs, *_ = vec.step(np.full((2, 3), 0.2))
    fresh = MagmanVectorEnv(num_envs=2)
    fresh.reset()
    np.testing.assert_array_equal(obs, fresh.step(np.full((2, 3), 0.2))[0])


@pytest.mark.parametrize(
    ("options", "message"),
    [
        ({"state": np.zeros((3, 2))}, "shape"),
        ({"state": [1.0, 0.0]}, "off the rail"),
        ({"state": [np.inf, 0.0]}, "finite"),
        ({"state": np.array([0.01 + 1j, 0.0])}, "real numbers"),
        ({"state": np.array([[0.01 + 1j, 0.0]] * 2)}, "real numbers"),
        ({"reset_mask": [1, 0]}, "reset_mask"),
        ({"speed": 1}, "unknown reset option"),
    ],
)
def test_bad_reset_options_are_refused(options, message):
    vec = MagmanVectorEnv(num_envs=2)
    vec.reset()
    with pytest.raises(ValueError, match=message):
        vec.reset(options=options)


def test_step_before_reset_and_bad_sizes():
    with pytest.raises(RuntimeError, match="reset"):
        MagmanVectorEnv(num_envs=2).step(np.zeros((2, 3)))
    with pytest.raises(ValueError, match="num_envs"):
        MagmanVectorEnv(num_envs=0)
    with pytest.raises(ValueError, match="max_steps"):
        FunctionalMagman(max_steps=0)


def test_functional_interface_jits_vmaps_and_scans():
    env = FunctionalMagman(MagmanParams(), max_steps=200)
    rng = np.random.default_rng(1)
    currents = rng.uniform(0.0, 0.6, size=(40, len(STARTS), 3))

    @jax.jit
    def episode(starts, actions):
        _, state = env.reset(None, starts)

        def body(state, action):
            obs, state, reward, _, _ = env.step(None, state, action)
            return state, (obs, reward)

        return jax.lax.scan(body, state, actions)

    with jax.enable_x64(True):
        final, (obs, rewards) = episode(jnp.asarray(STARTS), jnp.asarray(currents))
        vmapped = jax.vmap(lambda s, a: episode(s, a)[1][0], in_axes=(0, 1), out_axes=1)(
            jnp.asarray(STARTS), jnp.asarray(currents)
        )
    vec = MagmanVectorEnv(num_envs=len(STARTS))
    vec.reset(options={"state": STARTS})
    for t in range(40):
        expected, reward, *_ = vec.step(currents[t])
        np.testing.assert_allclose(np.asarray(obs[t]), expected, atol=1e-12, rtol=0)
        np.testing.assert_allclose(np.asarray(rewards[t]), reward, atol=1e-12, rtol=0)
    np.testing.assert_allclose(np.asarray(vmapped), np.asarray(obs), atol=1e-12, rtol=0)
    assert int(final.steps[0]) == 40
