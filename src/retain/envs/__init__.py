"""Environments: the magnetic manipulator and the pendulum swing-up, as pure JAX dynamics and as
Gymnasium (vector) envs; gymnax's tasks (retain[gymnax]); one Gymnasium env over any task."""

import gymnasium as gym

from retain.envs import magman, pendulum
from retain.envs.env import TaskEnv
from retain.envs.magman import GENERALIZATION_STARTS, TASK_START, MagmanEnv, MagmanParams
from retain.envs.pendulum import PendulumParams, PendulumSwingupEnv
from retain.envs.planner import MPCConfig, ReferenceResult, reference
from retain.envs.registry import register_task, task_names, task_params
from retain.envs.task import ControlTask, EpisodicTask
from retain.envs.vector import (
    EnvState,
    FunctionalEnv,
    FunctionalMagman,
    MagmanVectorEnv,
    PendulumSwingupVectorEnv,
    TaskVectorEnv,
)
from retain.envs.wrappers import UnboundedObservation

ENV_ID = "retain/Magman-v0"
PENDULUM_ENV_ID = "retain/PendulumSwingup-v0"

if ENV_ID not in gym.registry:
    # The env owns its 200-step truncation (max_steps), so no TimeLimit wrapper is added here;
    # gym.make(ENV_ID, max_steps=...) changes the episode length.
    gym.register(
        id=ENV_ID,
        entry_point="retain.envs.magman:MagmanEnv",
        vector_entry_point="retain.envs.vector:MagmanVectorEnv",
        kwargs={"max_steps": 200},
    )

if PENDULUM_ENV_ID not in gym.registry:
    gym.register(
        id=PENDULUM_ENV_ID,
        entry_point="retain.envs.pendulum:PendulumSwingupEnv",
        vector_entry_point="retain.envs.vector:PendulumSwingupVectorEnv",
        kwargs={"max_steps": 200},
    )

__all__ = [
    "ENV_ID",
    "GENERALIZATION_STARTS",
    "PENDULUM_ENV_ID",
    "TASK_START",
    "ControlTask",
    "EnvState",
    "EpisodicTask",
    "FunctionalEnv",
    "FunctionalMagman",
    "MPCConfig",
    "MagmanEnv",
    "MagmanParams",
    "MagmanVectorEnv",
    "PendulumParams",
    "PendulumSwingupEnv",
    "PendulumSwingupVectorEnv",
    "ReferenceResult",
    "TaskEnv",
    "TaskVectorEnv",
    "UnboundedObservation",
    "magman",
    "pendulum",
    "reference",
    "register_task",
    "task_names",
    "task_params",
]
