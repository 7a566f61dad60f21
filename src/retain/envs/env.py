"""One Gymnasium environment over any task: :class:`TaskEnv`.

It sees only the task protocols (:mod:`retain.envs.task`), never a concrete task, so a gymnax
task, a user's task or a built-in model task is a Gymnasium env for SB3 and other Gymnasium
code. An :class:`~retain.envs.task.EpisodicTask`
is reset and stepped through its own functions (jitted, float32: JAX's default mode); a
:class:`~retain.envs.task.ControlTask` starts at its task start and steps its model, never
terminating. A task by name is ``TaskEnv(task_params(name))`` (:mod:`retain.envs.registry`).
Episodes are truncated after ``max_steps`` steps, or earlier by the task. The
randomness of resets and steps comes from the env's ``np_random`` (seeded by ``reset(seed=)``).
"""

from __future__ import annotations

from typing import Any, ClassVar

import gymnasium as gym
import jax
import jax.numpy as jnp
import numpy as np
from gymnasium import spaces

from retain._checks import require_int
from retain.envs.task import ControlTask, EpisodicTask, has_model

__all__ = ["TaskEnv"]


class TaskEnv(gym.Env):
    """A Gymnasium env over ``task`` (a task's params). Observations are
    float32 vectors (unbounded: a task's box normalizes, it need not bound); actions a Box of
    the task's action box, refused outside it."""

    metadata: ClassVar[dict[str, Any]] = {"render_modes": []}

    def __init__(self, task: ControlTask | EpisodicTask, max_steps: int = 200) -> None:
        if not has_model(task) and not isinstance(task, EpisodicTask):
            kind = type(task).__name__
            raise ValueError(f"TaskEnv needs a ControlTask or an EpisodicTask, got {kind}")
        self.task = task
        require_int("max_steps", max_steps, 1)
        self.max_steps = max_steps
        s, box = self.task.state_box.dim, self.task.action_box
        self.observation_space = spaces.Box(-np.inf, np.inf, (s,), np.float32)
        self.action_space = spaces.Box(
            np.asarray(box.low, np.float32), np.asarray(box.high, np.float32), dtype=np.float32
        )
        if has_model(self.task):
            model = self.task

            def reset(key: jax.Array) -> tuple[jax.Array, jax.Array]:
                state = jnp.asarray(model.task_start, jnp.float32)
                return state, state

            def step(key: jax.Array, state: jax.Array, action: jax.Array) -> tuple:
                next_state, reward = model.transition(state, action)
                never = jnp.asarray(False)
                return next_state, next_state, reward, never, never

            self._reset, self._step = jax.jit(reset), jax.jit(step)
        else:
            self._reset, self._step = jax.jit(self.task.reset), jax.jit(self.task.step)
        self._state: Any = None
        self._steps = 0

    def _key(self) -> jax.Array:
        return jax.random.key(int(self.np_random.integers(2**31)))

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        """A fresh episode: (observation (S,), {})."""
        super().reset(seed=seed)
        self._state, obs = self._reset(self._key())
        self._steps = 0
        return np.asarray(obs, np.float32), {}

    def step(self, action: Any) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        """(observation, reward, terminated, truncated, {}) after ``action`` (A,). ValueError,
        the env unchanged, for an action of the wrong shape, not finite, or outside the box;
        RuntimeError before the first reset."""
        if self._state is None:
            raise RuntimeError("call reset() before step()")
        action = np.asarray(action, np.float32)
        if action.shape != self.action_space.shape:
            raise ValueError(
                f"action must have shape {self.action_space.shape}, got {action.shape}"
            )
        if not np.all(np.isfinite(action)) or not self.action_space.contains(action):
            raise ValueError(
                f"action {action.tolist()} is outside the action box "
                f"[{self.action_space.low.tolist()}, {self.action_space.high.tolist()}]"
            )
        state, obs, reward, terminated, truncated = self._step(self._key(), self._state, action)
        self._state, self._steps = state, self._steps + 1
        truncated = bool(truncated) or self._steps >= self.max_steps
        return np.asarray(obs, np.float32), float(reward), bool(terminated), truncated, {}
