"""A near-optimal reference controller: dynamic programming + MPC on the true model, for Magman
and for any other two-dimensional :class:`~retain.envs.task.ControlTask` (the pendulum).

The state is two-dimensional, so finite-horizon dynamic programming on a (y, ẏ) grid is cheap:
:func:`dp_values` gives V_t, the best eq. 10 return still to come from every grid point with
``steps - t`` steps left (bilinear interpolation between points, a few current levels per
coil). The grid alone is too coarse to hold the ball at the unstable reference precisely, so the
controller is model-predictive control on the exact dynamics with V beyond its horizon: the
cross-entropy method (CEM) samples ``population`` action sequences of ``horizon`` steps around a
mean plan (at four spreads at once: coarse samples find the basin, fine ones its bottom), keeps
the ``elites`` with the highest reward plus V_{t+horizon} of the state they end in, refits,
``iterations`` times; the first action of the best plan seen is applied and the plan, shifted by
one step, seeds the next search. Without V (CEM alone, horizons 25-60) the planner reached only
-0.27 to -0.8 on the task start, and plain gradient shooting stalls in local optima.

Scores are the task's score per step (Magman: eq. 10 reward) of a 200-step episode, like every
evaluation of the engine, from the task start and each generalization start. For another task
the grid spans its state box's first dimension and ±``GridConfig.v_max`` in the second
(:data:`PENDULUM_MPC` for the pendulum), and "zero current" is the all-zero action. The
reference gives the top of the normalized score ``(score - zero) / (reference - zero)``: 1 =
reference, 0 = no current.

Everything is a function of (params, config, seed): the same seed gives the same figures.
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Callable
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from retain._checks import require_int, require_number
from retain.envs.magman import MagmanParams
from retain.envs.task import ControlTask

Array = jax.Array
F32 = jnp.float32

__all__ = [
    "PENDULUM_MPC",
    "GridConfig",
    "MPCConfig",
    "ReferenceResult",
    "dp_values",
    "mpc_episode",
    "reference",
    "zero_current_scores",
]


@dataclasses.dataclass(frozen=True)
class GridConfig:
    """The (y, ẏ) grid of the dynamic programming (bilinear interpolation between points)."""

    y_points: int = 281
    """Grid points over the rail (281: 0.5 mm apart)."""
    v_points: int = 201
    """Grid points over [-v_max, v_max] (201: 8 mm/s apart)."""
    v_max: float = 0.8
    """Velocity range of the grid [m/s]; faster states are clamped to its edge."""
    levels: int = 5
    """Current levels per coil in the backups (5: 0, 0.15, ..., 0.6 A)."""

    def __post_init__(self) -> None:
        for name in ("y_points", "v_points", "levels"):
            require_int(f"grid {name}", getattr(self, name), 2)
        require_number("grid v_max", self.v_max, 0.0, open_low=True)


@dataclasses.dataclass(frozen=True)
class MPCConfig:
    """The reference controller: dynamic programming on a grid for the values, then
    cross-entropy-method MPC on the exact dynamics with those values beyond its horizon
    (about 1.5 minutes on 2 cores with the defaults)."""

    horizon: int = 10
    """Planning horizon in control steps; the grid's value function covers the rest."""
    population: int = 1000
    """Action sequences sampled per CEM iteration."""
    elites: int = 50
    """Best sequences that refit the sampling distribution."""
    iterations: int = 10
    """CEM iterations per control step; 0: no search, the grid policy's plan is applied (a
    coarser controller that compiles in half the time, for smoke-scale tests)."""
    init_std: float = 0.6
    """Spread (normalized action units) of the first iteration around the shifted plan."""
    steps: int = 200
    """Closed-loop steps per episode (200 = the engine's evaluation episodes)."""
    policy_levels: int = 11
    """Current levels per coil of the grid policy's plan, a candidate of every search."""
    grid: GridConfig = dataclasses.field(default_factory=GridConfig)
    """The dynamic programming grid."""

    def __post_init__(self) -> None:
        for name in ("horizon", "population", "elites", "steps"):
            require_int(f"MPC {name}", getattr(self, name), 1)
        require_int("MPC iterations", self.iterations, 0)
        require_int("MPC policy_levels", self.policy_levels, 2)
        if self.population < 2:
            raise ValueError(f"MPC population must be >= 2, got {self.population}")
        if self.elites > self.population:
            raise ValueError(
                f"MPC elites ({self.elites}) must not exceed population ({self.population})"
            )
        require_number("MPC init_std", self.init_std, 0.0, open_low=True)
        if not isinstance(self.grid, GridConfig):
            raise ValueError("MPC grid must be a GridConfig")


class ReferenceResult(NamedTuple):
    """Mean eq. 10 reward per step: task (), generalization () (mean over the generalization
    starts), per_start (1 + starts,) task first; and the same for zero currents."""

    task: float
    generalization: float
    per_start: tuple[float, ...]
    zero_task: float
    zero_generalization: float
    seconds: float


def _move(params: ControlTask, state: Array, action: Array) -> tuple[Array, Array]:
    """(next state, the task's score of the step) for physical actions."""
    moved, _ = params.transition(state, action)
    return moved, params.score(state, action, moved)


def _plan_return(
    params: ControlTask, state: Array, plan: Array, terminal: Callable[[Array], Array]
) -> Array:
    """The score summed over a plan of normalized actions (H, A) from ``state`` (2,), plus
    ``terminal`` (the dynamic-programming value) of the state it ends in."""

    def step(s: Array, a: Array) -> tuple[Array, Array]:
        return _move(params, s, params.action_box.denormalize(a))

    final, rewards = jax.lax.scan(step, state, plan)
    return jnp.sum(rewards) + terminal(final)


def _cem(
    params: ControlTask,
    config: MPCConfig,
    state: Array,
    mean: Array,
    key: Array,
    terminal: Callable[[Array], Array],
    greedy: Array,
) -> Array:
    """The CEM plan (H, A) from ``state``, searched around ``mean`` (H, A); ``greedy`` (H, A),
    the grid policy's plan, is always one of the candidates."""
    returns = jax.vmap(lambda p: _plan_return(params, state, p, terminal))

    def iteration(carry: tuple[Array, Array, Array, Array], k: Array) -> tuple[tuple, None]:
        mean, std, best_plan, best_return = carry
        noise = jax.random.normal(k, (config.population, *mean.shape), F32)
        # samples at four spreads at once: coarse ones find the basin, fine ones its bottom
        spread = jnp.asarray([1.0, 0.3, 0.1, 0.03], F32)[jnp.arange(config.population) % 4]
        plans = jnp.clip(mean + std * spread[:, None, None] * noise, -1.0, 1.0)
        plans = plans.at[0].set(mean).at[1].set(greedy)
        scores = returns(plans)
        elite = plans[jnp.argsort(-scores)[: config.elites]]
        top = jnp.argmax(scores)
        better = scores[top] > best_return
        best_plan = jnp.where(better, plans[top], best_plan)
        best_return = jnp.where(better, scores[top], best_return)
        return (elite.mean(axis=0), elite.std(axis=0) + 1e-3, best_plan, best_return), None

    start = (mean, jnp.full_like(mean, config.init_std), mean, jnp.asarray(-jnp.inf, F32))
    keys = jax.random.split(key, config.iterations)
    (_, _, best_plan, _), _ = jax.lax.scan(iteration, start, keys)
    return best_plan


def mpc_episode(
    params: ControlTask, config: MPCConfig, values: Array, start: Array, key: Array
) -> Array:
    """Closed-loop MPC from ``start`` (2,) with the grid values ``values`` (steps + 1, ny, nv)
    of :func:`dp_values` beyond the horizon: the score per step, shape (steps,)."""
    ys, vs = _grid(params, config.grid)
    actions = _actions(params, config.policy_levels)
    value = lambda t, s: _lookup(values[jnp.minimum(t, config.steps)], *_corners(ys, vs, s))  # noqa: E731

    def greedy(state: Array, t: Array) -> Array:
        """``horizon`` steps of the grid's one-step-lookahead policy, normalized (H, A)."""

        def step(s: Array, k: Array) -> tuple[Array, Array]:
            moved, scores = _move(params, jnp.broadcast_to(s, (actions.shape[0], 2)), actions)
            best = jnp.argmax(scores + value(t + k + 1, moved))
            return moved[best], params.action_box.normalize(actions[best])

        _, plan = jax.lax.scan(step, state, jnp.arange(config.horizon))
        return plan

    def control(carry: tuple[Array, Array, Array], k: Array) -> tuple[tuple, Array]:
        state, plan, t = carry
        terminal = lambda s: value(t + config.horizon, s)  # noqa: E731
        if config.iterations:
            plan = _cem(params, config, state, plan, k, terminal, greedy(state, t))
        else:
            plan = greedy(state, t)
        state, score = _move(params, state, params.action_box.denormalize(plan[0]))
        shifted = jnp.concatenate([plan[1:], plan[-1:]], axis=0)
        return (state, shifted, t + 1), score

    zero = params.action_box.normalize(jnp.zeros((params.action_box.dim,), F32))
    plan = jnp.broadcast_to(zero, (config.horizon, params.action_box.dim)).astype(F32)
    keys = jax.random.split(key, config.steps)
    start = (jnp.asarray(start, F32), plan, jnp.asarray(0, jnp.int32))
    _, rewards = jax.lax.scan(control, start, keys)
    return rewards


def _starts(params: ControlTask) -> Array:
    return jnp.asarray((params.task_start, *params.generalization_starts), F32)


def zero_current_scores(params: ControlTask, steps: int = 200) -> np.ndarray:
    """The mean score per step with the all-zero action (Magman: every coil off), per start
    (task first): (1 + starts,)."""
    starts = _starts(params)
    off = jnp.zeros((starts.shape[0], params.action_box.dim), F32)

    def step(s: Array, _: None) -> tuple[Array, Array]:
        return _move(params, s, off)

    _, rewards = jax.lax.scan(step, starts, None, length=steps)
    return np.asarray(jnp.mean(rewards, axis=0), np.float64)


#: Reference settings for the pendulum swing-up: the grid spans θ̇ ∈ [-40, 40] rad/s.
PENDULUM_MPC = MPCConfig(grid=GridConfig(v_max=40.0))


def reference(
    params: ControlTask | None = None,
    config: MPCConfig | None = None,
    seed: int = 0,
    quick_compile: bool = False,
) -> ReferenceResult:
    """The reference from the task start and every generalization start (float32 physics, as
    the engine's evaluations), with the zero-action scores beside it. ``params`` defaults to
    Magman's; ``config`` to :class:`MPCConfig` (:data:`PENDULUM_MPC` for the pendulum).

    ``quick_compile``: compile the planner at LLVM's optimization level 1, in about two thirds
    of the time, for cheap settings where compiling is most of the work (smoke-scale tests).
    Its figures may differ from the default compile's in the last digits (float32 rounding);
    for the four smoke-scale simulators of ``open-choices`` they were the same."""
    params = MagmanParams() if params is None else params
    if params.state_box.dim != 2:
        raise ValueError(f"the reference plans on a 2-D state grid; {params.name} has "
                         f"{params.state_box.dim} state dimensions")  # fmt: skip
    if config is None:
        config = MPCConfig() if isinstance(params, MagmanParams) else PENDULUM_MPC
    require_int("seed", seed, 0)
    began = time.perf_counter()
    starts = _starts(params)
    keys = jax.random.split(jax.random.key(seed), starts.shape[0])
    options = {"xla_backend_optimization_level": 1} if quick_compile else None
    values = jax.jit(
        lambda: dp_values(params, config.grid, config.steps), compiler_options=options
    )()
    episodes = jax.jit(
        jax.vmap(lambda s, k: mpc_episode(params, config, values, s, k)),
        compiler_options=options,
    )
    per_start = np.asarray(jnp.mean(episodes(starts, keys), axis=1), np.float64)
    zero = zero_current_scores(params, config.steps)
    return ReferenceResult(
        task=float(per_start[0]),
        generalization=float(per_start[1:].mean()),
        per_start=tuple(float(v) for v in per_start),
        zero_task=float(zero[0]),
        zero_generalization=float(zero[1:].mean()),
        seconds=time.perf_counter() - began,
    )


# ------------------------------------------------------------------ dynamic programming


def _actions(params: ControlTask, levels: int) -> Array:
    """Every combination of ``levels`` values per action dimension over the action box,
    (levels^A, A) physical (Magman: currents [A])."""
    box = params.action_box
    values = [
        jnp.linspace(lo, hi, levels, dtype=F32) for lo, hi in zip(box.low, box.high, strict=True)
    ]
    grids = jnp.meshgrid(*values, indexing="ij")
    return jnp.stack([g.ravel() for g in grids], axis=-1)


def _grid(params: ControlTask, config: GridConfig) -> tuple[Array, Array]:
    box = params.state_box
    ys = jnp.linspace(box.low[0], box.high[0], config.y_points, dtype=F32)
    vs = jnp.linspace(-config.v_max, config.v_max, config.v_points, dtype=F32)
    return ys, vs


def _corners(ys: Array, vs: Array, states: Array) -> tuple[Array, Array, Array, Array]:
    """Bilinear cell (i, j) and weights (wy, wv) of ``states`` (..., 2), clamped to the grid."""
    fy = jnp.clip((states[..., 0] - ys[0]) / (ys[1] - ys[0]), 0.0, ys.shape[0] - 1.0)
    fv = jnp.clip((states[..., 1] - vs[0]) / (vs[1] - vs[0]), 0.0, vs.shape[0] - 1.0)
    i = jnp.clip(jnp.floor(fy).astype(jnp.int32), 0, ys.shape[0] - 2)
    j = jnp.clip(jnp.floor(fv).astype(jnp.int32), 0, vs.shape[0] - 2)
    return i, j, fy - i, fv - j


def _lookup(values: Array, i: Array, j: Array, wy: Array, wv: Array) -> Array:
    """Bilinear interpolation of ``values`` (ny, nv) at the cells/weights of :func:`_corners`."""
    return (
        (1 - wy) * (1 - wv) * values[i, j]
        + wy * (1 - wv) * values[i + 1, j]
        + (1 - wy) * wv * values[i, j + 1]
        + wy * wv * values[i + 1, j + 1]
    )


def dp_values(params: ControlTask, config: GridConfig, steps: int) -> Array:
    """V_t on the grid for t = 0..steps (V_steps = 0): the best score still to come from each
    grid state with ``steps - t`` steps left, over ``levels`` values per action dimension.
    Shape (steps + 1, ny, nv)."""
    ys, vs = _grid(params, config)
    states = jnp.stack(jnp.meshgrid(ys, vs, indexing="ij"), axis=-1)  # (ny, nv, 2)
    actions = _actions(params, config.levels)  # (K, A)
    moved, rewards = jax.vmap(
        lambda a: _move(params, states, jnp.broadcast_to(a, (*states.shape[:2], a.shape[0])))
    )(actions)  # (K, ny, nv, 2), (K, ny, nv)
    corners = _corners(ys, vs, moved)

    def backup(later: Array, _: None) -> tuple[Array, Array]:
        now = jnp.max(rewards + _lookup(later, *corners), axis=0)
        return now, now

    last = jnp.zeros((config.y_points, config.v_points), F32)
    _, earlier = jax.lax.scan(backup, last, None, length=steps)  # V_{T-1}, ..., V_0
    return jnp.concatenate([earlier[::-1], last[None]], axis=0)
