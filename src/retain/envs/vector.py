"""Many environments at once, on the pure JAX functions of a task.

Two entry points, both one compiled call per step for all environments:

* :class:`TaskVectorEnv` over any task's :class:`~retain.envs.env.TaskEnv`, and its
  :class:`MagmanVectorEnv` / :class:`PendulumSwingupVectorEnv`, Gymnasium vector envs
  (``gymnasium.make_vec("retain/Magman-v0", num_envs=64)`` builds the first). Numpy in and
  out, Gymnasium's default ``NEXT_STEP`` autoreset: the step after an episode ends restarts
  that environment (a model at its start state, an episodic task at a fresh reset), with
  reward 0 and the action ignored. A model runs in float64, an episodic task in float32.
* :class:`FunctionalEnv` (:class:`FunctionalMagman` for Magman), a gymnax-style pure interface
  (``reset(key) -> (obs, state)``, ``step(key, state, action) -> (obs, state, reward,
  terminated, truncated)``) for training loops written in JAX: jit it, vmap it, scan it. It
  does not autoreset; call ``reset`` where you want.

The keys of :class:`FunctionalEnv` are accepted for interface compatibility only: a model's
starts and dynamics are deterministic.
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

from retain._checks import require_int, reset_options
from retain.envs.env import check_box_action
from retain.envs.magman import MagmanEnv, MagmanParams
from retain.envs.pendulum import PendulumSwingupEnv
from retain.envs.task import ControlTask, EpisodicTask, has_model

Array = jax.Array

__all__ = [
    "EnvState",
    "FunctionalEnv",
    "FunctionalMagman",
    "MagmanVectorEnv",
    "PendulumSwingupVectorEnv",
    "TaskVectorEnv",
]


class EnvState(NamedTuple):
    """State of one or a batch of environments.

    Attributes:
        physics: the task's state ((y, ẏ) for Magman, (θ, θ̇) for the pendulum), (..., S).
        steps: steps taken in the current episode, int32 (...).
    """

    physics: Array
    steps: Array


@dataclasses.dataclass(frozen=True)
class FunctionalEnv:
    """Pure episodes of a control task (gymnax style). Shapes broadcast over leading batch axes.

    Args:
        params: the task (any :class:`~retain.envs.task.ControlTask`).
        max_steps: episode length; ``truncated`` is True on the step that reaches it.
    """

    params: ControlTask
    max_steps: int = 200

    def __post_init__(self) -> None:
        require_int("max_steps", self.max_steps, 1)

    def reset(self, key: Array | None = None, start: Array | None = None) -> tuple[Array, EnvState]:
        """(observation (..., S), state) at ``start`` (default: the task start)."""
        physics = jnp.asarray(self.params.task_start if start is None else start)
        state = EnvState(physics, jnp.zeros(physics.shape[:-1], jnp.int32))
        return state.physics, state

    def step(
        self, key: Array | None, state: EnvState, action: Array
    ) -> tuple[Array, EnvState, Array, Array, Array]:
        """One control period. action: shape (..., A).

        Returns (observation (..., S), state, reward (...), terminated (...), truncated (...)).
        """
        physics, reward = self.params.transition(state.physics, action)
        steps = state.steps + 1
        truncated = steps >= self.max_steps
        return physics, EnvState(physics, steps), reward, jnp.zeros_like(truncated), truncated


@dataclasses.dataclass(frozen=True)
class FunctionalMagman(FunctionalEnv):
    """:class:`FunctionalEnv` of Magman (default params: the paper's)."""

    params: MagmanParams = dataclasses.field(default_factory=MagmanParams)


@functools.lru_cache(maxsize=32)
def _compiled_step(functional: FunctionalEnv):
    """All environments' step plus NEXT_STEP autoreset as one jitted call (run in x64 mode)."""

    def run(state: EnvState, ended: Array, starts: Array, action: Array):
        _, stepped, reward, terminated, truncated = functional.step(None, state, action)
        # Environments whose episode ended on the previous step restart instead of moving.
        physics = jnp.where(ended[:, None], starts, stepped.physics)
        steps = jnp.where(ended, 0, stepped.steps)
        reward = jnp.where(ended, 0.0, reward)
        return EnvState(physics, steps), reward, terminated & ~ended, truncated & ~ended

    return jax.jit(run)


def _select_envs(mask: Array, new: Any, old: Any) -> Any:
    """The pytree of ``new`` where ``mask`` (bool, (num_envs,)) holds, else ``old``; leaves
    have a leading axis of environments."""

    def select(fresh: Array, kept: Array) -> Array:
        return jnp.where(mask.reshape(mask.shape + (1,) * (fresh.ndim - 1)), fresh, kept)

    return jax.tree_util.tree_map(select, new, old)


@functools.lru_cache(maxsize=32)
def _compiled_episodic(task: EpisodicTask) -> tuple[Any, Any]:
    """(reset(keys), step(state, ended, keys, actions)) of ``task`` over environments, the step
    with NEXT_STEP autoreset, each one jitted call (float32, JAX's default mode)."""
    reset = jax.vmap(task.reset)

    def step(state: Any, ended: Array, keys: Array, actions: Array):
        k_step, k_reset = jax.vmap(jax.random.split, out_axes=1)(keys)
        stepped, obs, reward, terminated, truncated = jax.vmap(task.step)(k_step, state, actions)
        fresh, fresh_obs = reset(k_reset)
        state = _select_envs(ended, fresh, stepped)
        obs = _select_envs(ended, fresh_obs, obs)
        reward = jnp.where(ended, 0.0, reward)
        return state, obs, reward, terminated & ~ended, truncated & ~ended

    return jax.jit(reset), jax.jit(step)


class TaskVectorEnv(gym.vector.VectorEnv):
    """``num_envs`` copies of a single env (its params, spaces and episode length, e.g. a
    :class:`~retain.envs.env.TaskEnv`) stepped together in one compiled call.

    A model (:class:`~retain.envs.task.ControlTask`): ``reset(options={"state": s})`` starts
    every environment at ``s`` (shape (S,) or (num_envs, S)); autoresets return to those start
    states. An episodic task resets from keys drawn from the env's generator (seeded by
    ``reset(seed=)``). ``options={"reset_mask": m}`` (bool, (num_envs,)) resets only the masked
    environments.
    """

    metadata: ClassVar[dict[str, Any]] = {
        "autoreset_mode": AutoresetMode.NEXT_STEP,
        "render_modes": [],
    }

    def __init__(self, num_envs: int, single: gym.Env) -> None:
        self.num_envs = require_int("num_envs", num_envs, 1)
        self.params: ControlTask | EpisodicTask = single.params
        self.max_steps = single.max_steps
        self._model = has_model(self.params)
        self.single_observation_space = single.observation_space
        self.single_action_space = single.action_space
        self.observation_space = batch_space(self.single_observation_space, num_envs)
        self.action_space = batch_space(self.single_action_space, num_envs)
        self._state: Any = None
        self._state_dim = self.params.state_box.dim
        self._action_dim = self.params.action_box.dim
        self._ended = np.zeros(num_envs, bool)
        if self._model:
            if self.max_steps is None:
                raise ValueError("a vector env needs an episode length: max_steps must not be None")
            self._functional = FunctionalEnv(self.params, self.max_steps)
            self._step = _compiled_step(self._functional)
            self._starts = np.tile(np.asarray(self.params.task_start, np.float64), (num_envs, 1))
        else:
            self._episodic = _compiled_episodic(self.params)
            self._steps = np.zeros(num_envs, np.int64)
            self._obs = np.zeros((num_envs, self._state_dim), np.float32)

    def _keys(self) -> Array:
        """One fresh key per environment, from the env's generator."""
        seeds = self.np_random.integers(2**31, size=self.num_envs)
        return jax.vmap(jax.random.key)(jnp.asarray(seeds))

    def reset(
        self, *, seed: int | None = None, options: Mapping[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        """Start episodes. Returns observations (num_envs, S) (a model's float64, an episodic
        task's float32) and an empty info."""
        options = reset_options(
            options, ("state", "reset_mask") if self._model else ("reset_mask",)
        )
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
        if not self._model:
            return self._reset_episodic(seed, mask)
        starts = self._starts
        if options.get("state") is not None:
            given = self.params.start_states(options["state"], 'options["state"]', self.num_envs)
            starts = np.broadcast_to(given, (self.num_envs, self._state_dim)).copy()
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

    def _reset_episodic(self, seed: int | None, mask: np.ndarray) -> tuple[np.ndarray, dict]:
        super().reset(seed=seed)
        reset, _ = self._episodic
        fresh, obs = reset(self._keys())
        if self._state is None:
            self._state = fresh
        else:
            self._state = _select_envs(jnp.asarray(mask), fresh, self._state)
        self._obs = np.where(mask[:, None], np.asarray(obs, np.float32), self._obs)
        self._steps = np.where(mask, 0, self._steps)
        self._ended = self._ended & ~mask
        return self._obs.copy(), {}

    def step(
        self, actions: Any
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, dict[str, Any]]:
        """Apply actions (num_envs, A). Returns (obs, rewards, terminated, truncated, {})."""
        if self._state is None:
            raise RuntimeError(f"{type(self).__name__}: call reset() before step()")
        if not self._model:
            return self._step_episodic(actions)
        actions = self.params.check_action(actions, (self.num_envs, self._action_dim))
        with jax.enable_x64(True):
            state, reward, terminated, truncated = self._step(
                self._state, jnp.asarray(self._ended), jnp.asarray(self._starts), actions
            )
            obs = np.asarray(state.physics)
            reward, terminated, truncated = (np.asarray(a) for a in (reward, terminated, truncated))
        self._state = state
        self._ended = terminated | truncated
        return obs.copy(), reward, terminated, truncated, {}

    def _step_episodic(self, actions: Any) -> tuple:
        actions = check_box_action(self.params, actions, (self.num_envs, self._action_dim))
        _, step = self._episodic
        ended = self._ended
        state, obs, reward, terminated, truncated = step(
            self._state, jnp.asarray(ended), self._keys(), jnp.asarray(actions)
        )
        obs, reward = np.asarray(obs, np.float32), np.asarray(reward, np.float32)
        terminated, truncated = np.asarray(terminated), np.asarray(truncated)
        self._steps = np.where(ended, 0, self._steps + 1)
        if self.max_steps is not None:
            truncated = truncated | ((self._steps >= self.max_steps) & ~ended)
        self._state, self._obs, self._ended = state, obs, terminated | truncated
        return obs.copy(), reward, terminated, truncated, {}


class MagmanVectorEnv(TaskVectorEnv):
    """``num_envs`` Magman environments stepped together in one compiled call.

    Args:
        num_envs: number of environments (>= 1).
        n_coils, substeps, **physics: as :class:`~retain.envs.magman.MagmanEnv`.
        max_steps: episode length before truncation (default 200, as the single env).

    Resets and autoresets as :class:`TaskVectorEnv`; states are (y, ẏ).
    """

    def __init__(
        self,
        num_envs: int = 1,
        n_coils: int = 3,
        substeps: int = 2,
        max_steps: int = 200,
        **physics: float,
    ) -> None:
        require_int("max_steps", max_steps, 1)  # the single env also allows None
        single = MagmanEnv(n_coils=n_coils, substeps=substeps, max_steps=max_steps, **physics)
        super().__init__(num_envs, single)


class PendulumSwingupVectorEnv(TaskVectorEnv):
    """``num_envs`` pendulum swing-ups stepped together in one compiled call.

    Args:
        num_envs: number of environments (>= 1).
        substeps, **physics: as :class:`~retain.envs.pendulum.PendulumSwingupEnv`.
        max_steps: episode length before truncation (default 200).
    """

    def __init__(
        self, num_envs: int = 1, substeps: int = 2, max_steps: int = 200, **physics: float
    ) -> None:
        require_int("max_steps", max_steps, 1)  # the single env also allows None
        single = PendulumSwingupEnv(substeps=substeps, max_steps=max_steps, **physics)
        super().__init__(num_envs, single)
