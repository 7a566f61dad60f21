"""retain: experience retention for deep reinforcement learning.

Importing ``retain`` registers the Gymnasium environment ``retain/Magman-v0``.
"""

from retain.envs import ENV_ID, MagmanEnv, MagmanParams
from retain.memory import (
    FIFO,
    KDE,
    TDE,
    Batch,
    Full,
    Hypothetical,
    MixtureMemory,
    Prioritized,
    ReplayMemory,
    Reservoir,
    Uniform,
)

__version__ = "0.1.0"

__all__ = [
    "ENV_ID",
    "FIFO",
    "KDE",
    "TDE",
    "Batch",
    "Full",
    "Hypothetical",
    "MagmanEnv",
    "MagmanParams",
    "MixtureMemory",
    "Prioritized",
    "ReplayMemory",
    "Reservoir",
    "Uniform",
    "__version__",
]
