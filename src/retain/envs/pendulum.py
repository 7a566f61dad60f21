"""The pendulum swing-up, the second task of de Bruin et al.'s experience-selection study
(JMLR 2018), from the authors' code (docs/protocol.md, "The pendulum swing-up").

A DC motor swings a pendulum from hanging down (θ = 0) to upright (|θ| = π); it is too weak to
lift it in one go (M g l = 0.0227 N m against at most (K/R) u_max = 0.0169 N m), so the policy
has to pump energy in first:

    θ̈ = (-M g l sin θ - (b + K²/R) θ̇ + (K/R) u) / J,    u ∈ [-3, 3] V

As for Magman (:mod:`retain.envs.magman`): pure, dtype-polymorphic JAX functions over a frozen
:class:`PendulumParams` (RK4 with ``substeps`` sub-steps per 0.02 s period, then θ wrapped to
[-π, π)), and :class:`PendulumSwingupEnv`, a float64 Gymnasium environment over them.
Reward on the state reached and the voltage applied: r = -(5 ||θ| - π| + 0.1 |θ̇| + |u|) / 100.
"""

from __future__ import annotations

import dataclasses
import functools
import math
from collections.abc import Callable
from typing import Any, ClassVar

import jax
import jax.numpy as jnp
import numpy as np
from gymnasium import spaces

from retain._checks import require_int, require_number, require_positive
from retain.box import Box
from retain.envs import task
from retain.envs.env import TaskEnv
from retain.envs.rk4 import rk4

Array = jax.Array

__all__ = [
    "PENDULUM_GENERALIZATION_STARTS",
    "PENDULUM_TASK_START",
    "PendulumParams",
    "PendulumSwingupEnv",
    "check_voltages",
    "derivative",
    "integrate",
    "reward",
    "start_states",
    "step",
    "transition",
    "wrap_angle",
]

#: Start state (θ [rad], θ̇ [rad/s]): hanging down, at rest.
PENDULUM_TASK_START: tuple[float, float] = (0.0, 0.0)
#: Generalization starts: θ ∈ {-1.75, -1.25, ..., 1.75} × θ̇ ∈ {-0.2, 0, 0.2} (24 states).
PENDULUM_GENERALIZATION_STARTS: tuple[tuple[float, float], ...] = tuple(
    (-1.75 + 0.5 * i, velocity) for i in range(8) for velocity in (-0.2, 0.0, 0.2)
)


@dataclasses.dataclass(frozen=True)
class PendulumParams:
    """Physical and task constants of the pendulum swing-up (the authors' code). Frozen and
    hashable, so it can be a static argument of ``jax.jit`` or closed over."""

    inertia: float = 1.91e-4
    """Moment of inertia J [kg m²]."""
    mass: float = 0.055
    """Pendulum mass M [kg]."""
    gravity: float = 9.81
    """g [m/s²]."""
    length: float = 0.042
    """Distance l of the centre of mass from the axis [m]."""
    damping: float = 3e-6
    """Viscous friction b [N m s/rad]."""
    torque_constant: float = 0.0536
    """Motor torque constant K [N m/A]."""
    resistance: float = 9.5
    """Motor resistance R [Ω]."""
    u_max: float = 3.0
    """Largest voltage magnitude [V]; voltages lie in [-u_max, u_max]."""
    dt: float = 0.02
    """Control period Ts [s]."""
    substeps: int = 2
    """RK4 sub-steps per control period."""
    v_max: float = 30.0
    """Velocity bound used only for normalization ([-v_max, v_max] maps to [-1, 1]) [rad/s]."""
    angle_weight: float = 5.0
    """Reward weight on ||θ| - π| [1/rad]."""
    velocity_weight: float = 0.1
    """Reward weight on |θ̇| [s/rad]."""
    action_weight: float = 1.0
    """Reward weight on |u| [1/V]."""
    reward_scale: float = 0.01
    """Factor on the reward: r = -reward_scale (angle + velocity + action terms)."""

    name: ClassVar[str] = "pendulum"

    def __post_init__(self) -> None:
        for name in ("inertia", "mass", "length", "resistance", "u_max", "dt", "v_max"):
            require_positive(name, getattr(self, name))
        require_positive("reward_scale", self.reward_scale)
        require_int("substeps", self.substeps, 1)
        for name in ("gravity", "damping", "torque_constant"):
            require_number(name, getattr(self, name))
        for name in ("angle_weight", "velocity_weight", "action_weight"):
            require_number(name, getattr(self, name), 0.0)

    @property
    def state_box(self) -> Box:
        """The normalization box: θ in [-π, π], θ̇ in [-v_max, v_max]."""
        return Box((-math.pi, -self.v_max), (math.pi, self.v_max))

    @property
    def action_box(self) -> Box:
        """The voltage box: [-u_max, u_max], one dimension."""
        return Box((-self.u_max,), (self.u_max,))

    @property
    def task_start(self) -> tuple[float, float]:
        """Where training episodes and the task evaluation start: hanging down, at rest."""
        return PENDULUM_TASK_START

    @property
    def generalization_starts(self) -> tuple[tuple[float, float], ...]:
        """The generalization evaluation's start states."""
        return PENDULUM_GENERALIZATION_STARTS

    def transition(self, state: Array, action: Array) -> tuple[Array, Array]:
        """:func:`transition` of these params."""
        return transition(self, state, action)

    def score(self, state: Array, action: Array, next_state: Array) -> Array:
        """The evaluation measure of a step: the reward. Shapes (..., 2), (..., 1), (..., 2)."""
        return reward(self, next_state, action)

    def check_action(self, action: Any, shape: tuple[int, ...]) -> np.ndarray:
        """:func:`check_voltages` of these params."""
        return check_voltages(self, action, shape)

    def start_states(self, value: Any, what: str, batch: int | None = None) -> np.ndarray:
        """:func:`start_states` of these params."""
        return start_states(value, what, batch)


# --------------------------------------------------------------------------- pure dynamics


def derivative(params: PendulumParams, state: Array, action: Array) -> Array:
    """Time derivative (θ̇, θ̈) under a constant voltage.

    Args:
        state: (θ, θ̇), shape (..., 2).
        action: voltage [V], shape (..., 1).
    Returns:
        shape (..., 2).
    """
    p = params
    state = jnp.asarray(state)
    u = jnp.asarray(action, dtype=state.dtype)[..., 0]
    angle, velocity = state[..., 0], state[..., 1]
    electrical = p.torque_constant**2 / p.resistance
    torque = (
        -p.mass * p.gravity * p.length * jnp.sin(angle)
        - (p.damping + electrical) * velocity
        + (p.torque_constant / p.resistance) * u
    )
    return jnp.stack([velocity, torque / p.inertia], axis=-1)


def integrate(params: PendulumParams, state: Array, action: Array) -> Array:
    """One control period of classical RK4 with ``params.substeps`` sub-steps, θ not wrapped.
    Shapes (..., 2), (..., 1) -> (..., 2)."""
    f = functools.partial(derivative, params, action=action)
    return rk4(f, state, params.dt, params.substeps)


def wrap_angle(angle: Array) -> Array:
    """θ mapped to [-π, π). Shape preserved."""
    angle = jnp.asarray(angle)
    return jnp.mod(angle + jnp.pi, 2.0 * jnp.pi) - jnp.pi


def step(params: PendulumParams, state: Array, action: Array) -> Array:
    """Next state after one control period (RK4, then θ wrapped). Shapes (..., 2), (..., 1)."""
    moved = integrate(params, state, action)
    return jnp.stack([wrap_angle(moved[..., 0]), moved[..., 1]], axis=-1)


def reward(params: PendulumParams, next_state: Array, action: Array) -> Array:
    """-reward_scale (5 ||θ| - π| + 0.1 |θ̇| + |u|) on the state reached and the voltage applied.
    Shapes (..., 2), (..., 1) -> (...)."""
    next_state = jnp.asarray(next_state)
    u = jnp.asarray(action, dtype=next_state.dtype)[..., 0]
    angle, velocity = next_state[..., 0], next_state[..., 1]
    cost = (
        params.angle_weight * jnp.abs(jnp.abs(angle) - jnp.pi)
        + params.velocity_weight * jnp.abs(velocity)
        + params.action_weight * jnp.abs(u)
    )
    return -params.reward_scale * cost


def transition(params: PendulumParams, state: Array, action: Array) -> tuple[Array, Array]:
    """(next_state, reward). Shapes (..., 2), (..., 1) -> (..., 2), (...)."""
    next_state = step(params, state, action)
    return next_state, reward(params, next_state, action)


def simulator(params: PendulumParams) -> Callable[[Array, Array], tuple[Array, Array]]:
    """:func:`transition` bound to ``params``: ``(state, action) -> (next_state, reward)``, the
    same object for equal params (:func:`retain.envs.task.simulator`)."""
    return task.simulator(params)


# ----------------------------------------------------------------------- Gymnasium env


def check_voltages(params: PendulumParams, action: Any, shape: tuple[int, ...]) -> np.ndarray:
    """``action`` as float64 voltages of ``shape`` (last axis 1), or ValueError naming the
    problem: real, finite, within [-u_max, u_max] V (widened from float32)."""
    array = np.asarray(action)
    if array.dtype == object or array.dtype.kind not in "iuf":
        raise ValueError(f"action must be real numbers (a voltage in V), got dtype {array.dtype}")
    array = array.astype(np.float64)
    if array.shape != shape:
        raise ValueError(f"action must have shape {shape} (one voltage), got shape {array.shape}")
    if not np.all(np.isfinite(array)):
        raise ValueError(f"action must be finite, got {array.tolist()}")
    high = float(np.float32(params.u_max))
    if np.any(np.abs(array) > high):
        raise ValueError(
            f"action voltage must lie in [-{params.u_max}, {params.u_max}] V, got {array.tolist()}"
        )
    return array


def start_states(value: Any, what: str, batch: int | None = None) -> np.ndarray:
    """Start state(s) (θ, θ̇) as float64, or ValueError: real and finite; θ is wrapped to
    [-π, π). Shapes: (2,); with ``batch``, also (batch, 2)."""
    try:
        raw = np.asarray(value)
        if raw.dtype.kind not in "biuf":
            raise TypeError(f"dtype {raw.dtype}")
        states = raw.astype(np.float64)
    except (TypeError, ValueError) as error:
        raise ValueError(
            f"{what} must be a pair of real numbers (theta, theta_dot), got {value!r}"
        ) from error
    shapes = [(2,)] if batch is None else [(2,), (batch, 2)]
    if states.shape not in shapes:
        expected = " or ".join(f"{shape}" for shape in shapes)
        raise ValueError(
            f"{what} must have shape {expected} (theta, theta_dot), got {states.shape}"
        )
    if not np.all(np.isfinite(states)):
        raise ValueError(f"{what} must be finite, got {states.tolist()}")
    angle = states[..., 0]
    outside = (angle < -np.pi) | (angle >= np.pi)  # wrap only those: others stay bit-exact
    states[..., 0] = np.where(outside, np.mod(angle + np.pi, 2 * np.pi) - np.pi, angle)
    return states


class PendulumSwingupEnv(TaskEnv):
    """Gymnasium environment of the pendulum swing-up (float64 physics): the generic
    :class:`~retain.envs.env.TaskEnv` over :class:`PendulumParams`.

    Observation: ``np.array([theta, theta_dot])`` in rad and rad/s, θ in [-π, π) (0 = hanging
    down). Action: motor voltage, ``Box(-3, 3, (1,))``. Reward: see the module. ``terminated``
    is always False; ``truncated`` becomes True after ``max_steps`` steps.

    ``reset(options={"state": (theta, theta_dot)})`` starts from a given state, otherwise from
    (0, 0). Bad actions and options raise ``ValueError``; they are never clipped silently.

    Args:
        substeps: RK4 sub-steps per control period.
        max_steps: episode length before truncation (200 steps = 4 s), or None for no limit.
        **physics: any other :class:`PendulumParams` field.
    """

    metadata: ClassVar[dict[str, Any]] = {"render_modes": [], "render_fps": 50}

    def __init__(self, substeps: int = 2, max_steps: int | None = 200, **physics: float) -> None:
        unknown = set(physics) - {f.name for f in dataclasses.fields(PendulumParams)}
        if unknown:
            raise ValueError(f"unknown PendulumSwingupEnv parameter(s): {sorted(unknown)}")
        super().__init__(PendulumParams(substeps=substeps, **physics), max_steps)
        self.observation_space = spaces.Box(
            low=np.array([-np.pi, -np.inf]), high=np.array([np.pi, np.inf]), dtype=np.float64
        )
        u_max = self.task.u_max
        self.action_space = spaces.Box(low=-u_max, high=u_max, shape=(1,), dtype=np.float32)
