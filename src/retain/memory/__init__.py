"""Experience memories: storage, retention (who is overwritten), sampling (who is read).

Functional core (pure JAX, jit/vmap-able): :mod:`retain.memory.core`.
Imperative facade: :class:`ReplayMemory`, :class:`MixtureMemory`.
"""

from retain.memory import core, diagnostics
from retain.memory.diagnostics import coverage, density_map
from retain.memory.hypothetical import Hypothetical
from retain.memory.replay import MixtureMemory, ReplayMemory
from retain.memory.retention import FIFO, KDE, TDE, Full, Reservoir, resync
from retain.memory.sampling import Batch, Constant, Linear, Prioritized, Uniform
from retain.memory.storage import Experience, MemoryState

__all__ = [
    "FIFO",
    "KDE",
    "TDE",
    "Batch",
    "Constant",
    "Experience",
    "Full",
    "Hypothetical",
    "Linear",
    "MemoryState",
    "MixtureMemory",
    "Prioritized",
    "ReplayMemory",
    "Reservoir",
    "Uniform",
    "core",
    "coverage",
    "density_map",
    "diagnostics",
    "resync",
]
