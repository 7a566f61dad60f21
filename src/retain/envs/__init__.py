"""Environments: the magnetic manipulator as pure JAX dynamics and as a Gymnasium env."""

import gymnasium as gym

from retain.envs import magman
from retain.envs.magman import GENERALIZATION_STARTS, TASK_START, MagmanEnv, MagmanParams
from retain.envs.planner import MPCConfig, ReferenceResult, reference
from retain.envs.vector import EnvState, FunctionalMagman, MagmanVectorEnv
from retain.envs.wrappers import UnboundedObservation

ENV_ID = "retain/Magman-v0"

if ENV_ID not in gym.registry:
    # The env owns its 200-step truncation (max_steps), so no TimeLimit wrapper is added here;
    # gym.make(ENV_ID, max_steps=...) changes the episode length.
    gym.register(
        id=ENV_ID,
        entry_point="retain.envs.magman:MagmanEnv",
        vector_entry_point="retain.envs.vector:MagmanVectorEnv",
        kwargs={"max_steps": 200},
    )

__all__ = [
    "ENV_ID",
    "GENERALIZATION_STARTS",
    "TASK_START",
    "EnvState",
    "FunctionalMagman",
    "MPCConfig",
    "MagmanEnv",
    "MagmanParams",
    "MagmanVectorEnv",
    "ReferenceResult",
    "UnboundedObservation",
    "magman",
    "reference",
]
