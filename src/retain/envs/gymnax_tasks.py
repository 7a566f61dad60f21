"""gymnax's continuous-action tasks as :class:`~retain.envs.task.EpisodicTask` (``pip install
retain[gymnax]``): ``gymnax/Pendulum-v1`` and ``gymnax/MountainCarContinuous-v0``.

The adapter calls gymnax's ``step_env`` and ``reset_env``, not its auto-resetting ``step``: the
engine resets itself, so an experience keeps the true next observation (not the next episode's
first), and gymnax's one ``done`` is split into *terminated* (the task ended: MountainCar at the
goal) and *truncated* (its step limit), so that the critic bootstraps through truncation only.
gymnax's ``discount`` is 0 on both, which would treat Pendulum's time limit as an end of the
world. States, observations and rewards are float32 whatever JAX's x64 mode (the engine runs
in it), so an adapter's program is that of gymnax in float32.
"""

from __future__ import annotations

import dataclasses
import functools
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from retain.box import Box
from retain.envs.task import float32_tree

Array = jax.Array

__all__ = ["GYMNAX_TASKS", "GymnaxTask"]

#: The gymnax environments the adapter supports, by their gymnax id: continuous actions, a
#: float observation vector, a step limit in ``max_steps_in_episode``.
GYMNAX_TASKS = ("Pendulum-v1", "MountainCarContinuous-v0")


@functools.cache
def _make(env_id: str) -> tuple[Any, Any]:
    """(env, default params) of gymnax's ``env_id`` (ImportError with the extra to install)."""
    try:
        import gymnax
    except ImportError as error:  # pragma: no cover - depends on the extra
        raise ImportError(
            f"task 'gymnax/{env_id}' needs gymnax ({error}): pip install 'retain[gymnax]'"
        ) from error
    return gymnax.make(env_id)


@functools.cache
def _boxes(env_id: str) -> tuple[Box, Box]:
    """(observation box, action box) of gymnax's ``env_id``, as constants even when first
    asked for inside a traced function (gymnax builds its spaces with jnp)."""
    env, params = _make(env_id)
    with jax.ensure_compile_time_eval():
        observations, actions = env.observation_space(params), env.action_space(params)
        shape = actions.shape or (1,)
        return (
            Box(
                tuple(np.asarray(observations.low, float)),
                tuple(np.asarray(observations.high, float)),
            ),
            Box(
                tuple(np.broadcast_to(np.asarray(actions.low, float), shape)),
                tuple(np.broadcast_to(np.asarray(actions.high, float), shape)),
            ),
        )


@dataclasses.dataclass(frozen=True)
class GymnaxTask:
    """The gymnax environment ``env_id`` (one of :data:`GYMNAX_TASKS`) with its default
    params, as an episodic task. Frozen and hashable: a static argument of ``jax.jit``."""

    env_id: str = "Pendulum-v1"

    def __post_init__(self) -> None:
        if self.env_id not in GYMNAX_TASKS:
            raise ValueError(
                f"gymnax task {self.env_id!r} is not supported; choose one of {list(GYMNAX_TASKS)}"
            )

    @property
    def name(self) -> str:
        """The task's name in retain: ``gymnax/<env_id>``."""
        return f"gymnax/{self.env_id}"

    @property
    def env(self) -> Any:
        """The gymnax environment."""
        return _make(self.env_id)[0]

    @property
    def env_params(self) -> Any:
        """The gymnax environment's default params."""
        return _make(self.env_id)[1]

    @property
    def state_box(self) -> Box:
        """The observation space's bounds (what the networks and KDE normalize by)."""
        return _boxes(self.env_id)[0]

    @property
    def action_box(self) -> Box:
        """The action space's bounds."""
        return _boxes(self.env_id)[1]

    @property
    def max_steps(self) -> int:
        """gymnax's step limit of an episode (its truncation)."""
        return int(self.env_params.max_steps_in_episode)

    def reset(self, key: Array) -> tuple[Any, Array]:
        """(env state, observation (S,)) of a fresh episode: gymnax's ``reset_env``."""
        obs, state = self.env.reset_env(key, self.env_params)
        return float32_tree(state), jnp.asarray(obs, jnp.float32)

    def step(self, key: Array, state: Any, action: Array) -> tuple[Any, Array, Array, Array, Array]:
        """gymnax's ``step_env`` without its auto-reset: (state, observation (S,), reward (),
        terminated (), truncated ()). ``action`` (A,) in the action box."""
        obs, state, reward, _, _ = self.env.step_env(key, state, action, self.env_params)
        state = float32_tree(state)
        truncated = state.time >= self.env_params.max_steps_in_episode
        # gymnax's done is "terminal or out of steps": the task's own end is is_terminal with
        # the step count set back, so a goal reached on the last step still terminates
        terminated = self.env.is_terminal(state.replace(time=0), self.env_params)
        return (
            state,
            jnp.asarray(obs, jnp.float32),
            jnp.asarray(reward, jnp.float32),
            terminated,
            truncated,
        )
