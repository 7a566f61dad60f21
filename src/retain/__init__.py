"""retain: experience retention for deep reinforcement learning.

Importing ``retain`` registers the Gymnasium environment ``retain/Magman-v0``.
"""

from retain.envs import ENV_ID, MagmanEnv, MagmanParams

__version__ = "0.1.0"

__all__ = ["ENV_ID", "MagmanEnv", "MagmanParams", "__version__"]
