"""Training configuration: one frozen dataclass per concern, every field documented.

``retain train --help`` shows these docstrings; ``TrainConfig`` is also what a results
directory's ``config.json`` holds.
"""

from __future__ import annotations

import dataclasses
from typing import Any, Literal

from retain._checks import require_int, require_number, require_positive
from retain.agents.ddpg import DDPGConfig, ExplorationConfig
from retain.envs.magman import MagmanParams
from retain.memory.core import MAX_CAPACITY

MemoryKind = Literal["fifo", "kde", "tde", "reservoir", "full", "dual", "hypothetical"]
SamplingKind = Literal["uniform", "prioritized"]
MEMORY_KINDS: tuple[str, ...] = MemoryKind.__args__
SAMPLING_KINDS: tuple[str, ...] = SamplingKind.__args__


@dataclasses.dataclass(frozen=True)
class TrainConfig:
    """DDPG on the magnetic manipulator, all trials of one configuration in one program."""

    memory: MemoryKind = "fifo"
    """fifo, kde, tde, reservoir, full: one memory of `capacity`. dual: the paper's method, FIFO
    D_π of `capacity` + KDE D_U of `uniform_capacity` mixed with probability `beta`.
    hypothetical: FIFO fed uniform synthetic experiences with probability `alpha`."""
    capacity: int = 2000
    """Experiences in the (first) memory; 2000 = 10 episodes."""
    uniform_capacity: int = 2000
    """dual only: experiences in the KDE memory D_U."""
    beta: float = 0.25
    """dual only: probability that a batch element comes from D_U (the paper's β)."""
    beta_final: float | None = None
    """dual only: if set, β rises linearly from `beta` to this over `beta_ramp_episodes`."""
    beta_ramp_episodes: int = 1500
    """dual only: episodes over which β rises to `beta_final`."""
    alpha: float = 0.5
    """hypothetical only: probability that an experience is replaced by a uniform synthetic one."""
    kde_c: float = 10.0
    """KDE kernel constant C (C_d = 2 / C on normalized coordinates)."""
    sampling: SamplingKind = "uniform"
    """How batches are drawn from each memory: uniform or prioritized (proportional, by |TD|)."""
    per_alpha: float = 0.6
    """prioritized only: priority exponent α."""
    per_beta: float = 0.4
    """prioritized only: importance-sampling exponent β."""
    passive: bool = False
    """Also feed the stream to passive FIFO, TDE and KDE memories of `capacity` that the agent
    never learns from (Fig. 4); the passive TDE's errors are recomputed once per episode."""
    trials: int = 30
    """Independent trials (vmapped: all run in one compiled program)."""
    episodes: int = 2000
    """Training episodes per trial; a multiple of `eval_every`."""
    steps: int = 200
    """Steps per episode (200 = 4 s)."""
    eval_every: int = 20
    """Episodes between evaluations (task and generalization performance)."""
    seed: int = 0
    """The one seed every trial's randomness derives from."""
    n_coils: int = 3
    """Coils of the magnetic manipulator (1..4)."""
    substeps: int = 2
    """RK4 sub-steps per control period of the simulator."""
    coil_origin: float = 0.025
    """Position of coil 1 [m]; coil i sits at coil_origin + 0.025 (i - 1). 0.025: paper eq. 9;
    0.0: the authors' code (coil 1 under the start position)."""
    rail_bounce: float = 0.0
    """Speed [m/s] a ball leaves a rail end with, inward. 0: paper text; 0.001: authors' code."""
    rail_penalty: float = 0.0
    """Learner's extra cost for a step that hits a rail end, in eq. 10 units. 0: paper text;
    10 (= 1 in their reward scale): authors' code."""
    reward_scale: float = 1.0
    """Factor on the learner's reward. 1: eq. 10; 0.1: authors' code. Evaluations always report
    eq. 10 reward per step, so results of different scales compare directly."""
    replacement: bool = True
    """True: every batch is drawn with replacement. False: an episode's batches are drawn
    without replacement (each memory's filled slots in a random order, reshuffled only when
    exhausted), as in the authors' code. Uniform sampling only."""
    ddpg: DDPGConfig = dataclasses.field(default_factory=DDPGConfig)
    """DDPG hyper-parameters."""
    exploration: ExplorationConfig = dataclasses.field(default_factory=ExplorationConfig)
    """Exploration noise and its decay."""

    def __post_init__(self) -> None:
        if self.memory not in MEMORY_KINDS:
            raise ValueError(f"unknown memory kind {self.memory!r}; choose one of {MEMORY_KINDS}")
        if self.sampling not in SAMPLING_KINDS:
            raise ValueError(f"unknown sampling {self.sampling!r}; choose one of {SAMPLING_KINDS}")
        for name in ("capacity", "uniform_capacity"):
            require_int(name, getattr(self, name), 1, MAX_CAPACITY)
        for name in ("beta_ramp_episodes", "trials", "episodes"):
            require_int(name, getattr(self, name), 1)
        for name in ("steps", "eval_every", "substeps"):
            require_int(name, getattr(self, name), 1)
        require_int("seed", self.seed, 0)
        require_int("n_coils", self.n_coils, 1, 4)
        if self.episodes % self.eval_every:
            raise ValueError(
                f"episodes ({self.episodes}) must be a multiple of eval_every ({self.eval_every})"
            )
        for name in ("beta", "alpha"):
            require_number(name, getattr(self, name), 0.0, 1.0)
        if self.beta_final is not None:
            require_number("beta_final", self.beta_final, 0.0, 1.0)
        require_positive("kde_c", self.kde_c)
        require_number("per_alpha", self.per_alpha, 0.0)
        require_number("per_beta", self.per_beta, 0.0)
        for name in ("passive", "replacement"):
            if not isinstance(getattr(self, name), bool):
                raise ValueError(f"{name} must be True or False, got {getattr(self, name)!r}")
        if not self.replacement and self.sampling != "uniform":
            raise ValueError("replacement=False draws uniformly; it needs sampling='uniform'")
        _ = self.params  # the physics fields (coil_origin, rail_*, reward_scale) are its checks
        if not isinstance(self.ddpg, DDPGConfig):
            raise ValueError("ddpg must be a DDPGConfig")
        if not isinstance(self.exploration, ExplorationConfig):
            raise ValueError("exploration must be an ExplorationConfig")

    @property
    def params(self) -> MagmanParams:
        """The simulator this config trains on."""
        return MagmanParams(
            n_coils=self.n_coils,
            substeps=self.substeps,
            coil_origin=self.coil_origin,
            rail_bounce=self.rail_bounce,
            rail_penalty=self.rail_penalty,
            reward_scale=self.reward_scale,
        )

    @property
    def evaluations(self) -> int:
        """Number of evaluations per trial: before training and after every `eval_every`."""
        return self.episodes // self.eval_every + 1

    def to_dict(self) -> dict[str, Any]:
        """A JSON-able dict (nested configs as dicts)."""
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> TrainConfig:
        """Inverse of :meth:`to_dict`; ValueError on unknown fields or bad values."""
        if not isinstance(data, dict):
            raise ValueError(f"a TrainConfig must be read from a dict, got {type(data).__name__}")
        data = dict(data)
        known = {f.name for f in dataclasses.fields(cls)}
        unknown = set(data) - known
        if unknown:
            raise ValueError(f"unknown TrainConfig field(s): {sorted(unknown)}")
        for name, kind in (("ddpg", DDPGConfig), ("exploration", ExplorationConfig)):
            if name not in data:
                continue
            if not isinstance(data[name], dict):
                raise ValueError(f"TrainConfig {name} must be a dict of {kind.__name__} fields")
            fields = {f.name for f in dataclasses.fields(kind)}
            if set(data[name]) - fields:
                raise ValueError(
                    f"unknown {kind.__name__} field(s): {sorted(set(data[name]) - fields)}"
                )
            data[name] = kind(
                **{k: tuple(v) if isinstance(v, list) else v for k, v in data[name].items()}
            )
        return cls(**data)
