"""The magnetic manipulator ("Magman") of de Bruin et al. (IROS 2016).

Every constant and its source: docs/protocol.md, "The task".

A steel ball rolls on a rail above ``n_coils`` electromagnets; the learner sets the coil currents.

    ÿ = -(b/m) ẏ + (1/m) Σ_i g(y, i) u_i,    g(y, i) = -c1 (y - 0.025 i) / ((y - 0.025 i)² + c2)³

Two layers, following Gymnasium's own split:

* pure, dtype-polymorphic JAX functions (:func:`derivative`, :func:`step`, :func:`reward`,
  :func:`transition`) over a frozen :class:`MagmanParams`. They broadcast over any leading batch
  axes, work under ``jit``/``vmap``/``grad``, and compute in the dtype of the state they are given
  (float32 by default in JAX; float64 inside ``jax.enable_x64(True)``);
* :class:`MagmanEnv`, a Gymnasium environment over those functions, which always computes in
  float64 and returns float64 observations.

Precision: the Gymnasium environment computes in float64 and matches an independent float64
RK4 to rounding (~1e-12 m over 200 steps). The pure functions compute in the dtype they are
given. float32 is exact to rounding per step (<= 1e-8 m, 2e-7 m/s) but the dynamics amplify
small differences exponentially when the ball passes the coils, so over a 200-step episode of
random currents a float32 trajectory can drift from the float64 one by anything from 1e-7 m to
centimetres, depending on the sequence; the same sensitivity makes 2 and 10 sub-steps differ by
up to ~1 cm. A float32 simulator is an equally valid sample of the same physics for learning,
but not a bit-for-bit replica of the float64 one.

Integration is classical RK4 with ``substeps`` sub-steps per control period. The default of 2
reproduces the authors' simulator but is not converged (one-step error up to ~3e-6 m, versus
~4e-9 m with ``substeps=10``).
"""

from __future__ import annotations

import dataclasses
import functools
from collections.abc import Callable, Mapping
from typing import Any, ClassVar

import gymnasium as gym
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
    "GENERALIZATION_STARTS",
    "TASK_START",
    "MagmanEnv",
    "MagmanParams",
    "apply_rail_stops",
    "check_currents",
    "coil_forces",
    "denormalize_action",
    "derivative",
    "integrate",
    "normalize_action",
    "normalize_state",
    "off_rail",
    "performance",
    "reward",
    "simulator",
    "start_states",
    "step",
    "transition",
]

#: Training / task start state (y [m], ẏ [m/s]).
TASK_START: tuple[float, float] = (0.0, 0.0)
#: Generalization start states (after the authors' code; docs/protocol.md, "The task").
GENERALIZATION_STARTS: tuple[tuple[float, float], ...] = (
    (0.07, 0.0),
    (0.035, -0.1),
    (0.035, 0.1),
    (0.0, 0.3),
)


@dataclasses.dataclass(frozen=True)
class MagmanParams:
    """Physical and task constants of the magnetic manipulator (paper Table I; docs/protocol.md,
    "The task").

    Frozen and hashable, so it can be a static argument of ``jax.jit`` or closed over.
    """

    n_coils: int = 3
    """Number of coils (1..4); coil i (1-based) sits at ``coil_origin + coil_spacing (i - 1)``."""
    substeps: int = 2
    """RK4 sub-steps per control period. 2 matches the paper's simulator; 10 is ~converged."""
    mass: float = 3.200e-2
    """Ball mass m [kg]."""
    damping: float = 1.613e-2
    """Viscous friction b [N s/m]."""
    c1: float = 5.520e-10
    """Empirical magnetic force parameter c1 [N m^5 / A]."""
    c2: float = 1.750e-4
    """Empirical magnetic force parameter c2 [m^2]."""
    coil_spacing: float = 0.025
    """Distance between coils [m]."""
    coil_origin: float = 0.025
    """Position of coil 1 [m]: 0.025 puts coil i at 0.025 i (paper eq. 9); the authors' code
    puts coil 1 at 0.0, under the start position (protocol: open choices)."""
    dt: float = 0.02
    """Sampling (control) period Ts [s]."""
    y_min: float = -0.035
    """Left rail end stop [m]."""
    y_max: float = 0.105
    """Right rail end stop [m]."""
    u_max: float = 0.6
    """Maximum coil current [A]; currents lie in [0, u_max]."""
    y_ref: float = 0.035
    """Reference position y_r of the reward [m]."""
    position_weight: float = 100.0
    """Reward weight on |y - y_ref| [1/m]."""
    velocity_weight: float = 5.0
    """Reward weight on |ẏ| [s/m]."""
    v_max: float = 0.4
    """Velocity bound used only for normalization ([-v_max, v_max] maps to [-1, 1]) [m/s]."""
    rail_bounce: float = 0.0
    """Speed [m/s] a ball that hit a rail end leaves it with, pointing inward: 0 stops it (paper
    text); the authors' code uses 0.001."""
    rail_penalty: float = 0.0
    """Extra cost, in eq. 10 units, of a step that hits a rail end: 0 (paper text); the
    authors' code charges 1 in its reward scale, i.e. 10 in eq. 10 units."""
    reward_scale: float = 1.0
    """Factor on the learner's reward: 1 is eq. 10; the authors' code uses 0.1 (eq. 10 / 10).
    Performance (:func:`performance`) is always measured in eq. 10 units."""

    def __post_init__(self) -> None:
        require_int("n_coils", self.n_coils, 1, 4)
        require_int("substeps", self.substeps, 1)
        for name in ("mass", "c2", "dt", "u_max", "v_max", "coil_spacing"):
            require_positive(name, getattr(self, name))
        require_positive("reward_scale", self.reward_scale)
        require_number("rail_bounce", self.rail_bounce, 0.0)
        require_number("rail_penalty", self.rail_penalty, 0.0)
        for name in ("damping", "c1", "y_ref", "position_weight", "velocity_weight", "y_min"):
            require_number(name, getattr(self, name))
        require_number("y_max", self.y_max)
        require_number("coil_origin", self.coil_origin)
        if not self.y_min < self.y_max:
            raise ValueError(f"need y_min < y_max, got y_min={self.y_min}, y_max={self.y_max}")

    @property
    def coil_positions(self) -> tuple[float, ...]:
        """Coil positions [m], shape (n_coils,)."""
        return tuple(self.coil_origin + self.coil_spacing * i for i in range(self.n_coils))

    @property
    def state_box(self) -> Box:
        """The state box used for normalization: y in [y_min, y_max], ẏ in [-v_max, v_max]."""
        return Box((self.y_min, -self.v_max), (self.y_max, self.v_max))

    @property
    def action_box(self) -> Box:
        """The currents box: [0, u_max] per coil, n_coils dimensions."""
        return Box((0.0,) * self.n_coils, (self.u_max,) * self.n_coils)

    @property
    def state_low(self) -> tuple[float, float]:
        """Lower corner of :attr:`state_box`: (y_min, -v_max)."""
        return self.state_box.low

    @property
    def state_high(self) -> tuple[float, float]:
        """Upper corner of :attr:`state_box`: (y_max, v_max)."""
        return self.state_box.high

    @property
    def action_low(self) -> tuple[float, ...]:
        """Lowest current per coil [A], shape (n_coils,)."""
        return self.action_box.low

    @property
    def action_high(self) -> tuple[float, ...]:
        """Highest current per coil [A], shape (n_coils,)."""
        return self.action_box.high

    # The control-task interface (retain.envs.task.ControlTask) the engine trains on.
    name: ClassVar[str] = "magman"

    @property
    def task_start(self) -> tuple[float, float]:
        """Where training episodes and the task evaluation start: :data:`TASK_START`."""
        return TASK_START

    @property
    def generalization_starts(self) -> tuple[tuple[float, float], ...]:
        """The generalization evaluation's starts: :data:`GENERALIZATION_STARTS`."""
        return GENERALIZATION_STARTS

    def transition(self, state: Array, action: Array) -> tuple[Array, Array]:
        """:func:`transition` of these params: (next_state, the learner's reward)."""
        return transition(self, state, action)

    def score(self, state: Array, action: Array, next_state: Array) -> Array:
        """The evaluation measure of a step: eq. 10 on the state reached (:func:`performance`),
        whatever the learner's reward. Shapes (..., 2), (..., n_coils), (..., 2) -> (...)."""
        return performance(self, next_state)

    def check_action(self, action: Any, shape: tuple[int, ...]) -> np.ndarray:
        """:func:`check_currents` of these params."""
        return check_currents(self, action, shape)

    def start_states(self, value: Any, what: str, batch: int | None = None) -> np.ndarray:
        """:func:`start_states` of these params."""
        return start_states(self, value, what, batch)

    #: The constants a compiled program may take as inputs instead of building them in (the
    #: open choices that change neither box: docs/protocol.md), so configurations that differ
    #: only in them share one program. Each has the dtype its constant takes where it is used,
    #: so a program computes with it what it computes with the constant: coil_origin float64
    #: (:attr:`coil_positions` adds in Python floats, then the forces round to the state's
    #: dtype), the others float32, the engine's.
    INPUTS: ClassVar[dict[str, type]] = {
        "coil_origin": np.float64,
        "rail_bounce": np.float32,
        "rail_penalty": np.float32,
        "reward_scale": np.float32,
    }

    def inputs(self) -> dict[str, np.ndarray]:
        """The :attr:`INPUTS` of these params, as numpy scalars of their dtypes."""
        return {name: dtype(getattr(self, name)) for name, dtype in self.INPUTS.items()}

    def with_inputs(self, values: Mapping[str, Any]) -> MagmanParams:
        """These params with some :attr:`INPUTS` set to ``values`` (e.g. a compiled program's
        tracers). The copy is neither checked nor hashable: it is for the pure functions
        inside a program, whose values were checked where they came from (:meth:`inputs`)."""
        unknown = sorted(set(values) - set(self.INPUTS))
        if unknown:
            raise ValueError(f"MagmanParams inputs are {sorted(self.INPUTS)}, got {unknown}")
        view = object.__new__(MagmanParams)
        for f in dataclasses.fields(self):
            object.__setattr__(view, f.name, values.get(f.name, getattr(self, f.name)))
        return view


# --------------------------------------------------------------------------- pure dynamics


def coil_forces(params: MagmanParams, y: Array) -> Array:
    """Magnetic force per unit current g(y, i) of every coil.

    Args:
        y: ball positions [m], shape (...,).
    Returns:
        shape (..., n_coils).
    """
    y = jnp.asarray(y)
    coils = jnp.asarray(params.coil_positions, dtype=y.dtype)
    offset = y[..., None] - coils
    return -params.c1 * offset / (offset**2 + params.c2) ** 3


def derivative(params: MagmanParams, state: Array, action: Array) -> Array:
    """Time derivative (ẏ, ÿ) of the state under constant currents.

    Args:
        state: (y, ẏ), shape (..., 2).
        action: coil currents [A], shape (..., n_coils).
    Returns:
        shape (..., 2).
    """
    state = jnp.asarray(state)
    action = jnp.asarray(action, dtype=state.dtype)
    y, velocity = state[..., 0], state[..., 1]
    force = jnp.sum(coil_forces(params, y) * action, axis=-1)
    acceleration = (force - params.damping * velocity) / params.mass
    return jnp.stack([velocity, acceleration], axis=-1)


def integrate(params: MagmanParams, state: Array, action: Array) -> Array:
    """One control period of classical RK4 with ``params.substeps`` sub-steps, no rail stops.

    Args:
        state: shape (..., 2). action: shape (..., n_coils), held constant over the period.
    Returns:
        shape (..., 2).
    """
    f = functools.partial(derivative, params, action=action)
    return rk4(f, state, params.dt, params.substeps)


def off_rail(params: MagmanParams, state: Array) -> Array:
    """Whether each state lies beyond a rail end (before the stops apply). (..., 2) -> (...)."""
    y = jnp.asarray(state)[..., 0]
    return (y < params.y_min) | (y > params.y_max)


def apply_rail_stops(params: MagmanParams, state: Array) -> Array:
    """Clip y to the rail; a ball that left it stops at the end (ẏ = 0), or leaves it inward at
    ``rail_bounce`` m/s. Shape (..., 2)."""
    state = jnp.asarray(state)
    y, velocity = state[..., 0], state[..., 1]
    bounce = jnp.where(y < params.y_min, params.rail_bounce, -params.rail_bounce)
    velocity = jnp.where(off_rail(params, state), bounce.astype(velocity.dtype), velocity)
    y = jnp.clip(y, params.y_min, params.y_max)
    return jnp.stack([y, velocity], axis=-1)


def step(params: MagmanParams, state: Array, action: Array) -> Array:
    """Next state after one control period (RK4, then rail stops).

    Args:
        state: shape (..., 2). action: shape (..., n_coils), currents in [0, u_max] [A].
    Returns:
        shape (..., 2).
    """
    return apply_rail_stops(params, integrate(params, state, action))


def performance(params: MagmanParams, state: Array) -> Array:
    """Eq. 10 on the given (next) state, -(100 |y - y_r| + 5 |ẏ|): the measure every evaluation
    reports, whatever the learner's reward. Shape (..., 2) -> (...)."""
    state = jnp.asarray(state)
    return -(
        params.position_weight * jnp.abs(state[..., 0] - params.y_ref)
        + params.velocity_weight * jnp.abs(state[..., 1])
    )


def reward(params: MagmanParams, state: Array, hit_rail: Array | bool = False) -> Array:
    """The learner's reward on the given (next) state: ``reward_scale`` × (eq. 10 -
    ``rail_penalty`` if the step hit a rail end); the defaults give eq. 10.
    Shapes (..., 2), (...) -> (...)."""
    penalty = params.rail_penalty * jnp.asarray(hit_rail, dtype=jnp.result_type(state))
    return params.reward_scale * (performance(params, state) - penalty)


def transition(params: MagmanParams, state: Array, action: Array) -> tuple[Array, Array]:
    """(next_state, reward): the step and the learner's reward on the state it reaches.

    Args:
        state: shape (..., 2). action: shape (..., n_coils).
    Returns:
        next_state of shape (..., 2), reward of shape (...).
    """
    moved = integrate(params, state, action)
    next_state = apply_rail_stops(params, moved)
    return next_state, reward(params, next_state, off_rail(params, moved))


def simulator(params: MagmanParams) -> Callable[[Array, Array], tuple[Array, Array]]:
    """:func:`transition` bound to ``params``: ``(state, action) -> (next_state, reward)``, the
    same object for equal params (:func:`retain.envs.task.simulator`)."""
    return task.simulator(params)


def normalize_state(params: MagmanParams, state: Array) -> Array:
    """Map (y, ẏ) from the normalization box to [-1, 1]. Shape (..., 2)."""
    return params.state_box.normalize(jnp.asarray(state))


def normalize_action(params: MagmanParams, action: Array) -> Array:
    """Map currents from [0, u_max] to [-1, 1]. Shape (..., n_coils)."""
    return params.action_box.normalize(jnp.asarray(action))


def denormalize_action(params: MagmanParams, action: Array) -> Array:
    """Map normalized actions from [-1, 1] to currents in [0, u_max]. Shape (..., n_coils)."""
    return params.action_box.denormalize(jnp.asarray(action))


# ----------------------------------------------------------------------- Gymnasium env


def check_currents(params: MagmanParams, action: Any, shape: tuple[int, ...]) -> np.ndarray:
    """``action`` as float64 currents of ``shape`` (last axis n_coils), or ValueError.

    The valid currents are those the action space holds: [0, u_max] A, widened from float32.
    """
    array = np.asarray(action)
    if array.dtype == object or not (
        np.issubdtype(array.dtype, np.floating) or np.issubdtype(array.dtype, np.integer)
    ):
        raise ValueError(f"action must be real numbers (currents in A), got dtype {array.dtype}")
    array = array.astype(np.float64)
    if array.shape != shape:
        raise ValueError(
            f"action must have shape {shape} (one current per coil), got shape {array.shape}"
        )
    if not np.all(np.isfinite(array)):
        raise ValueError(f"action must be finite, got {array.tolist()}")
    high = float(np.float32(params.u_max))
    if np.any(array < 0.0) or np.any(array > high):
        raise ValueError(f"action currents must lie in [0, {params.u_max}] A, got {array.tolist()}")
    return array


def start_states(
    params: MagmanParams, value: Any, what: str, batch: int | None = None
) -> np.ndarray:
    """Start state(s) (y, ẏ) as float64, or ValueError: real, finite, positions on the rail.

    Shapes: (2,); with ``batch``, also (batch, 2). The shape is returned as given.
    """
    try:
        raw = np.asarray(value)
        if raw.dtype.kind not in "biuf":  # complex, strings, objects, dates: not a state
            raise TypeError(f"dtype {raw.dtype}")
        states = raw.astype(np.float64)
    except (TypeError, ValueError) as error:
        raise ValueError(
            f"{what} must be a pair of real numbers (y, ydot), got {value!r}"
        ) from error
    shapes = [(2,)] if batch is None else [(2,), (batch, 2)]
    if states.shape not in shapes:
        expected = " or ".join(f"{shape}" for shape in shapes)
        raise ValueError(f"{what} must have shape {expected} (y, ydot), got shape {states.shape}")
    if not np.all(np.isfinite(states)):
        raise ValueError(f"{what} must be finite, got {states.tolist()}")
    y = states[..., 0]
    off = (y < params.y_min) | (y > params.y_max)
    if np.any(off):
        raise ValueError(
            f"{what} position(s) {np.atleast_1d(y[off]).tolist()} m are off the rail "
            f"[{params.y_min}, {params.y_max}]"
        )
    return states


class MagmanEnv(TaskEnv):
    """Gymnasium environment of the magnetic manipulator (float64 physics): the generic
    :class:`~retain.envs.env.TaskEnv` over :class:`MagmanParams`, with a drawing.

    Observation: ``np.array([y, ydot])`` in m and m/s (float64). Action: coil currents in A,
    ``Box(0, u_max, (n_coils,))``. Reward: eq. 10 on the state reached. ``terminated`` is always
    False; ``truncated`` becomes True after ``max_steps`` steps (the env owns its time limit).

    ``reset(options={"state": (y, ydot)})`` starts from a given state, otherwise from (0, 0).
    Bad actions (wrong shape, NaN/inf, outside the box) and bad options raise ``ValueError``; they
    are never clipped silently.

    Args:
        n_coils: number of coils, 1..4.
        substeps: RK4 sub-steps per control period.
        max_steps: episode length before truncation (200 steps = 4 s), or None for no limit.
        render_mode: None or "rgb_array".
        **physics: any other :class:`MagmanParams` field (``mass=``, ``damping=``, ...).
    """

    metadata: ClassVar[dict[str, Any]] = {"render_modes": ["rgb_array"], "render_fps": 50}

    def __init__(
        self,
        n_coils: int = 3,
        substeps: int = 2,
        max_steps: int | None = 200,
        render_mode: str | None = None,
        **physics: float,
    ) -> None:
        unknown = set(physics) - {f.name for f in dataclasses.fields(MagmanParams)}
        if unknown:
            raise ValueError(f"unknown MagmanEnv parameter(s): {sorted(unknown)}")
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(
                f"render_mode must be one of {self.metadata['render_modes']} or None, "
                f"got {render_mode!r}"
            )
        super().__init__(MagmanParams(n_coils=n_coils, substeps=substeps, **physics), max_steps)
        self.render_mode = render_mode
        p = self.task
        self.observation_space = spaces.Box(
            low=np.array([p.y_min, -np.inf]),
            high=np.array([p.y_max, np.inf]),
            dtype=np.float64,
        )
        self.action_space = spaces.Box(low=0.0, high=p.u_max, shape=(n_coils,), dtype=np.float32)

    def render(self) -> np.ndarray | None:
        """An RGB frame (H, W, 3) uint8: rail, coils shaded by current, ball, reference."""
        if self.render_mode is None:
            gym.logger.warn("MagmanEnv.render() called without render_mode; returning None")
            return None
        return _draw(self.task, self.state if self._state is not None else None, self.last_action)


def _draw(params: MagmanParams, state: np.ndarray | None, action: np.ndarray) -> np.ndarray:
    """Draw the setup seen from the side, 120 x 480 pixels."""
    height, width = 120, 480
    frame = np.full((height, width, 3), 255, dtype=np.uint8)

    def column(y: float) -> int:
        return round((y - params.y_min) / (params.y_max - params.y_min) * (width - 1))

    rail_row = 70
    frame[rail_row : rail_row + 3, :] = (90, 90, 90)
    ref = column(params.y_ref)
    frame[10:rail_row, max(ref - 1, 0) : ref + 1] = (40, 160, 40)
    for position, current in zip(params.coil_positions, action, strict=True):
        c = column(position)
        shade = int(220 - 200 * float(current) / params.u_max)
        frame[rail_row + 8 : height - 10, max(c - 12, 0) : c + 12] = (shade, shade, 255)
    if state is not None:
        rows, cols = np.mgrid[0:height, 0:width]
        center = column(float(state[0]))
        ball = (rows - (rail_row - 9)) ** 2 + (cols - center) ** 2 <= 9**2
        frame[ball] = (200, 30, 30)
    return frame
