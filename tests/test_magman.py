"""Magman physics, rail stops, reward, Gymnasium conventions, bad input (protocol: "The task")."""

from __future__ import annotations

import gymnasium as gym
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import retain
from retain.envs import magman
from retain.envs.magman import MagmanEnv, MagmanParams

# ------------------------------------------------------------- independent reference model
# Written from the paper's equations (8)-(10) and Table I, sharing no code with retain.

M, B, C1, C2, TS = 3.2e-2, 1.613e-2, 5.52e-10, 1.75e-4, 0.02
Y_LOW, Y_HIGH = -0.035, 0.105


def reference_rates(y: float, v: float, u: np.ndarray) -> tuple[float, float]:
    force = 0.0
    for i, current in enumerate(u, start=1):
        d = y - 0.025 * i
        force += -C1 * d / (d * d + C2) ** 3 * current
    return v, -(B / M) * v + force / M


def reference_step(y: float, v: float, u: np.ndarray, substeps: int) -> tuple[float, float]:
    h = TS / substeps
    for _ in range(substeps):
        a1, b1 = reference_rates(y, v, u)
        a2, b2 = reference_rates(y + h / 2 * a1, v + h / 2 * b1, u)
        a3, b3 = reference_rates(y + h / 2 * a2, v + h / 2 * b2, u)
        a4, b4 = reference_rates(y + h * a3, v + h * b3, u)
        y += h / 6 * (a1 + 2 * a2 + 2 * a3 + a4)
        v += h / 6 * (b1 + 2 * b2 + 2 * b3 + b4)
    if y < Y_LOW or y > Y_HIGH:
        y, v = min(max(y, Y_LOW), Y_HIGH), 0.0
    return y, v


def reference_rollout(currents: np.ndarray, substeps: int, start=(0.0, 0.0)) -> np.ndarray:
    y, v = start
    states = []
    for u in currents:
        y, v = reference_step(y, v, u, substeps)
        states.append((y, v))
    return np.array(states)


def random_currents(seed: int, steps: int = 200, n_coils: int = 3, hold: int = 5) -> np.ndarray:
    """Piecewise-constant random currents: a new random current vector every ``hold`` steps."""
    rng = np.random.default_rng(seed)
    levels = rng.uniform(0.0, 0.6, size=(steps // hold + 1, n_coils))
    return np.repeat(levels, hold, axis=0)[:steps]


def env_rollout(env: MagmanEnv, currents: np.ndarray, start=(0.0, 0.0)) -> np.ndarray:
    env.reset(options={"state": start})
    return np.array([env.step(u)[0] for u in currents])


def jax_rollout(params: MagmanParams, currents: np.ndarray, dtype) -> np.ndarray:
    def body(state, u):
        next_state = magman.step(params, state, u)
        return next_state, next_state

    _, states = jax.lax.scan(body, jnp.zeros(2, dtype), jnp.asarray(currents, dtype))
    return np.asarray(states, dtype=np.float64)


SEEDS = range(8)


# --------------------------------------------------------------------------------- physics


@pytest.mark.parametrize("seed", SEEDS)
def test_gym_env_matches_reference_rk4(seed):
    currents = random_currents(seed)
    expected = reference_rollout(currents, substeps=2)
    got = env_rollout(MagmanEnv(), currents)
    # The env computes in float64 like the reference: agreement is to rounding.
    np.testing.assert_allclose(got[:, 0], expected[:, 0], rtol=0, atol=1e-9)
    np.testing.assert_allclose(got[:, 1], expected[:, 1], rtol=0, atol=1e-7)


@pytest.mark.parametrize("seed", SEEDS)
def test_pure_float64_rollout_matches_reference_rk4(seed):
    currents = random_currents(seed)
    expected = reference_rollout(currents, substeps=2)
    with jax.enable_x64(True):
        got = jax_rollout(MagmanParams(), currents, jnp.float64)
    np.testing.assert_allclose(got, expected, rtol=0, atol=1e-7)


def random_states_and_currents(count: int, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    states = np.stack([rng.uniform(Y_LOW, Y_HIGH, count), rng.uniform(-0.4, 0.4, count)], -1)
    return states, rng.uniform(0.0, 0.6, (count, 3))


def test_float32_single_step_error_is_rounding_only():
    """float32 is exact to rounding per step. Over many steps near the coils that rounding is
    amplified exponentially (see retain.envs.magman), which is why the env uses float64."""
    states, currents = random_states_and_currents(2000)
    expected = np.array([reference_step(*s, u, 2) for s, u in zip(states, currents, strict=True)])
    got = np.asarray(
        magman.step(MagmanParams(), jnp.asarray(states, jnp.float32), jnp.asarray(currents))
    )
    error = np.abs(got - expected).max(axis=0)
    assert error[0] < 1e-7 and error[1] < 2e-6


def test_integrator_choice_is_visible():
    """2 and 10 sub-steps differ by far more than the 200-step tolerance (1e-4 m), so the
    rollout tests above would catch a different integration scheme."""
    worst = 0.0
    for seed in SEEDS:
        currents = random_currents(seed)
        fine = reference_rollout(currents, substeps=10)
        coarse = env_rollout(MagmanEnv(substeps=2), currents)
        worst = max(worst, np.max(np.abs(fine[:, 0] - coarse[:, 0])))
    assert worst > 1e-3


def test_ten_substeps_local_error_is_near_converged():
    states, currents = random_states_and_currents(300, seed=1)
    env2, env10 = MagmanEnv(substeps=2), MagmanEnv(substeps=10)
    worst2 = worst10 = 0.0
    for s, u in zip(states, currents, strict=True):
        converged = np.array(reference_step(*s, u, 400))
        for env in (env2, env10):
            env.reset(options={"state": s})
        err2 = abs(env2.step(u)[0][0] - converged[0])
        err10 = abs(env10.step(u)[0][0] - converged[0])
        worst2, worst10 = max(worst2, err2), max(worst10, err10)
    assert worst10 < 1e-8 < 1e-6 < worst2


@pytest.mark.parametrize("n_coils", [1, 2, 3, 4])
def test_n_coils(n_coils):
    currents = random_currents(3, steps=50, n_coils=n_coils)
    expected = reference_rollout(currents, substeps=2)
    env = MagmanEnv(n_coils=n_coils)
    assert env.action_space.shape == (n_coils,)
    np.testing.assert_allclose(env_rollout(env, currents), expected, atol=1e-7)


def test_derivative_by_hand():
    params = MagmanParams()
    y, v = 0.01, 0.2
    u = np.array([0.1, 0.5, 0.3])
    ydot, yddot = magman.derivative(params, jnp.array([y, v]), jnp.asarray(u))
    assert ydot == pytest.approx(v, rel=1e-6)
    assert yddot == pytest.approx(reference_rates(y, v, u)[1], rel=1e-5)


def test_pure_functions_batch_vmap_and_grad():
    params = MagmanParams()
    states = jnp.stack([jnp.linspace(-0.03, 0.1, 7), jnp.linspace(-0.3, 0.3, 7)], axis=-1)
    actions = jnp.full((7, 3), 0.3)
    batched = magman.step(params, states, actions)
    mapped = jax.vmap(lambda s, a: magman.step(params, s, a))(states, actions)
    jitted = jax.jit(magman.step, static_argnums=0)(params, states, actions)
    assert batched.shape == (7, 2)
    np.testing.assert_allclose(batched, mapped, rtol=1e-6, atol=1e-7)
    np.testing.assert_allclose(batched, jitted, rtol=1e-6, atol=1e-7)

    # d(position after one step)/d(currents) from rest at 0: coils 1..3 sit to the right and
    # attract the ball, the nearest one most.
    def one_step_position(u):
        return magman.step(params, jnp.zeros(2), u)[0]

    gradient = jax.grad(one_step_position)(jnp.full(3, 0.3))
    assert gradient.shape == (3,)
    assert np.all(np.isfinite(gradient))
    assert gradient[0] > gradient[1] > gradient[2] > 0


def test_pure_functions_follow_input_dtype():
    params = MagmanParams()
    assert magman.step(params, jnp.zeros(2, jnp.float32), jnp.ones(3)).dtype == jnp.float32
    with jax.enable_x64(True):
        out = magman.step(params, jnp.zeros(2, jnp.float64), jnp.ones(3))
        assert out.dtype == jnp.float64


# ------------------------------------------------------------------------------ rail stops


@pytest.mark.parametrize(
    ("start", "coil", "end"),
    [((0.09, 0.0), 3, Y_HIGH), ((-0.02, -0.4), None, Y_LOW), ((0.1, 0.6), None, Y_HIGH)],
)
def test_rail_end_stops(start, coil, end):
    env = MagmanEnv(n_coils=4)
    env.reset(options={"state": start})
    u = np.zeros(4)
    if coil is not None:
        u[coil] = 0.6  # coil 4 at 0.1 m pulls the ball to the right end
    hit = False
    for _ in range(100):
        (y, v), *_ = env.step(u)
        assert Y_LOW <= y <= Y_HIGH
        if y == end:
            assert v == 0.0
            hit = True
    assert hit


def test_rail_stop_pure_function():
    params = MagmanParams()
    clipped = magman.apply_rail_stops(params, jnp.array([[0.2, 1.0], [-0.1, -1.0], [0.0, 0.5]]))
    np.testing.assert_allclose(clipped, [[0.105, 0.0], [-0.035, 0.0], [0.0, 0.5]], atol=1e-7)


# ----------------------------------------------------------------------------------- reward


def test_reward_on_next_state():
    env = MagmanEnv()
    env.reset(options={"state": (0.035, 0.0)})
    obs, reward, terminated, truncated, info = env.step(np.zeros(3))
    expected = -(100 * abs(obs[0] - 0.035) + 5 * abs(obs[1]))
    assert reward == pytest.approx(expected, abs=1e-12)
    assert terminated is False and truncated is False and info == {}


def test_zero_currents_from_rest_give_minus_3_5():
    env = MagmanEnv()
    env.reset()
    rewards = [env.step(np.zeros(3))[1] for _ in range(200)]
    np.testing.assert_allclose(rewards, -3.5)


# ------------------------------------------------------------------- Gymnasium conventions


def test_check_env_and_registration():
    check_env(MagmanEnv())
    env = gym.make(retain.ENV_ID)
    assert env.spec.max_episode_steps is None  # the env owns its time limit
    obs, _info = env.reset(seed=1)
    assert obs.dtype == np.float64 and obs.shape == (2,)
    np.testing.assert_array_equal(obs, [0.0, 0.0])
    steps = 0
    while True:
        obs, _reward, terminated, truncated, _ = env.step(env.action_space.sample())
        steps += 1
        assert terminated is False
        if truncated:
            break
    assert steps == 200
    with pytest.raises(RuntimeError, match="reset"):
        env.unwrapped.step(np.zeros(3))
    assert gym.make(retain.ENV_ID, max_steps=5).unwrapped.max_steps == 5


def test_reset_from_given_state_and_determinism():
    env = MagmanEnv()
    obs, _ = env.reset(seed=3, options={"state": (0.07, -0.1)})
    np.testing.assert_array_equal(obs, [0.07, -0.1])
    currents = random_currents(11, steps=30)
    first = env_rollout(env, currents, start=(0.07, -0.1))
    second = env_rollout(MagmanEnv(), currents, start=(0.07, -0.1))
    np.testing.assert_array_equal(first, second)


def test_render_rgb_array():
    env = MagmanEnv(render_mode="rgb_array")
    env.reset()
    env.step(np.full(3, 0.6))
    frame = env.render()
    assert frame.shape == (120, 480, 3) and frame.dtype == np.uint8
    assert (frame == (200, 30, 30)).all(axis=-1).any()  # the ball is drawn


def test_bounds_of_action_space_are_accepted():
    env = MagmanEnv()
    env.reset()
    for action in (env.action_space.high, env.action_space.low, [0.6, 0.0, 0.3]):
        # the box's own limits, then python floats exactly at the limit: a normal step each
        obs, reward, terminated, truncated, _ = env.step(action)
        assert env.observation_space.contains(obs), action
        assert np.isfinite(reward) and not terminated and not truncated, action


# -------------------------------------------------------------------------------- bad input


@pytest.mark.parametrize(
    ("action", "match"),
    [
        (np.array([0.1, 0.2]), "shape"),
        (np.zeros((1, 3)), "shape"),
        (0.3, "shape"),
        (np.array([0.1, np.nan, 0.2]), "finite"),
        (np.array([0.1, np.inf, 0.2]), "finite"),
        (np.array([0.1, 0.7, 0.2]), r"\[0, 0.6\]"),
        (np.array([-0.01, 0.1, 0.2]), r"\[0, 0.6\]"),
        (np.array(["a", "b", "c"]), "dtype"),
        ([None, 0.1, 0.2], "dtype"),
        (np.array([1 + 1j, 0, 0]), "dtype"),
    ],
)
def test_bad_actions_raise_and_change_nothing(action, match):
    env = MagmanEnv()
    env.reset(options={"state": (0.01, 0.1)})
    before = env.state
    with pytest.raises(ValueError, match=match):
        env.step(action)
    np.testing.assert_array_equal(env.state, before)
    env.step(np.zeros(3))  # the env still works and the step count was not used up


@pytest.mark.parametrize(
    ("options", "match"),
    [
        ({"state": (0.2, 0.0)}, "off the rail"),
        ({"state": (np.nan, 0.0)}, "finite"),
        ({"state": (0.0, np.inf)}, "finite"),
        ({"state": (0.0,)}, "shape"),
        ({"state": "abc"}, "pair of real numbers"),
        ({"start": (0.0, 0.0)}, "unknown reset option"),
        ("state", "mapping"),
    ],
)
def test_bad_reset_options(options, match):
    env = MagmanEnv()
    env.reset(options={"state": (0.01, 0.1)})
    with pytest.raises(ValueError, match=match):
        env.reset(options=options)
    np.testing.assert_array_equal(env.state, [0.01, 0.1])


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"n_coils": 0}, "n_coils"),
        ({"n_coils": 5}, "n_coils"),
        ({"n_coils": 2.0}, "n_coils"),
        ({"substeps": 0}, "substeps"),
        ({"max_steps": 0}, "max_steps"),
        ({"mass": -1.0}, "mass"),
        ({"dt": float("nan")}, "dt"),
        ({"y_min": 0.2}, "y_min < y_max"),
        ({"spring": 1.0}, "unknown MagmanEnv parameter"),
        ({"render_mode": "human"}, "render_mode"),
    ],
)
def test_bad_construction(kwargs, match):
    with pytest.raises(ValueError, match=match):
        MagmanEnv(**kwargs)


def test_step_before_reset():
    with pytest.raises(RuntimeError, match="reset"):
        MagmanEnv().step(np.zeros(3))


def test_unbounded_observation_wrapper_changes_only_the_declared_space():
    base = gym.make("Pendulum-v1")
    env = retain.envs.UnboundedObservation(gym.make("Pendulum-v1"))
    assert env.observation_space.shape == base.observation_space.shape
    assert env.observation_space.dtype == base.observation_space.dtype
    assert np.all(np.isinf(env.observation_space.low)) and np.all(
        np.isinf(env.observation_space.high)
    )
    np.testing.assert_array_equal(env.reset(seed=3)[0], base.reset(seed=3)[0])
    np.testing.assert_array_equal(env.step([0.5])[0], base.step([0.5])[0])
    with pytest.raises(ValueError, match="Box observation space"):
        retain.envs.UnboundedObservation(gym.make("FrozenLake-v1"))
