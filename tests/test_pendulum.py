"""Pendulum swing-up physics, reward, Gymnasium conventions, vector env, bad input (SPEC §7)."""

from __future__ import annotations

import dataclasses
import math
from typing import ClassVar

import gymnasium as gym
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import retain
from retain.envs import pendulum
from retain.envs.pendulum import PendulumParams, PendulumSwingupEnv

# ------------------------------------------------------------- independent reference model
# Written from the equation of motion and constants of SPEC §7, sharing no code with retain.

J, MASS, G, L, B, K, R, TS = 1.91e-4, 0.055, 9.81, 0.042, 3e-6, 0.0536, 9.5, 0.02


def reference_rates(theta: float, omega: float, u: float) -> tuple[float, float]:
    return omega, (-MASS * G * L * math.sin(theta) - (B + K * K / R) * omega + K / R * u) / J


def reference_step(theta: float, omega: float, u: float, substeps: int) -> tuple[float, float]:
    h = TS / substeps
    for _ in range(substeps):
        a1, b1 = reference_rates(theta, omega, u)
        a2, b2 = reference_rates(theta + h / 2 * a1, omega + h / 2 * b1, u)
        a3, b3 = reference_rates(theta + h / 2 * a2, omega + h / 2 * b2, u)
        a4, b4 = reference_rates(theta + h * a3, omega + h * b3, u)
        theta += h / 6 * (a1 + 2 * a2 + 2 * a3 + a4)
        omega += h / 6 * (b1 + 2 * b2 + 2 * b3 + b4)
    theta = (theta + math.pi) % (2 * math.pi) - math.pi
    return theta, omega


def reference_reward(theta: float, omega: float, u: float) -> float:
    return -(5 * abs(abs(theta) - math.pi) + 0.1 * abs(omega) + abs(u)) / 100


def bang_bang(seed: int, steps: int = 200, hold: int = 10) -> np.ndarray:
    """Piecewise-constant random voltages in [-3, 3], a new one every ``hold`` steps."""
    rng = np.random.default_rng(seed)
    return np.repeat(rng.uniform(-3, 3, steps // hold + 1), hold)[:steps, None]


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_gym_env_matches_reference_rk4(seed):
    env = PendulumSwingupEnv()
    env.reset()
    theta, omega = 0.0, 0.0
    for u in bang_bang(seed):
        obs, reward, terminated, truncated, _ = env.step(u)
        theta, omega = reference_step(theta, omega, float(u[0]), 2)
        np.testing.assert_allclose(obs, [theta, omega], rtol=0, atol=1e-9)
        assert reward == pytest.approx(reference_reward(theta, omega, float(u[0])), abs=1e-12)
        assert not terminated
    assert truncated


def test_two_substeps_are_close_to_a_fine_integration():
    # One period from several states: RK4 with 2 sub-steps against 200 (converged).
    for theta, omega, u in [(0.0, 0.0, 3.0), (2.0, -5.0, -3.0), (-3.0, 20.0, 1.0)]:
        coarse = reference_step(theta, omega, u, 2)
        fine = reference_step(theta, omega, u, 200)
        got = np.asarray(
            jax.jit(pendulum.step, static_argnums=0)(
                PendulumParams(), jnp.array([theta, omega]), jnp.array([u])
            )
        )
        np.testing.assert_allclose(got, coarse, atol=1e-5)  # float32 (JAX's default)
        np.testing.assert_allclose(coarse, fine, atol=2e-3)


def test_physics_by_hand():
    p = PendulumParams()
    # Hanging at rest with no voltage: no motion at all.
    np.testing.assert_array_equal(pendulum.derivative(p, jnp.zeros(2), jnp.zeros(1)), [0, 0])
    # Horizontal (θ = π/2) at rest: gravity torque -M g l over J.
    rates = pendulum.derivative(p, jnp.array([math.pi / 2, 0.0]), jnp.zeros(1))
    assert float(rates[1]) == pytest.approx(-MASS * G * L / J, rel=1e-5)
    # The motor is too weak to hold it horizontal: (K/R) u_max < M g l.
    assert K / R * 3.0 < MASS * G * L


def test_wrap_and_reward_at_the_goal():
    p = PendulumParams()
    np.testing.assert_allclose(
        pendulum.wrap_angle(jnp.array([math.pi, -math.pi, 3 * math.pi, 0.5])),
        [-math.pi, -math.pi, -math.pi, 0.5],
        atol=1e-6,
    )
    # Upright at rest with no voltage: the best reward, 0; hanging down: -5π/100.
    assert float(pendulum.reward(p, jnp.array([math.pi, 0.0]), jnp.zeros(1))) == 0.0
    assert float(pendulum.reward(p, jnp.zeros(2), jnp.zeros(1))) == pytest.approx(
        -5 * math.pi / 100, rel=1e-6
    )


def test_energy_pumping_swings_up():
    # u = u_max sign(θ̇) pumps energy in: within a 200-step episode the pendulum gets upright,
    # which no constant voltage achieves (the motor is too weak to lift it directly).
    env = PendulumSwingupEnv()
    obs, _ = env.reset()
    best = 0.0
    for _ in range(200):
        obs, *_ = env.step(np.array([3.0 if obs[1] >= 0 else -3.0], np.float32))
        best = max(best, abs(obs[0]))
    assert best > 3.0
    env.reset()
    constant = max(abs(env.step(np.array([3.0], np.float32))[0][0]) for _ in range(200))
    assert constant < math.pi - 1.0  # overshoots its equilibrium (0.84 rad), never upright


def test_check_env_and_registration():
    env = gym.make(retain.envs.PENDULUM_ENV_ID)
    check_env(env.unwrapped, skip_render_check=True)
    obs, _ = env.reset(options={"state": (1.0, -0.5)})
    np.testing.assert_array_equal(obs, [1.0, -0.5])
    for _ in range(199):
        assert not env.step(env.action_space.sample())[3]
    assert env.step(env.action_space.sample())[3]  # 200 steps: truncated
    assert gym.make(retain.envs.PENDULUM_ENV_ID, max_steps=5).unwrapped.max_steps == 5


@pytest.mark.parametrize(
    ("action", "match"),
    [
        (np.array([3.5]), r"\[-3.0, 3.0\] V"),
        (np.array([np.nan]), "finite"),
        (np.array([1.0, 1.0]), "shape"),
        (np.array(["a"]), "real numbers"),
    ],
)
def test_bad_actions_raise_and_change_nothing(action, match):
    env = PendulumSwingupEnv()
    env.reset(options={"state": (0.3, 0.1)})
    with pytest.raises(ValueError, match=match):
        env.step(action)
    np.testing.assert_array_equal(env.state, [0.3, 0.1])


def test_bad_options_and_construction():
    env = PendulumSwingupEnv()
    with pytest.raises(ValueError, match="shape"):
        env.reset(options={"state": (1.0, 2.0, 3.0)})
    with pytest.raises(ValueError, match="finite"):
        env.reset(options={"state": (np.inf, 0.0)})
    with pytest.raises(ValueError, match="unknown reset option"):
        env.reset(options={"start": (0, 0)})
    with pytest.raises(ValueError, match="unknown PendulumSwingupEnv parameter"):
        PendulumSwingupEnv(coils=2)
    with pytest.raises(ValueError, match="inertia"):
        PendulumParams(inertia=0.0)
    with pytest.raises(RuntimeError, match="reset"):
        PendulumSwingupEnv().step(np.zeros(1))


def test_vector_env_equals_single_envs():
    envs = gym.make_vec(retain.envs.PENDULUM_ENV_ID, num_envs=3, max_steps=20)
    assert isinstance(envs, retain.envs.PendulumSwingupVectorEnv)
    starts = np.array([[0.0, 0.0], [1.0, 0.2], [-2.0, -1.0]])
    obs, _ = envs.reset(options={"state": starts})
    singles = [PendulumSwingupEnv(max_steps=20) for _ in range(3)]
    for env, start in zip(singles, starts, strict=True):
        env.reset(options={"state": start})
    voltages = np.stack([bang_bang(s, 20)[:, 0] for s in range(3)], axis=1)[..., None]
    for u in voltages:
        obs, rewards, _, truncated, _ = envs.step(u.astype(np.float32))
        for i, env in enumerate(singles):
            single_obs, single_reward, *_ = env.step(u[i].astype(np.float32))
            np.testing.assert_allclose(obs[i], single_obs, atol=1e-12)
            assert rewards[i] == pytest.approx(single_reward, abs=1e-12)
    assert truncated.all()
    with pytest.raises(ValueError, match="V"):
        envs.step(np.full((3, 1), 4.0))


def test_params_implement_the_control_task_protocol():
    for params in (retain.MagmanParams(), PendulumParams()):
        assert isinstance(params, retain.envs.ControlTask)
        start = jnp.asarray(params.task_start)
        action = jnp.asarray(params.action_box.low)
        next_state, reward = params.transition(start, action)
        assert next_state.shape == start.shape and reward.shape == ()
        assert params.score(start, action, next_state).shape == ()
        assert len(params.generalization_starts) >= 4
    assert len(PendulumParams().generalization_starts) == 24
    assert retain.envs.task_params("pendulum") == PendulumParams()
    with pytest.raises(ValueError, match="unknown task"):
        retain.envs.task_params("cartpole")


def test_a_registered_task_is_a_name_like_the_built_in_ones(monkeypatch):
    from retain.envs import registry

    monkeypatch.setattr(registry, "_TASKS", dict(registry._TASKS))  # leave the registry as it was
    before = retain.envs.task_names()

    @dataclasses.dataclass(frozen=True)
    class SlowPendulum(PendulumParams):
        name: ClassVar[str] = "slow-pendulum"
        dt: float = 0.1

    assert retain.envs.register_task(SlowPendulum) is SlowPendulum
    assert retain.envs.register_task(SlowPendulum) is SlowPendulum  # again: no change
    assert retain.envs.task_params("slow-pendulum") == SlowPendulum()
    assert retain.envs.task_names() == tuple(sorted((*before, "slow-pendulum")))
    assert {"magman", "pendulum", "gymnax/Pendulum-v1"} <= set(before)

    @dataclasses.dataclass(frozen=True)
    class Impostor(PendulumParams):
        name: ClassVar[str] = "magman"

    with pytest.raises(ValueError, match="task name 'magman' is taken by MagmanParams"):
        retain.envs.register_task(Impostor)
    with pytest.raises(ValueError, match="needs a non-empty str `name`"):
        retain.envs.register_task(type("Nameless", (), {}))
    assert retain.envs.task_params("magman") == retain.envs.MagmanParams()


def test_the_reference_swings_up_and_is_reproducible():
    from retain.envs.planner import GridConfig, MPCConfig, reference

    small = MPCConfig(
        horizon=10, population=64, elites=8, iterations=3, steps=100,
        grid=GridConfig(81, 61, v_max=40.0, levels=5),
    )  # fmt: skip
    result = reference(PendulumParams(), small, seed=0)
    # hanging still scores -5π/100 = -0.157 per step; pumping energy with u = 3 sign(θ̇)
    # (test_energy_pumping_swings_up) about -0.15; the planner swings up and holds it upright
    # (-0.038 over these 100 steps; the full reference, 200 steps: -0.019)
    assert result.zero_task == pytest.approx(-5 * math.pi / 100, rel=1e-5)
    assert result.task > -0.06 and result.generalization > -0.06
    assert len(result.per_start) == 25
    tiny = MPCConfig(horizon=4, population=16, elites=4, iterations=2, steps=20,
                     grid=GridConfig(31, 31, v_max=40.0, levels=3))  # fmt: skip
    first, again = (reference(PendulumParams(), tiny, seed=3) for _ in range(2))
    assert first.per_start == again.per_start  # the same seed, the same figures
    from retain import cli

    with pytest.raises(ValueError, match="belong to the Magman task"):
        cli.optimal.optimal(cli.OptimalCommand(task="pendulum", n_coils=2))
