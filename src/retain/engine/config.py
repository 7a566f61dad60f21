"""Training configuration: one frozen dataclass per concern, every field documented.

``retain train --help`` shows these docstrings; ``TrainConfig`` is also what a results
directory's ``config.json`` holds.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from typing import Any, Literal

from retain._checks import (
    did_you_mean,
    refuse_ignored,
    require_bool,
    require_int,
    require_number,
    require_positive,
)
from retain.agents.ddpg import DDPGConfig
from retain.agents.learner import (
    LEARNER_FIELDS,
    LearnerConfig,
    paper_settings,
    updates_per_episode,
)
from retain.agents.protocol import Agent
from retain.agents.registry import agent_names, build_agent, learner_settings
from retain.agents.registry import agent_options as registered_options
from retain.agents.sac import SACConfig
from retain.agents.td3 import TD3Config
from retain.engine.exploration import ExplorationConfig
from retain.envs.magman import MagmanParams
from retain.envs.pendulum import PendulumParams
from retain.envs.registry import task_names
from retain.envs.registry import task_params as default_params
from retain.envs.task import ControlTask, EpisodicTask, has_model, simulator
from retain.memory.core import MAX_CAPACITY
from retain.memory.hypothetical import Hypothetical
from retain.memory.layout import MemoryLayout, MemorySpec
from retain.memory.policy import (
    RetentionPolicy,
    SamplingPolicy,
    UnknownPolicyError,
    policy_from_dict,
    registered_retention,
    registered_sampling,
)
from retain.memory.rank import Expl, StochasticTDE
from retain.memory.retention import FIFO, KDE, TDE, Full, Reservoir
from retain.memory.sampling import (
    Constant,
    Linear,
    Prioritized,
    RankPrioritized,
    ReplayCorrected,
    Uniform,
)

#: The tasks with a model whose constants are TrainConfig fields (or a task_params object).
MODEL_TASKS: tuple[str, ...] = ("magman", "pendulum")

#: TrainConfig fields that only the Magman task has.
_MAGMAN_FIELDS = ("n_coils", "coil_origin", "rail_bounce", "rail_penalty", "reward_scale")


def _named(config: TrainConfig) -> bool:
    return config.memory != "custom"


#: When each preset field is read, as (which configs, a test of the config): a field set away
#: from its default on a config that never reads it is refused, because the run would silently
#: be another experiment than the one asked for (``--memory fifo --beta 0.5`` trains FIFO).
READ_WHEN: dict[str, tuple[str, Callable[[TrainConfig], bool]]] = {
    "capacity": ("a named memory (not memory='custom')", _named),
    "uniform_capacity": ("memory='dual'", lambda c: c.memory == "dual"),
    "beta": ("memory='dual'", lambda c: c.memory == "dual"),
    "beta_final": ("memory='dual'", lambda c: c.memory == "dual"),
    "beta_ramp_episodes": (
        "memory='dual' with beta_final set",
        lambda c: c.memory == "dual" and c.beta_final is not None,
    ),
    "alpha": ("memory='hypothetical'", lambda c: c.memory == "hypothetical"),
    "synthetic": ("memory='hypothetical'", lambda c: c.memory == "hypothetical"),
    "kde_c": (
        "memory='kde' or 'dual', or passive=True",
        lambda c: c.memory in ("kde", "dual") or (c.passive and _named(c)),
    ),
    "rank_alpha": ("memory='expl' or 'tde-rank'", lambda c: c.memory in ("expl", "tde-rank")),
    "sampling": ("a named memory (not memory='custom')", _named),
    "per_alpha": ("sampling='prioritized'", lambda c: _named(c) and c.sampling == "prioritized"),
    "per_beta": ("sampling='prioritized'", lambda c: _named(c) and c.sampling == "prioritized"),
    "per_rank_alpha": (
        "sampling='rank' or 'rank-is'",
        lambda c: _named(c) and c.sampling in ("rank", "rank-is"),
    ),
    "is_beta": (
        "sampling='rank-is' or 'fis'",
        lambda c: _named(c) and c.sampling in ("rank-is", "fis"),
    ),
    "is_beta_final": (
        "sampling='rank-is' or 'fis'",
        lambda c: _named(c) and c.sampling in ("rank-is", "fis"),
    ),
    "fis_reuse": ("sampling='fis'", lambda c: _named(c) and c.sampling == "fis"),
    "passive": ("a named memory (not memory='custom': its layout has its observers)", _named),
}

#: Field metadata of the inputs of the named layouts (``memory`` presets): once the layout is
#: built, the engine reads it and none of these.
PRESET = {"preset": True}


@dataclasses.dataclass(frozen=True)
class TrainConfig:
    """An agent (DDPG by default) on a control task (the magnetic manipulator by default),
    all trials of one configuration in one program."""

    memory: str = dataclasses.field(default="fifo", metadata=PRESET)
    """A named memory layout. fifo, kde, tde, reservoir, full: one memory of `capacity`; expl,
    tde-rank: one memory with stochastic-rank retention by exploration effect or |TD error|
    (`rank_alpha`; JMLR 2018). dual:
    the paper's method, FIFO D_π of `capacity` + KDE D_U of `uniform_capacity` mixed with
    probability `beta`. hypothetical: FIFO fed uniform synthetic experiences with probability
    `alpha`. custom: the layout given in `memories` (Python API). Any other registered
    retention policy's name (e.g. running-kde, or your own: --import MODULE): one memory of
    `capacity` with that policy's defaults."""
    capacity: int = dataclasses.field(default=2000, metadata=PRESET)
    """Experiences in the (first) memory; 2000 = 10 episodes."""
    uniform_capacity: int = dataclasses.field(default=2000, metadata=PRESET)
    """dual only: experiences in the KDE memory D_U."""
    beta: float = dataclasses.field(default=0.25, metadata=PRESET)
    """dual only: probability that a batch element comes from D_U (the paper's β)."""
    beta_final: float | None = dataclasses.field(default=None, metadata=PRESET)
    """dual only: if set, β rises linearly from `beta` to this over `beta_ramp_episodes`."""
    beta_ramp_episodes: int = dataclasses.field(default=1500, metadata=PRESET)
    """dual only: episodes over which β rises to `beta_final`."""
    alpha: float = dataclasses.field(default=0.5, metadata=PRESET)
    """hypothetical only: probability that an experience is replaced by a uniform synthetic one."""
    synthetic: Literal["S+A", "S", "A"] = dataclasses.field(default="S+A", metadata=PRESET)
    """hypothetical only: what a synthetic experience draws uniformly. S+A: state and action
    (the paper's); S: the state (action: the current policy's); A: the action (state: the
    visited one). Next state and reward come from the true model (JMLR 2018)."""
    kde_c: float | Literal["auto"] = dataclasses.field(default=10.0, metadata=PRESET)
    """KDE kernel constant C (C_d = 2 / C on normalized coordinates); auto: chosen from the
    memory's contents after each episode, so that the median stored experience's neighbours
    weigh as much as itself (docs/memory.md)."""
    rank_alpha: float = dataclasses.field(default=1.2, metadata=PRESET)
    """expl, tde-rank only: rank exponent α (rank i overwritten ∝ (1/i)^α; `steps` segments)."""
    sampling: str = dataclasses.field(default="uniform", metadata=PRESET)
    """How batches are drawn from each memory: uniform; prioritized (proportional, by |TD|);
    rank (rank-based PER, P ∝ (1/rank)^`per_rank_alpha` by |TD|, ranked once per episode and
    stratified over the episode's draws); rank-is (rank with importance weights, exponent
    `is_beta` rising to `is_beta_final`); fis (uniform with FIS weights that undo retention
    bias, `fis_reuse`). The last three: JMLR 2018. Any other registered sampling policy's name
    (--import MODULE): that policy with its defaults."""
    per_alpha: float = dataclasses.field(default=0.6, metadata=PRESET)
    """prioritized only: priority exponent α."""
    per_beta: float = dataclasses.field(default=0.4, metadata=PRESET)
    """prioritized only: importance-sampling exponent β."""
    per_rank_alpha: float = dataclasses.field(default=0.7, metadata=PRESET)
    """rank, rank-is only: rank exponent α."""
    is_beta: float = dataclasses.field(default=0.5, metadata=PRESET)
    """rank-is, fis only: the weights' exponent β in the first episode; it rises linearly."""
    is_beta_final: float = dataclasses.field(default=1.0, metadata=PRESET)
    """rank-is, fis only: the weights' exponent β in the last episode."""
    fis_reuse: float = dataclasses.field(default=8.0, metadata=PRESET)
    """fis only: expected replays of an experience over a FIFO lifetime."""
    passive: bool = dataclasses.field(default=False, metadata=PRESET)
    """Also feed the stream to passive FIFO, TDE and KDE memories of `capacity` that the agent
    never learns from (Fig. 4); the passive TDE's errors are recomputed once per episode."""
    memories: MemoryLayout | None = None
    """custom only: the memories, their mixture and writer (a retain.memory.MemoryLayout); the
    preset fields above (memory to passive) are then refused away from their defaults."""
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
    task: str = "magman"
    """The task: magman (the paper's magnetic manipulator), pendulum (the swing-up of the
    authors' 2018 study), gymnax/Pendulum-v1 or gymnax/MountainCarContinuous-v0 (needs
    retain[gymnax]), brax/inverted_pendulum, brax/inverted_double_pendulum or brax/reacher
    (needs retain[brax]), or a name registered with retain.envs.register_task. Only magman reads the
    Magman fields below (n_coils, coil_origin, rail_bounce, rail_penalty, reward_scale); only
    magman and pendulum read substeps."""
    task_params: Any = None
    """The task's own params (Python API): a params object of the task `task` names, e.g.
    retain.envs.brax_tasks.BraxTask("reacher", backend="generalized") or
    MagmanParams(mass=0.04), so any of its fields can be set; None: the task's defaults (for
    magman and pendulum, built from the fields below, which must then stay at their defaults)."""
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
    agent: str = "ddpg"
    """The learning agent: ddpg (the paper's), td3 or sac, or a name registered with
    retain.agents.registry.register_agent. Each reads its own group of options below."""
    ddpg: DDPGConfig = dataclasses.field(default_factory=DDPGConfig)
    """agent ddpg (and a registered agent that reads it): DDPG's networks, learning rates, γ,
    τ, batches, updates and warm-up; defaults: the 2016 paper's."""
    td3: TD3Config = dataclasses.field(default_factory=TD3Config)
    """agent td3 only: TD3's networks, learning rates, γ, τ, batches, updates, warm-up, policy
    delay and target smoothing; defaults: SB3's (the TD3 paper's)."""
    sac: SACConfig = dataclasses.field(default_factory=SACConfig)
    """agent sac only: SAC's networks, learning rates, γ, τ, batches, updates, warm-up and
    learned temperature; defaults: SB3's."""
    agent_options: Any = None
    """A registered agent's own options: an instance of the options class its registration
    names (retain.agents.registry.register_agent), e.g. a LearnerConfig subclass with a field of
    its own; None: that class's defaults. Studies set a field as "agent_options.FIELD", the
    command line as --agent-option FIELD=VALUE. The built-in agents have none (their groups
    above are theirs)."""
    exploration: ExplorationConfig | None = None
    """Exploration noise and its decay ε_k (SAC reads only ε_k: the scale of its sampling).
    None: the agent's default (AGENT_EXPLORATION: ddpg the paper's OU noise decaying as
    0.998^k; td3 Gaussian σ = 0.1 at a constant scale, the TD3 paper's; sac its own sampling at
    a constant scale)."""

    def __post_init__(self) -> None:
        if isinstance(self.agent, str) and self.agent in agent_names():
            self._resolve_agent_options()
        if self.exploration is None and isinstance(self.agent, str):
            default = AGENT_EXPLORATION.get(self.agent, ExplorationConfig())
            object.__setattr__(self, "exploration", default)
        for kind, value, names in (
            ("memory kind", self.memory, memory_names()),
            ("sampling", self.sampling, sampling_names()),
        ):
            if not isinstance(value, str) or value not in names:
                raise ValueError(
                    f"unknown {kind} {value!r}{did_you_mean(value, names)}; choose one of "
                    f"{names} (or --import the module that registers a policy of that name)"
                )
        for name in ("capacity", "uniform_capacity"):
            require_int(name, getattr(self, name), 1, MAX_CAPACITY)
        for name in ("beta_ramp_episodes", "trials", "episodes"):
            require_int(name, getattr(self, name), 1)
        for name in ("steps", "eval_every", "substeps"):
            require_int(name, getattr(self, name), 1)
        require_int("seed", self.seed, 0)
        require_int("n_coils", self.n_coils, 1, 4)
        if not isinstance(self.task, str) or self.task not in task_names():
            raise ValueError(
                f"unknown task {self.task!r}{did_you_mean(self.task, task_names())}; choose one "
                f"of {list(task_names())}"
            )
        if self.task_params is not None:
            self._check_task_params()
        if self.task not in MODEL_TASKS and self.substeps != 2:
            raise ValueError(
                f"substeps belongs to the magman and pendulum simulators; task={self.task!r} "
                "needs its default (2)"
            )
        if self.task != "magman":
            changed = [
                f.name
                for f in dataclasses.fields(self)
                if f.name in _MAGMAN_FIELDS and getattr(self, f.name) != f.default
            ]
            if changed:
                raise ValueError(
                    f"{', '.join(changed)} belong to the Magman task; task={self.task!r} needs "
                    "their defaults"
                )
        if self.episodes % self.eval_every:
            raise ValueError(
                f"episodes ({self.episodes}) must be a multiple of eval_every ({self.eval_every}); "
                f"set eval_every (--eval-every) to a divisor of {self.episodes}"
            )
        for name in ("beta", "alpha"):
            require_number(name, getattr(self, name), 0.0, 1.0)
        if self.beta_final is not None:
            require_number("beta_final", self.beta_final, 0.0, 1.0)
        if self.kde_c != "auto":
            if isinstance(self.kde_c, str):
                raise ValueError(f"kde_c must be a positive number or 'auto', got {self.kde_c!r}")
            require_positive("kde_c", self.kde_c)
        require_number("rank_alpha", self.rank_alpha, 0.0)
        require_number("per_alpha", self.per_alpha, 0.0)
        require_number("per_beta", self.per_beta, 0.0)
        for name in ("per_rank_alpha", "is_beta", "is_beta_final"):
            require_number(name, getattr(self, name), 0.0)
        require_positive("fis_reuse", self.fis_reuse)
        for name in ("passive", "replacement"):
            require_bool(name, getattr(self, name))
        # after the values' own checks: a bad value is named as bad, not as ignored
        refuse_ignored(self, READ_WHEN, f"memory={self.memory!r}, sampling={self.sampling!r}")
        _ = self.params  # the physics fields (coil_origin, rail_*, reward_scale) are its checks
        if self.memory == "hypothetical" and not has_model(self.params):
            raise ValueError(
                f"memory='hypothetical' simulates synthetic experiences with the task's model; "
                f"task={self.task!r} has none (magman and pendulum do)"
            )
        if self.memory == "custom" and self.memories is None:
            raise ValueError(
                "memory='custom' needs memories= (a retain.memory.MemoryLayout; Python API only)"
            )
        if self.memory != "custom" and self.memories is not None:
            raise ValueError(
                f"memories= (a MemoryLayout) goes with memory='custom', not {self.memory!r}"
            )
        if self.memories is not None and not isinstance(self.memories, MemoryLayout):
            raise ValueError(f"memories must be a MemoryLayout, got {self.memories!r}")
        layout = self.layout
        if not self.replacement and not all(
            isinstance(m.sampler, Uniform) for m in layout.memories
        ):
            raise ValueError("replacement=False draws uniformly; it needs sampling='uniform'")
        for name, kind in OPTION_GROUPS.items():
            if not isinstance(getattr(self, name), kind):
                raise ValueError(f"{name} must be a {kind.__name__}")
        if not isinstance(self.agent, str) or self.agent not in agent_names():
            raise ValueError(
                f"unknown agent {self.agent!r}{did_you_mean(self.agent, agent_names())}; choose "
                f"one of {list(agent_names())}"
            )
        settings = self.learner_settings
        for name in AGENT_GROUPS:
            group = getattr(self, name)
            if group is not settings and group != OPTION_GROUPS[name]():
                raise ValueError(
                    f"{name} options are read only with agent={name!r}; agent={self.agent!r} "
                    f"would ignore them (leave {name} at its defaults)"
                )
        if not self.learner.deterministic:
            process = {"process", "theta", "sigma", "dt", "walk_decay", "walk_scale"}
            base = ExplorationConfig()
            changed = sorted(n for n in process if getattr(self.exploration, n) != getattr(base, n))
            if changed:
                raise ValueError(
                    f"agent={self.agent!r} samples its own exploring actions and reads only "
                    f"the schedule ε_k; it would ignore exploration {', '.join(changed)}"
                )

    def _resolve_agent_options(self) -> None:
        """``agent_options`` checked against the agent's options class, None replaced by its
        defaults; ValueError naming the agent if it has none or they are of another class."""
        kind = registered_options(self.agent)
        if kind is None:
            if self.agent_options is not None:
                raise ValueError(
                    f"agent {self.agent!r} has no options of its own; agent_options must stay "
                    "None (its settings are its group's)"
                )
            return
        if self.agent_options is None:
            object.__setattr__(self, "agent_options", kind())
        elif type(self.agent_options) is not kind:
            raise ValueError(
                f"agent_options of agent {self.agent!r} must be a {kind.__name__}, got "
                f"{type(self.agent_options).__name__}"
            )

    def _check_task_params(self) -> None:
        """ValueError unless ``task_params`` is a hashable task of ``task``'s kind, and the
        flat task fields (which it replaces) are at their defaults."""
        params = self.task_params
        if not has_model(params) and not isinstance(params, EpisodicTask):
            raise ValueError(
                f"task_params must be a task's params (a ControlTask or an EpisodicTask), "
                f"got {type(params).__name__}"
            )
        if type(params) is not type(default_params(self.task)) or params.name != self.task:
            raise ValueError(
                f"task_params is a {type(params).__name__} named {params.name!r}, not params "
                f"of task={self.task!r}"
            )
        try:
            hash(params)
        except TypeError as error:
            raise ValueError(
                f"task_params must be hashable (a frozen dataclass): {error}"
            ) from None
        flat = [
            f.name
            for f in dataclasses.fields(self)
            if f.name in (*_MAGMAN_FIELDS, "substeps") and getattr(self, f.name) != f.default
        ]
        if flat:
            raise ValueError(
                f"{', '.join(flat)} and task_params both set the task; set "
                f"{'them' if len(flat) > 1 else 'it'} on task_params"
            )

    def label(self, memories: str) -> str:
        """``memories`` (a memory's name) as progress and summaries name a run: with the agent
        first unless it is the paper's DDPG (e.g. "fifo", "td3 dual")."""
        return memories if self.agent == "ddpg" else f"{self.agent} {memories}"

    @property
    def learner(self) -> Agent:
        """The agent this config trains: ``agent``'s registered builder applied to it."""
        return build_agent(self.agent, self)

    @property
    def learner_settings(self) -> LearnerConfig:
        """The agent's learner settings (its own group: batch size, updates per episode,
        warm-up), which the engine reads."""
        return learner_settings(self.agent, self)

    @property
    def updates_per_episode(self) -> int:
        """Gradient steps after each episode: the agent's, or one per step (``steps``)."""
        return updates_per_episode(self.learner_settings, self.steps)

    @property
    def params(self) -> ControlTask | EpisodicTask:
        """The task this config trains on: ``task_params`` if given, else MagmanParams and
        PendulumParams from this config's fields, any other registered task with its default
        params."""
        if self.task_params is not None:
            return self.task_params
        if self.task not in MODEL_TASKS:
            return default_params(self.task)
        if self.task == "pendulum":
            return PendulumParams(substeps=self.substeps)
        return MagmanParams(
            n_coils=self.n_coils,
            substeps=self.substeps,
            coil_origin=self.coil_origin,
            rail_bounce=self.rail_bounce,
            rail_penalty=self.rail_penalty,
            reward_scale=self.reward_scale,
        )

    @property
    def layout(self) -> MemoryLayout:
        """The memories this config learns from: ``memories``, or the named layout ``memory``
        built from the preset fields."""
        if self.memories is not None:
            return self.memories
        return MEMORY_PRESETS.get(self.memory, _single(_registered_retention))(self)

    def explicit(self, layout: MemoryLayout | None = None) -> TrainConfig:
        """This config with ``layout`` (default: its own :attr:`layout`) given explicitly
        (memory="custom") and the preset fields that built it back at their defaults (a
        custom config refuses them): the same run, as a layout."""
        presets = {f.name: f.default for f in dataclasses.fields(self) if f.metadata.get("preset")}
        layout = self.layout if layout is None else layout
        return dataclasses.replace(self, **{**presets, "memory": "custom", "memories": layout})

    @property
    def evaluations(self) -> int:
        """Number of evaluations per trial: before training and after every `eval_every`."""
        return self.episodes // self.eval_every + 1

    def to_dict(self) -> dict[str, Any]:
        """A JSON-able dict of every field (nested configs as dicts; a custom layout's policies
        must be registered), with the format's version (:data:`CONFIG_VERSION`)."""
        data: dict[str, Any] = {"format": CONFIG_FORMAT, "version": CONFIG_VERSION}
        for f in dataclasses.fields(self):
            value = getattr(self, f.name)
            if f.name == "memories":
                data[f.name] = None if value is None else value.to_dict()
            elif value is not None and (f.name == "task_params" or dataclasses.is_dataclass(value)):
                data[f.name] = dataclasses.asdict(value)
            else:
                data[f.name] = value
        return data

    @staticmethod
    def require_known_policies(data: dict[str, Any]) -> None:
        """UnknownPolicyError if a stored config dict's ``memory`` or ``sampling`` names a
        policy this process does not know: one registered by a module it has not imported (the
        file is fine), rather than a bad value."""
        for field, kind, names in (
            ("memory", "retention", memory_names()),
            ("sampling", "sampling", sampling_names()),
        ):
            value = data.get(field) if isinstance(data, dict) else None
            if isinstance(value, str) and value not in names:
                raise UnknownPolicyError(kind, value, None, list(names))

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> TrainConfig:
        """Inverse of :meth:`to_dict`, also of the dicts of earlier versions (converted by
        :func:`upgrade_config_dict`); ValueError on unknown fields or bad values."""
        if not isinstance(data, dict):
            raise ValueError(f"a TrainConfig must be read from a dict, got {type(data).__name__}")
        data = upgrade_config_dict(data)
        known = {f.name for f in dataclasses.fields(cls)}
        unknown = set(data) - known
        if unknown:
            raise ValueError(f"unknown TrainConfig field(s): {sorted(unknown)}")
        for name, kind in OPTION_GROUPS.items():
            if data.get(name) is not None:
                data[name] = _from_fields(kind, data[name], f"TrainConfig {name}")
        if data.get("agent_options") is not None:
            agent = data.get("agent", "ddpg")
            if not isinstance(agent, str) or agent not in agent_names():
                raise ValueError(
                    f"unknown agent {agent!r}; choose one of {list(agent_names())} (or "
                    "--import the module that registers it)"
                )
            kind = registered_options(agent)
            if kind is not None:  # else the config refuses them (_resolve_agent_options)
                data["agent_options"] = _from_fields(
                    kind, data["agent_options"], f"{agent} options"
                )
        if data.get("task_params") is not None:
            data["task_params"] = _task_params_from_dict(
                data.get("task", "magman"), data["task_params"]
            )
        if data.get("memories") is not None:
            # the writer's simulator is this config's simulator: build the rest first
            physics = cls(**{**data, "memory": "fifo", "memories": None})
            simulate = simulator(physics.params) if has_model(physics.params) else None
            data["memories"] = MemoryLayout.from_dict(data["memories"], simulate)
        return cls(**data)


#: What a config dict says it is (``format``), and the version of its fields (``version``).
CONFIG_FORMAT = "retain.train-config"
#: 2: every agent has its own learner settings (td3 and sac no longer read ddpg's), and every
#: field is written. 1 (a dict without ``format``): td3 and sac read the ddpg group's
#: networks, learning rates, γ, τ and batches; fields added later were left out at defaults.
CONFIG_VERSION = 2


def upgrade_config_dict(data: dict[str, Any]) -> dict[str, Any]:
    """A copy of a config dict of any version as version :data:`CONFIG_VERSION` fields (its
    ``format`` and ``version`` keys removed): a version-1 td3 or sac config gets the ddpg
    group's learner settings as its own, with no warm-up (the run it describes had none).
    ValueError on another format or an unknown version."""
    data = dict(data)
    if "format" not in data and "version" not in data:
        version = 1
    else:
        if data.pop("format", None) != CONFIG_FORMAT:
            raise ValueError(f"not a TrainConfig dict: its format is not {CONFIG_FORMAT!r}")
        version = data.pop("version", None)
        if version not in (1, CONFIG_VERSION):
            raise ValueError(
                f"a TrainConfig dict of version {version!r}; this retain reads versions 1 to "
                f"{CONFIG_VERSION}: update retain to read it"
            )
    if version == 1 and data.get("agent") in ("td3", "sac"):
        shared = data.get("ddpg") or {}
        if not isinstance(shared, dict):
            raise ValueError("TrainConfig ddpg must be a dict of DDPGConfig fields")
        paper = {name: getattr(LearnerConfig(), name) for name in LEARNER_FIELDS}
        own = data.get(data["agent"]) or {}
        if not isinstance(own, dict):
            raise ValueError(f"TrainConfig {data['agent']} must be a dict of its fields")
        data[data["agent"]] = {**paper, **shared, **own}
        data.pop("ddpg", None)  # the defaults: a td3 or sac config leaves it unread
    return data


def _task_params_from_dict(task: Any, fields: Any) -> Any:
    """The params object of task ``task`` with ``fields`` (as :meth:`TrainConfig.to_dict`
    wrote them: a dict, tuples as lists); ValueError naming what is wrong."""
    if not isinstance(task, str) or task not in task_names():
        raise ValueError(f"unknown task {task!r}; choose one of {list(task_names())}")
    kind = type(default_params(task))
    if not dataclasses.is_dataclass(kind):
        raise ValueError(f"task_params of task {task!r} must be a dict of {kind.__name__} fields")
    return _from_fields(kind, fields, f"task_params of task {task!r}")


def _from_fields(kind: type, fields: Any, what: str) -> Any:
    """The dataclass ``kind`` from ``fields`` as JSON holds them (a dict, tuples as lists);
    ValueError naming ``what`` if it is not a dict, or naming its unknown fields."""
    if not isinstance(fields, dict):
        raise ValueError(f"{what} must be a dict of {kind.__name__} fields")
    known = {f.name for f in dataclasses.fields(kind)}
    if set(fields) - known:
        raise ValueError(f"unknown {kind.__name__} field(s): {sorted(set(fields) - known)}")
    return kind(**{k: tuple(v) if isinstance(v, list) else v for k, v in fields.items()})


def _default(field: dataclasses.Field) -> Any:
    """A dataclass field's default value."""
    if field.default_factory is not dataclasses.MISSING:
        return field.default_factory()
    return field.default


#: TrainConfig's nested option groups and their classes (each field of a group is "group.name"
#: in the engine's tables of what a stage reads).
OPTION_GROUPS: dict[str, type] = {
    "ddpg": DDPGConfig,
    "td3": TD3Config,
    "sac": SACConfig,
    "exploration": ExplorationConfig,
}
#: The groups of the built-in agents' own settings (each a LearnerConfig).
AGENT_GROUPS: tuple[str, ...] = ("ddpg", "td3", "sac")


def paper_learner(agent: str, **options: Any) -> dict[str, LearnerConfig]:
    """``{group: settings}``: agent ``agent``'s group (its own for td3 and sac, ddpg for any
    other) with the 2016 paper's learner settings and ``options`` (e.g. updates_per_episode):
    the learner the paper-settings benchmark ran every agent with. A TrainConfig's keywords."""
    group = agent if agent in AGENT_GROUPS else "ddpg"
    return {group: paper_settings(OPTION_GROUPS[group], **options)}


#: Each agent's exploration when a config gives none (a registered agent not listed here: the
#: paper's, ExplorationConfig()). td3: the TD3 paper's N(0, 0.1²) at a constant scale; sac: its
#: own sampling at a constant scale (SB3 explores so); ddpg: the paper's decaying OU noise.
AGENT_EXPLORATION: dict[str, ExplorationConfig] = {
    "ddpg": ExplorationConfig(),
    "td3": ExplorationConfig(process="gaussian", sigma=0.1, decay=1.0),
    "sac": ExplorationConfig(decay=1.0),
}


# ----------------------------------------------------------------------- named layouts


def _rank(importance: bool) -> Callable[[TrainConfig], SamplingPolicy]:
    def build(config: TrainConfig) -> SamplingPolicy:
        return RankPrioritized(
            alpha=config.per_rank_alpha,
            importance=importance,
            beta=config.is_beta,
            beta_final=config.is_beta_final,
        )

    return build


def _replay_corrected(config: TrainConfig) -> SamplingPolicy:
    return ReplayCorrected(
        reuse=config.fis_reuse,
        steps_per_episode=config.steps,
        beta=config.is_beta,
        beta_final=config.is_beta_final,
    )


#: The named samplers of ``TrainConfig.sampling``, built from the config's preset fields; any
#: other registered sampling policy's name builds that policy with its defaults.
SAMPLER_PRESETS: dict[str, Callable[[TrainConfig], SamplingPolicy]] = {
    "uniform": lambda config: Uniform(),
    "prioritized": lambda config: Prioritized(alpha=config.per_alpha, beta=config.per_beta),
    "rank": _rank(importance=False),
    "rank-is": _rank(importance=True),
    "fis": _replay_corrected,
}


def _default_policy(kind: str, name: str) -> Any:
    """The registered ``kind`` policy ``name`` with its default fields (as config.json would
    describe it: its name alone); ValueError if a field has no default."""
    try:
        return policy_from_dict({"name": name}, kind)
    except ValueError as error:
        raise ValueError(
            f"{error}; a policy whose fields have no defaults goes in a MemoryLayout "
            "(memory='custom', memories=...)"
        ) from error


def _registered_retention(config: TrainConfig) -> RetentionPolicy:
    return _default_policy("retention", config.memory)


def _sampler(config: TrainConfig) -> SamplingPolicy:
    preset = SAMPLER_PRESETS.get(config.sampling)
    if preset is not None:
        return preset(config)
    return _default_policy("sampling", config.sampling)


def _kde(config: TrainConfig) -> KDE:
    params = config.params
    return KDE.from_box(params.state_box + params.action_box, C=config.kde_c)


def _observers(config: TrainConfig) -> tuple[MemorySpec, ...]:
    if not config.passive:
        return ()
    return tuple(MemorySpec(r, config.capacity) for r in (FIFO(), TDE(), _kde(config)))


def _single(retention: Callable[[TrainConfig], RetentionPolicy]) -> Callable:
    def build(config: TrainConfig) -> MemoryLayout:
        memory = MemorySpec(retention(config), config.capacity, _sampler(config))
        return MemoryLayout((memory,), observers=_observers(config))

    return build


def _dual(config: TrainConfig) -> MemoryLayout:
    sampler = _sampler(config)
    if config.beta_final is None:
        mixture = Constant(config.beta)
    else:
        mixture = Linear(config.beta, config.beta_final, config.beta_ramp_episodes)
    return MemoryLayout(
        (
            MemorySpec(FIFO(), config.capacity, sampler),
            MemorySpec(_kde(config), config.uniform_capacity, sampler),
        ),
        mixture=mixture,
        observers=_observers(config),
    )


def _hypothetical(config: TrainConfig) -> MemoryLayout:
    params = config.params
    writer = Hypothetical(
        alpha=config.alpha,
        state_box=params.state_box,
        action_box=params.action_box,
        simulate=simulator(params),
        synthetic=config.synthetic,
    )
    memory = MemorySpec(FIFO(), config.capacity, _sampler(config))
    return MemoryLayout((memory,), writer=writer, observers=_observers(config))


#: The named layouts of ``TrainConfig.memory``, built from the config's preset fields.
MEMORY_PRESETS: dict[str, Callable[[TrainConfig], MemoryLayout]] = {
    "fifo": _single(lambda config: FIFO()),
    "kde": _single(_kde),
    "tde": _single(lambda config: TDE()),
    "expl": _single(lambda config: Expl(config.rank_alpha, config.steps)),
    "tde-rank": _single(lambda config: StochasticTDE(config.rank_alpha, config.steps)),
    "reservoir": _single(lambda config: Reservoir()),
    "full": _single(lambda config: Full()),
    "dual": _dual,
    "hypothetical": _hypothetical,
}

#: The memory presets' names, ``custom`` included (the presets that built-in code knows).
MEMORY_KINDS: tuple[str, ...] = (*MEMORY_PRESETS, "custom")
#: The sampler presets' names.
SAMPLING_KINDS: tuple[str, ...] = tuple(SAMPLER_PRESETS)


def memory_names() -> tuple[str, ...]:
    """Every value ``TrainConfig.memory`` takes now: the presets, ``custom``, and the names of
    the registered retention policies (a registered one builds one memory of ``capacity``)."""
    return (*MEMORY_KINDS, *(n for n in registered_retention() if n not in MEMORY_KINDS))


def sampling_names() -> tuple[str, ...]:
    """Every value ``TrainConfig.sampling`` takes now: the presets and the names of the
    registered sampling policies."""
    return (*SAMPLING_KINDS, *(n for n in registered_sampling() if n not in SAMPLING_KINDS))
