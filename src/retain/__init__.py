"""retain: experience retention for deep reinforcement learning.

Importing ``retain`` registers the Gymnasium environment ``retain/Magman-v0``.
"""

from retain.box import Box
from retain.envs import ENV_ID, MagmanEnv, MagmanParams
from retain.memory import (
    FIFO,
    KDE,
    TDE,
    Batch,
    Full,
    Hypothetical,
    MemoryLayout,
    MemorySpec,
    MixtureMemory,
    Prioritized,
    ReplayMemory,
    Reservoir,
    RetentionPolicy,
    SamplingPolicy,
    Uniform,
    register_retention,
    register_sampling,
)

__version__ = "0.1.0"

__all__ = [
    "ENV_ID",
    "FIFO",
    "KDE",
    "TDE",
    "Batch",
    "Box",
    "Full",
    "Hypothetical",
    "MagmanEnv",
    "MagmanParams",
    "MemoryLayout",
    "MemorySpec",
    "MixtureMemory",
    "Prioritized",
    "ReplayMemory",
    "Reservoir",
    "RetentionPolicy",
    "SamplingPolicy",
    "Uniform",
    "__version__",
    "register_retention",
    "register_sampling",
]
