"""One Gymnasium environment over any task: :class:`TaskEnv`.

It sees only the task protocols (:mod:`retain.envs.task`), never a concrete task, so a gymnax
or Brax task, a user's task or a built-in model task is a Gymnasium env for SB3 and other
Gymnasium code; :class:`~retain.envs.magman.MagmanEnv` and
:class:`~retain.envs.pendulum.PendulumSwingupEnv` are this env over their task, plus their
constructor arguments (and Magman's drawing).

* A :class:`~retain.envs.task.ControlTask` (a model) runs in float64: observations are its
  physical states, float64 (S,); ``reset(options={"state": s})`` starts at ``s`` (checked by
  the task's ``start_states``), otherwise at its task start; actions are checked by the task's
  ``check_action``; it never terminates.
* An :class:`~retain.envs.task.EpisodicTask` is reset and stepped through its own functions
  (jitted, float32: JAX's default mode); observations are float32 (S,); the randomness of
  resets and steps comes from the env's ``np_random`` (seeded by ``reset(seed=)``).

Episodes are truncated after ``max_steps`` steps (None: never), or earlier by the task;
stepping on after that is a RuntimeError, as is stepping before the first reset. A task by
name is ``TaskEnv(task_params(name))`` (:mod:`retain.envs.registry`).
"""

from __future__ import annotations

import functools
from collections.abc import Callable, Mapping
from typing import Any, ClassVar

import gymnasium as gym
import jax
import numpy as np
from gymnasium import spaces

from retain._checks import require_int, require_real_array, reset_options
from retain.envs.task import ControlTask, EpisodicTask, has_model

__all__ = ["TaskEnv"]


@functools.lru_cache(maxsize=32)
def float64_transition(task: ControlTask) -> Callable:
    """``task.transition`` jitted, for one task value; call it inside ``jax.enable_x64(True)``
    (float64 physics, as the Gymnasium and vector envs run them)."""
    return jax.jit(task.transition)


@functools.lru_cache(maxsize=32)
def _compiled_episodic(task: EpisodicTask) -> tuple[Callable, Callable]:
    """(reset, step) of ``task``, jitted."""
    return jax.jit(task.reset), jax.jit(task.step)


def check_box_action(task: EpisodicTask, action: Any, shape: tuple[int, ...]) -> np.ndarray:
    """``action`` as float32 of ``shape`` within ``task``'s action box, or ValueError naming
    what is wrong (dtype, shape, not finite: :func:`~retain._checks.require_real_array`;
    outside the box)."""
    array = require_real_array(action, "action", shape)
    low = np.asarray(task.action_box.low, np.float32)
    high = np.asarray(task.action_box.high, np.float32)
    if np.any(array < low) or np.any(array > high):
        raise ValueError(
            f"action {array.tolist()} is outside the action box [{low.tolist()}, {high.tolist()}]"
        )
    return array


class TaskEnv(gym.Env):
    """A Gymnasium env over ``task`` (a task's params). Observations are the task's states
    (a model: float64) or observations (float32), unbounded (a task's box normalizes, it need
    not bound); actions a Box of the task's action box, refused outside it.

    Args:
        task: a :class:`~retain.envs.task.ControlTask` or an
            :class:`~retain.envs.task.EpisodicTask`.
        max_steps: episode length before truncation, or None for no limit.
    """

    metadata: ClassVar[dict[str, Any]] = {"render_modes": []}

    def __init__(self, task: ControlTask | EpisodicTask, max_steps: int | None = 200) -> None:
        if not has_model(task) and not isinstance(task, EpisodicTask):
            kind = type(task).__name__
            raise ValueError(f"TaskEnv needs a ControlTask or an EpisodicTask, got {kind}")
        if max_steps is not None:
            require_int("max_steps", max_steps, 1)
        self.task = task
        self.max_steps = max_steps
        self._model = has_model(task)
        s, box = task.state_box.dim, task.action_box
        dtype = np.float64 if self._model else np.float32
        self.observation_space = spaces.Box(-np.inf, np.inf, (s,), dtype)
        self.action_space = spaces.Box(
            np.asarray(box.low, np.float32), np.asarray(box.high, np.float32), dtype=np.float32
        )
        self._state: Any = None
        self._steps = 0
        #: The last action applied (float64 for a model), zeros after a reset.
        self.last_action = np.zeros(box.dim)

    @property
    def params(self) -> ControlTask | EpisodicTask:
        """The task (the vector envs build from a single env's ``params``)."""
        return self.task

    @property
    def state(self) -> Any:
        """The current state: a model's physical state, float64 (S,) (a copy); an episodic
        task's own state pytree. RuntimeError before the first reset."""
        if self._state is None:
            raise RuntimeError(f"{type(self).__name__}: call reset() before reading the state")
        return self._state.copy() if self._model else self._state

    def _key(self) -> jax.Array:
        return jax.random.key(int(self.np_random.integers(2**31)))

    def reset(
        self, *, seed: int | None = None, options: Mapping[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        """A fresh episode: (observation (S,), {}). A model starts at ``options["state"]``
        (ValueError if the task refuses it, the env unchanged) or its task start; an episodic
        task at a reset drawn from the env's generator (it takes no options)."""
        options = reset_options(options, ("state",) if self._model else ())
        if self._model:
            start = options.get("state")
            start = self.task.task_start if start is None else start
            state = self.task.start_states(start, 'options["state"]')
            super().reset(seed=seed)  # the dynamics are deterministic; this seeds the spaces
            self._state, obs = state, state.copy()
        else:
            super().reset(seed=seed)
            reset, _ = _compiled_episodic(self.task)
            self._state, obs = reset(self._key())
            obs = np.asarray(obs, np.float32)
        self._steps = 0
        self.last_action = np.zeros(self.task.action_box.dim)
        return obs, {}

    def step(self, action: Any) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        """(observation, reward, terminated, truncated, {}) after ``action`` (A,). ValueError,
        the env unchanged, for an action the task refuses (wrong shape, not finite, outside
        the box); RuntimeError before the first reset or after the episode was truncated."""
        name = type(self).__name__
        if self._state is None:
            raise RuntimeError(f"{name}: call reset() before step()")
        if self.max_steps is not None and self._steps >= self.max_steps:
            raise RuntimeError(
                f"{name}: the episode was truncated after {self.max_steps} steps; call reset()"
            )
        shape = (self.task.action_box.dim,)
        if self._model:
            action = self.task.check_action(action, shape)
            with jax.enable_x64(True):
                next_state, reward = float64_transition(self.task)(self._state, action)
                obs = np.asarray(next_state, np.float64)
                reward = float(reward)
            state, terminated, truncated = obs.copy(), False, False
        else:
            action = check_box_action(self.task, action, shape)
            _, step = _compiled_episodic(self.task)
            state, obs, reward, terminated, truncated = step(self._key(), self._state, action)
            obs, reward = np.asarray(obs, np.float32), float(reward)
            terminated, truncated = bool(terminated), bool(truncated)
        self._state, self._steps, self.last_action = state, self._steps + 1, action
        truncated = truncated or (self.max_steps is not None and self._steps >= self.max_steps)
        return obs, reward, terminated, truncated, {}
