"""A near-optimal reference controller for Magman: model-predictive control on the true model.

The cross-entropy method (CEM) plans ``horizon`` steps ahead on the pure JAX dynamics: it samples
``population`` action sequences around a mean plan (at four spreads at once, so that coarse
samples find the basin and fine ones hold the ball at the unstable reference), keeps the
``elites`` with the highest eq. 10 reward over the horizon plus a terminal term, refits the mean
and spread, ``iterations`` times; then the first action of the best plan seen is applied and the
plan, shifted by one step, seeds the next search (receding horizon). Plain gradient shooting
stalls in local optima on this task; CEM does not need gradients.

Scores are mean eq. 10 reward per step of a 200-step episode, like every evaluation of the
engine, from the task start and each generalization start. The reference gives the top of the
normalized score ``(score - zero) / (reference - zero)``: 1 = reference, 0 = no current.

Everything is a function of (params, config, seed): the same seed gives the same figures.
"""

from __future__ import annotations

import dataclasses
import time
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from retain._checks import require_int, require_number
from retain.envs import magman
from retain.envs.magman import GENERALIZATION_STARTS, TASK_START, MagmanParams

Array = jax.Array
F32 = jnp.float32

__all__ = ["MPCConfig", "ReferenceResult", "mpc_episode", "reference", "zero_current_scores"]


@dataclasses.dataclass(frozen=True)
class MPCConfig:
    """Cross-entropy-method MPC settings (the defaults take about a minute on 2 cores)."""

    horizon: int = 25
    """Planning horizon in control steps (25 = 0.5 s; longer horizons plan worse here)."""
    population: int = 1000
    """Action sequences sampled per CEM iteration."""
    elites: int = 50
    """Best sequences that refit the sampling distribution."""
    iterations: int = 10
    """CEM iterations per control step."""
    init_std: float = 0.6
    """Spread (normalized action units) of the first iteration around the shifted plan."""
    steps: int = 200
    """Closed-loop steps per episode (200 = the engine's evaluation episodes)."""
    terminal_weight: float = 50.0
    """Weight of the plan's last state in its return (see :func:`_plan_return`)."""

    def __post_init__(self) -> None:
        for name in ("horizon", "population", "elites", "iterations", "steps"):
            require_int(f"MPC {name}", getattr(self, name), 1)
        if self.elites > self.population:
            raise ValueError(
                f"MPC elites ({self.elites}) must not exceed population ({self.population})"
            )
        require_number("MPC init_std", self.init_std, 0.0, open_low=True)
        require_number("MPC terminal_weight", self.terminal_weight, 0.0)


class ReferenceResult(NamedTuple):
    """Mean eq. 10 reward per step: task (), generalization () (mean over the generalization
    starts), per_start (1 + starts,) task first; and the same for zero currents."""

    task: float
    generalization: float
    per_start: tuple[float, ...]
    zero_task: float
    zero_generalization: float
    seconds: float


def _plan_return(params: MagmanParams, state: Array, plan: Array, terminal: float) -> Array:
    """Eq. 10 reward summed over a plan of normalized actions (H, A) from ``state`` (2,), plus
    ``terminal`` times the reward of the last state (a cheap stand-in for the value beyond the
    horizon: plans must end near the reference and slow, not falling away from it)."""

    def step(s: Array, a: Array) -> tuple[Array, Array]:
        s, _ = magman.transition(params, s, magman.denormalize_action(params, a))
        return s, magman.performance(params, s)

    final, rewards = jax.lax.scan(step, state, plan)
    return jnp.sum(rewards) + terminal * magman.performance(params, final)


def _cem(params: MagmanParams, config: MPCConfig, state: Array, mean: Array, key: Array) -> Array:
    """The CEM plan (H, A) from ``state``, searched around ``mean`` (H, A)."""
    returns = jax.vmap(lambda p: _plan_return(params, state, p, config.terminal_weight))

    def iteration(carry: tuple[Array, Array, Array, Array], k: Array) -> tuple[tuple, None]:
        mean, std, best_plan, best_return = carry
        noise = jax.random.normal(k, (config.population, *mean.shape), F32)
        # samples at four spreads at once: coarse ones find the basin, fine ones its bottom
        spread = jnp.asarray([1.0, 0.3, 0.1, 0.03], F32)[jnp.arange(config.population) % 4]
        plans = jnp.clip(mean + std * spread[:, None, None] * noise, -1.0, 1.0).at[0].set(mean)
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


def mpc_episode(params: MagmanParams, config: MPCConfig, start: Array, key: Array) -> Array:
    """Closed-loop MPC from ``start`` (2,): eq. 10 rewards per step, shape (steps,)."""
    n_coils = params.n_coils

    def control(carry: tuple[Array, Array], k: Array) -> tuple[tuple[Array, Array], Array]:
        state, plan = carry
        plan = _cem(params, config, state, plan, k)
        state, _ = magman.transition(params, state, magman.denormalize_action(params, plan[0]))
        shifted = jnp.concatenate([plan[1:], plan[-1:]], axis=0)
        return (state, shifted), magman.performance(params, state)

    plan = jnp.full((config.horizon, n_coils), -1.0, F32)  # zero current
    keys = jax.random.split(key, config.steps)
    _, rewards = jax.lax.scan(control, (jnp.asarray(start, F32), plan), keys)
    return rewards


def zero_current_scores(params: MagmanParams, steps: int = 200) -> np.ndarray:
    """Mean eq. 10 reward per step with all coils off, per start (task first): (1 + starts,)."""
    starts = jnp.asarray((TASK_START, *GENERALIZATION_STARTS), F32)
    off = jnp.zeros((starts.shape[0], params.n_coils), F32)

    def step(s: Array, _: None) -> tuple[Array, Array]:
        s, _ = magman.transition(params, s, off)
        return s, magman.performance(params, s)

    _, rewards = jax.lax.scan(step, starts, None, length=steps)
    return np.asarray(jnp.mean(rewards, axis=0), np.float64)


def reference(
    params: MagmanParams | None = None, config: MPCConfig | None = None, seed: int = 0
) -> ReferenceResult:
    """MPC from the task start and every generalization start (float32 physics, as the
    engine's evaluations), with the zero-current scores beside it."""
    params = MagmanParams() if params is None else params
    config = MPCConfig() if config is None else config
    require_int("seed", seed, 0)
    began = time.perf_counter()
    starts = jnp.asarray((TASK_START, *GENERALIZATION_STARTS), F32)
    keys = jax.random.split(jax.random.key(seed), starts.shape[0])
    episodes = jax.jit(jax.vmap(lambda s, k: mpc_episode(params, config, s, k)))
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
