"""Many magnetic manipulators at once, on the pure JAX dynamics.

Two entry points, both one compiled call per step for all environments:

* :class:`MagmanVectorEnv`, a Gymnasium ``VectorEnv`` (``gymnasium.make_vec("retain/Magman-v0",
  num_envs=64)`` builds it). Float64, numpy in and out, Gymnasium's default ``NEXT_STEP``
  autoreset: the step after an episode ends restarts that environment at its start state, with
  reward 0 and the action ignored.
* :class:`FunctionalMagman`, a gymnax-style pure interface (``reset(key) -> (obs, state)``,
  ``step(key, state, action) -> (obs, state, reward, terminated, truncated)``) for training loops
  written in JAX: jit it, vmap it, scan it. It does not autoreset; call ``reset`` where you want.

The keys are accepted for interface compatibility only: Magman's start and dynamics are
deterministic.
"""

from __future__ import annotations

import dataclasses
import functools
from collections.abc import Mapping
from typing import Any, ClassVar, NamedTuple

import gymnasium as gym
import jax
import jax.numpy as jnp
import numpy as np
from gymnasium.vector import AutoresetMode
from gymnasium.vector.utils import batch_space

from retain._checks import require_int
from retain.envs.magman import (
    TASK_START,
    MagmanEnv,
    MagmanParams,
    check_currents,
    reset_options,
    start_states,
    transition,
)

Array = jax.Array


class EnvState(NamedTuple):
    """State of one or a batch of Magman environments.

    Attributes:
        physics: (y, ẏ), shape (..., 2).
        steps: steps taken in the current episode, int32 (...).
    """

    physics: Array
    steps: Array


@dataclasses.dataclass(frozen=True)
class FunctionalMagman:
    """Pure Magman episodes (gymnax style). Shapes broadcast over any leading batch axes.

    Args:
        params: the physics.
        max_steps: episode length; ``truncated`` is True on the step that reaches it.
    """

    params: MagmanParams = dataclasses.field(default_factory=MagmanParams)
    max_steps: int = 200

    def __post_init__(self) -> None:
        require_int("max_steps", self.max_steps, 1)

    def reset(self, key: Array | None = None, start: Array | None = None) -> tuple[Array, EnvState]:
        """(observation (..., 2), state) at ``start`` (default (0, 0), the task start)."""
        physics = jnp.asarray(TASK_START if start is None else start)
        state = EnvState(physics, jnp.zeros(physics.shape[:-1], jnp.int32))
        return state.physics, state

    def step(
        self, key: Array | None, state: EnvState, action: Array
    ) -> tuple[Array, EnvState, Array, Array, Array]:
        """One control period. action: currents, shape (..., n_coils).

        Returns (observation (..., 2), state, reward (...), terminated (...), truncated (...)).
        """
        physics, reward = transition(self.params, state.physics, action)
        steps = state.steps + 1
        truncated = steps >= self.max_steps
        return physics, EnvState(physics, steps), reward, jnp.zeros_like(truncated), truncated


@functools.lru_cache(maxsize=32)
def _compiled_step(functional: FunctionalMagman):
    """All environments' step plus NEXT_STEP autoreset as one jitted call (run in x64 mode)."""

    def run(state: EnvState, ended: Array, starts: Array, action: Array):
        _, stepped, reward, terminated, truncated = functional.step(None, state, action)
        # Environments whose episode ended on the previous step restart instead of moving.
        physics = jnp.where(ended[:, None], starts, stepped.physics)
        steps = jnp.where(ended, 0, stepped.steps)
        reward = jnp.where(ended, 0.0, reward)
        return EnvState(physics, steps), reward, terminated & ~ended, truncated & ~ended

    return jax.jit(run)


class MagmanVectorEnv(gym.vector.VectorEnv):
    """``num_envs`` Magman environments stepped together in one compiled call.

    Args:
        num_envs: number of environments (>= 1).
        n_coils, substeps, **physics: as :class:`~retain.envs.magman.MagmanEnv`.
        max_steps: episode length before truncation (default 200, as the single env).

    ``reset(options={"state": s})`` starts every environment at ``s`` (shape (2,) or
    (num_envs, 2)); autoresets return to those start states. ``options={"reset_mask": m}``
    (bool, (num_envs,)) resets only the masked environments.
    """

    metadata: ClassVar[dict[str, Any]] = {
        "autoreset_mode": AutoresetMode.NEXT_STEP,
        "render_modes": [],
    }

    def __init__(
        self,
        num_envs: int = 1,
        n_coils: int = 3,
        substeps: int = 2,
        max_steps: int = 200,
        **physics: float,
    ) -> None:
        self.num_envs = require_int("num_envs", num_envs, 1)
        require_int("max_steps", max_steps, 1)
        single = MagmanEnv(n_coils=n_coils, substeps=substeps, max_steps=max_steps, **physics)
        self.params = single.params
        self.max_steps = max_steps
        self.single_observation_space = single.observation_space
        self.single_action_space = single.action_space
        self.observation_space = batch_space(self.single_observation_space, num_envs)
        self.action_space = batch_space(self.single_action_space, num_envs)
        self._functional = FunctionalMagman(self.params, max_steps)
        self._step = _compiled_step(self._functional)
        self._state: EnvState | None = None
        self._starts = np.tile(np.asarray(TASK_START, np.float64), (num_envs, 1))
        self._ended = np.zeros(num_envs, bool)

    def reset(
        self, *, seed: int | None = None, options: Mapping[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        """Start episodes. Returns observations, float64 (num_envs, 2), and an empty info."""
        options = reset_options(options, ("state", "reset_mask"))
        starts = self._starts
        if options.get("state") is not None:
            given = start_states(self.params, options["state"], 'options["state"]', self.num_envs)
            starts = np.broadcast_to(given, (self.num_envs, 2)).copy()
        mask = np.ones(self.num_envs, bool)
        if options.get("reset_mask") is not None:
            mask = np.asarray(options["reset_mask"])
            if mask.dtype != bool or mask.shape != (self.num_envs,):
                raise ValueError(
                    f'options["reset_mask"] must be a bool array of shape ({self.num_envs},), '
                    f"got dtype {mask.dtype} and shape {mask.shape}"
                )
            if self._state is None and not mask.all():
                raise ValueError('the first reset must reset every environment (no "reset_mask")')
        super().reset(seed=seed)  # the dynamics are deterministic; this seeds the action space
        if self._state is None:
            physics, steps = starts.copy(), np.zeros(self.num_envs, np.int32)
        else:
            physics = np.where(mask[:, None], starts, np.asarray(self._state.physics))
            steps = np.where(mask, 0, np.asarray(self._state.steps)).astype(np.int32)
        self._starts = np.where(mask[:, None], starts, self._starts)
        self._ended = self._ended & ~mask
        with jax.enable_x64(True):
            self._state = EnvState(jnp.asarray(physics), jnp.asarray(steps))
        return physics.copy(), {}

    def step(
        self, actions: Any
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, dict[str, Any]]:
        """Apply currents (num_envs, n_coils). Returns (obs, rewards, terminated, truncated, {})."""
        if self._state is None:
            raise RuntimeError("MagmanVectorEnv: call reset() before step()")
        currents = check_currents(self.params, actions, (self.num_envs, self.params.n_coils))
        with jax.enable_x64(True):
            state, reward, terminated, truncated = self._step(
                self._state, jnp.asarray(self._ended), jnp.asarray(self._starts), currents
            )
            obs = np.asarray(state.physics)
            reward, terminated, truncated = (np.asarray(a) for a in (reward, terminated, truncated))
        self._state = state
        self._ended = terminated | truncated
        return obs.copy(), reward, terminated, truncated, {}
