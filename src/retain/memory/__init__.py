"""Experience memories: storage, retention (who is overwritten), sampling (who is read).

Functional core (pure JAX, jit/vmap-able): :mod:`retain.memory.core`.
Imperative facade: :class:`ReplayMemory`, :class:`MixtureMemory`.
Policies are :class:`RetentionPolicy` / :class:`SamplingPolicy` (write your own and register
it); a set of memories is a :class:`MemoryLayout` of :class:`MemorySpec`.
"""

from retain.memory import core, diagnostics
from retain.memory.diagnostics import (
    KernelHealth,
    coverage,
    coverage_gap,
    density_map,
    kernel_health,
)
from retain.memory.hypothetical import Hypothetical
from retain.memory.layout import Knobs, MemoryLayout, MemorySpec
from retain.memory.mixture import MixtureMemory
from retain.memory.policy import (
    RetentionPolicy,
    SamplingPolicy,
    counts_replays,
    register_retention,
    register_sampling,
    registered_retention,
    registered_sampling,
    uses_td_errors,
)
from retain.memory.rank import Expl, StochasticTDE
from retain.memory.replay import ReplayMemory
from retain.memory.retention import FIFO, KDE, TDE, Full, Reservoir, RunningKDE, resync
from retain.memory.sampling import (
    Batch,
    Constant,
    Linear,
    Prioritized,
    RankPrioritized,
    ReplayCorrected,
    Uniform,
)
from retain.memory.storage import Experience, MemoryState

__all__ = [
    "FIFO",
    "KDE",
    "TDE",
    "Batch",
    "Constant",
    "Experience",
    "Expl",
    "Full",
    "Hypothetical",
    "KernelHealth",
    "Knobs",
    "Linear",
    "MemoryLayout",
    "MemorySpec",
    "MemoryState",
    "MixtureMemory",
    "Prioritized",
    "RankPrioritized",
    "ReplayCorrected",
    "ReplayMemory",
    "Reservoir",
    "RetentionPolicy",
    "RunningKDE",
    "SamplingPolicy",
    "StochasticTDE",
    "Uniform",
    "core",
    "counts_replays",
    "coverage",
    "coverage_gap",
    "density_map",
    "diagnostics",
    "kernel_health",
    "register_retention",
    "register_sampling",
    "registered_retention",
    "registered_sampling",
    "resync",
    "uses_td_errors",
]
