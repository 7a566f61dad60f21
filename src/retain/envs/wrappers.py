"""Gymnasium wrappers for trying memories on tasks shaped like the ones users bring."""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np

__all__ = ["UnboundedObservation"]


class UnboundedObservation(gym.ObservationWrapper, gym.utils.RecordConstructorArgs):
    """Declares every observation dimension unbounded, as MuJoCo-style tasks do.

    The observations themselves are unchanged; only ``observation_space`` becomes
    ``Box(-inf, inf)`` of the same shape and dtype. With it, a bounded MuJoCo-free task (e.g.
    ``Pendulum-v1``) shows how a memory behaves when nothing tells it the range of the states:
    ``UnboundedObservation(gym.make("Pendulum-v1"))``.
    """

    def __init__(self, env: gym.Env) -> None:
        gym.utils.RecordConstructorArgs.__init__(self)  # so gym.make can recreate it from a spec
        gym.ObservationWrapper.__init__(self, env)
        space = env.observation_space
        if not isinstance(space, gym.spaces.Box):
            raise ValueError(f"UnboundedObservation needs a Box observation space, got {space}")
        self.observation_space = gym.spaces.Box(-np.inf, np.inf, space.shape, space.dtype)

    def observation(self, observation: Any) -> Any:
        """The observation, unchanged."""
        return observation
