"""Which memory for my problem: tasks × agents × exploration regimes × memories, one study.

Every *cell* is one (task, agent, regime, memory) configuration, trained at a *scale* and run as
the same resumable (run, trial batch) jobs as ``retain reproduce`` (:mod:`.sweep`: workers,
Ray, resume after a kill). The report (:mod:`.benchmark_report`) puts every task on one
normalized scale and aggregates over tasks as rliable recommends.

* **Memories** (:data:`MEMORIES`) have the same total capacity C, except FULL (every
  experience of the run): FIFO; FIFO + KDE (D_π and D_U of C/2 each) with β = 0.25, 0.5 and the
  β 0.25 → 0.75 ramp over the exploring episodes; KDE-only; Expl(0.5) (exploration-effect
  stochastic rank, JMLR 2018); Reservoir; FULL. A memory that keeps eq. 7's kernel takes
  another width as a suffix (:func:`memory_spec`): ``dual-b0.25-c3``, ``kde-cauto``.
* **Regimes** (:data:`REGIMES`): ``decay``, exploration ε_k falling linearly from 1 to 0 at
  60% of training and 0 after (the paper's premise: the robot stops exploring);
  ``persistent``, ε_k = 1 throughout (the usual benchmark setting); ``small-memory``, the
  decaying regime with C/4.
* **Exploration per agent**: DDPG the paper's OU noise (σ = 0.2), TD3 its own Gaussian noise
  (σ = 0.1), SAC its own sampling scaled by ε_k (:mod:`retain.engine.exploration`).

The regimes differ only in the schedule's values, which the engine takes as program inputs: a
(task, agent, memory layout) compiles once for every regime (:mod:`retain.engine.programs`).
"""

from __future__ import annotations

import dataclasses
import itertools
import math
import os
import re
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any, Literal

import numpy as np

from retain._checks import require_int
from retain.agents.registry import agent_names
from retain.engine.config import TrainConfig, paper_learner
from retain.engine.exploration import ExplorationConfig
from retain.engine.results import estimate_result_bytes
from retain.engine.tuned import tuned_config
from retain.envs.registry import task_names
from retain.envs.task import has_model
from retain.experiments.cost import CostModel, cost_model
from retain.experiments.figures import Run
from retain.experiments.sweep import Backend, Job, execute_jobs, reference_tasks
from retain.memory.core import MAX_CAPACITY
from retain.persist import read_checked, write_json

__all__ = [
    "AGENTS",
    "BENCHMARK_SCALES",
    "LEARNERS",
    "MEMORIES",
    "REGIMES",
    "TASKS",
    "TUNED_SCALES",
    "BenchmarkScale",
    "Cell",
    "cell_seconds",
    "cells",
    "compile_seconds",
    "estimate_seconds",
    "execute_benchmark",
    "jobs_of",
    "memory_label",
    "memory_spec",
    "program_of",
    "stored_benchmark",
]

BENCHMARK_FORMAT = "retain.benchmark"
BENCHMARK_VERSION = 1

#: The built-in tasks: the paper's two and those the gymnax and Brax adapters support.
TASKS: tuple[str, ...] = (
    "magman",
    "pendulum",
    "gymnax/Pendulum-v1",
    "gymnax/MountainCarContinuous-v0",
    "brax/inverted_pendulum",
    "brax/inverted_double_pendulum",
    "brax/reacher",
)
AGENTS: tuple[str, ...] = ("ddpg", "td3", "sac")

#: The FIFO baseline every comparison is against, and the paper's method ("FIFO + KDE").
BASELINE = "fifo"
PAPER_METHOD = "dual-b0.25"


#: Memories by name: (label, overrides from (capacity C, every experience of the run T,
#: exploring episodes E)). Equal total capacity C but FULL.
def _dual(c: int, **extra: Any) -> dict[str, Any]:
    """FIFO D_π + KDE D_U splitting the capacity ``c``, with ``extra`` overrides."""
    return {"memory": "dual", "capacity": c // 2, "uniform_capacity": c - c // 2, **extra}


MEMORIES: dict[str, tuple[str, Callable[[int, int, int], dict[str, Any]]]] = {
    "fifo": ("FIFO", lambda c, t, e: {"memory": "fifo", "capacity": c}),
    "dual-b0.25": ("FIFO + KDE, β = 0.25", lambda c, t, e: _dual(c)),
    "dual-b0.5": ("FIFO + KDE, β = 0.5", lambda c, t, e: _dual(c, beta=0.5)),
    "dual-b0.25-0.75": (
        "FIFO + KDE, β 0.25 → 0.75",
        lambda c, t, e: _dual(c, beta_final=0.75, beta_ramp_episodes=e),
    ),
    "kde": ("KDE only", lambda c, t, e: {"memory": "kde", "capacity": c}),
    "expl-0.5": (
        "Expl(0.5)",
        lambda c, t, e: {"memory": "expl", "rank_alpha": 0.5, "capacity": c},
    ),
    "reservoir": ("Reservoir", lambda c, t, e: {"memory": "reservoir", "capacity": c}),
    "full": ("FULL (every experience)", lambda c, t, e: {"memory": "full", "capacity": t}),
}

#: The kernel constant of a KDE memory without a width suffix (TrainConfig's).
DEFAULT_KDE_C = next(f.default for f in dataclasses.fields(TrainConfig) if f.name == "kde_c")
#: A memory's name with a kernel width: a name of :data:`MEMORIES`, then ``-c`` and C (a number
#: or "auto", chosen from the data).
KERNEL_SUFFIX = re.compile(r"^(?P<memory>.+)-c(?P<C>auto|[0-9]+(?:\.[0-9]+)?)$")


def memory_spec(name: str) -> tuple[str, Callable[[int, int, int], dict[str, Any]]]:
    """(label, overrides from (C, T, E)) of the memory ``name``: one of :data:`MEMORIES`, or
    one of those with a kernel width (``dual-b0.25-c3``: its overrides with ``kde_c=3``).
    ValueError on an unknown name, or on a width equal to the default (that is the plain name);
    a memory that keeps no kernel refuses a width when its cell's config is built."""
    if name in MEMORIES:
        return MEMORIES[name]
    match = KERNEL_SUFFIX.match(name)
    if match is None or match["memory"] not in MEMORIES:
        raise ValueError(
            f"unknown memory {name!r}; choose from {list(MEMORIES)}, or one of them with a "
            "kernel width as a suffix (dual-b0.25-c3, kde-cauto)"
        )
    label, overrides = MEMORIES[match["memory"]]
    C: float | str = "auto" if match["C"] == "auto" else float(match["C"])
    if C == DEFAULT_KDE_C:
        raise ValueError(
            f"memory {name!r} is {match['memory']!r}: C = {DEFAULT_KDE_C:g} is the default width"
        )
    if C == 0.0:
        raise ValueError(f"memory {name!r}: the kernel constant C must be positive")
    canonical = "auto" if C == "auto" else np.format_float_positional(C, trim="-")
    if match["C"] != canonical:  # one name per config: its jobs' directories are named so
        raise ValueError(
            f"memory {name!r}: write its width as {match['memory']}-c{canonical} (one name for "
            "one kernel width)"
        )
    return f"{label}, C = {match['C']}", lambda c, t, e: {**overrides(c, t, e), "kde_c": C}


def memory_label(name: str) -> str:
    """The label tables give memory ``name`` (:func:`memory_spec`)."""
    return memory_spec(name)[0]


#: Regimes by name: (label, capacity factor, whether exploration decays to zero).
REGIMES: dict[str, tuple[str, float, bool]] = {
    "decay": ("ε 1 → 0 at 60%, then none", 1.0, True),
    "persistent": ("ε = 1 throughout", 1.0, False),
    "small-memory": ("ε 1 → 0 at 60%, memory C/4", 0.25, True),
}
#: Share of training during which a decaying regime explores.
EXPLORING_SHARE = 0.6


#: The learner settings a benchmark trains its agents with (``--learner``).
LEARNERS: dict[str, str] = {
    "paper": (
        "every agent with the 2016 paper's DDPG learner settings (50-50 networks, batch 16, γ 0.95)"
    ),
    "tuned": (
        "each agent with its tuned entry for the task (tuned.toml) or, for an untuned pair, "
        "its own defaults (TD3 and SAC: SB3's, batch 256 and one update per step)"
    ),
}


@dataclasses.dataclass(frozen=True)
class BenchmarkScale:
    """How big a benchmark is: which cells, how long each trains, with which learners."""

    tasks: tuple[str, ...]
    agents: tuple[str, ...]
    memories: tuple[str, ...]
    regimes: tuple[str, ...]
    small_memories: tuple[str, ...]
    """The memories run in the small-memory regime (a subset of ``memories``)."""
    trials: int
    episodes: int
    """Episodes of a task without its own entry in ``budgets``."""
    eval_every: int
    steps: int
    updates_per_episode: int | None
    """paper learners: gradient steps after each episode; tuned: None (each agent's own)."""
    capacity: int
    """C: every memory's total capacity (FULL's: every experience of the run), unless
    ``capacity_fraction`` sets it per task."""
    trial_batch: int
    learner: str = "paper"
    """A name of :data:`LEARNERS`."""
    capacity_fraction: float | None = None
    """If set, C of each task is this share of its run's experiences (episodes × steps)."""
    budgets: tuple[tuple[str, int, int, int], ...] = ()
    """(task, episodes, steps, eval_every) of the tasks whose run length is their own (chosen
    from the learners' curves on that task); the others run the scale's."""
    left_out: tuple[tuple[str, str], ...] = ()
    """(task, agent) pairs the scale does not run (docs/benchmark.md says why)."""
    persistent_memories: tuple[str, ...] | None = None
    """The memories run in the persistent regime (a subset of ``memories``; None: all)."""

    def __post_init__(self) -> None:
        if self.learner not in LEARNERS:
            raise ValueError(f"unknown learner {self.learner!r}; choose from {list(LEARNERS)}")
        if (self.updates_per_episode is None) != (self.learner == "tuned"):
            raise ValueError(
                "updates_per_episode is the paper learners' (an int); tuned learners take "
                "their own (None)"
            )
        if self.capacity_fraction is not None and not 0.0 < self.capacity_fraction <= 1.0:
            raise ValueError(
                f"capacity_fraction must lie in (0, 1], got {self.capacity_fraction!r}"
            )
        for task in self.tasks:
            episodes, _, eval_every = self.budget(task)
            if episodes % eval_every:
                raise ValueError(
                    f"{task}: episodes ({episodes}) must be a multiple of eval_every ({eval_every})"
                )

    def regime_memories(self, regime: str) -> tuple[str, ...]:
        """The memories run in ``regime``."""
        if regime == "small-memory":
            return self.small_memories
        if regime == "persistent" and self.persistent_memories is not None:
            return self.persistent_memories
        return self.memories

    def budget(self, task: str) -> tuple[int, int, int]:
        """(episodes, steps per episode, eval_every) of ``task``'s runs."""
        for name, episodes, steps, eval_every in self.budgets:
            if name == task:
                return episodes, steps, eval_every
        return self.episodes, self.steps, self.eval_every

    def memory_capacity(self, task: str) -> int:
        """C on ``task``: ``capacity``, or ``capacity_fraction`` of the run's experiences."""
        if self.capacity_fraction is None:
            return self.capacity
        episodes, steps, _ = self.budget(task)
        return max(2, round(self.capacity_fraction * episodes * steps))

    def regime_capacity(self, task: str, regime: str) -> int:
        """C of ``regime``'s memories on ``task``: its share of :meth:`memory_capacity`."""
        return max(2, round(self.memory_capacity(task) * REGIMES[regime][1]))

    def to_dict(self) -> dict[str, Any]:
        """The JSON form ``benchmark.json`` records (tuples as lists)."""
        fields = dataclasses.asdict(self)
        nested = ("budgets", "left_out")
        return {
            k: [list(b) for b in v] if k in nested else list(v) if isinstance(v, tuple) else v
            for k, v in fields.items()
        }

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> BenchmarkScale:
        """Inverse of :meth:`to_dict`, also of records written before the learner axis (which
        were paper-learner scales); TypeError or ValueError on a damaged record."""
        fields = {k: tuple(v) if isinstance(v, list) else v for k, v in data.items()}
        for name in ("budgets", "left_out"):
            fields[name] = tuple(tuple(b) for b in fields.get(name, ()))
        return cls(**fields)


BENCHMARK_SCALES: dict[str, BenchmarkScale] = {
    # tests: two tasks, one agent, two memories, two regimes (4 programs, 8 cells)
    "smoke": BenchmarkScale(
        tasks=("magman", "pendulum"),
        agents=("ddpg",),
        memories=("fifo", "dual-b0.25"),
        regimes=("decay", "persistent"),
        small_memories=(),
        trials=2,
        episodes=6,
        eval_every=2,
        steps=40,
        updates_per_episode=10,
        capacity=100,
        trial_batch=2,
    ),
    # under an hour on a 2-core machine with --workers 2 (docs/benchmark.md: how it was chosen)
    "quick": BenchmarkScale(
        tasks=("magman", "pendulum", "gymnax/Pendulum-v1"),
        agents=AGENTS,
        memories=tuple(MEMORIES),
        regimes=("decay", "persistent", "small-memory"),
        small_memories=("fifo", "dual-b0.25"),
        trials=10,
        episodes=300,
        eval_every=10,
        steps=200,
        updates_per_episode=50,
        capacity=2000,
        trial_batch=10,
    ),
    # for Ray or a GPU: every task, agent, memory and regime (its cost is printed first)
    "full": BenchmarkScale(
        tasks=TASKS,
        agents=AGENTS,
        memories=tuple(MEMORIES),
        regimes=tuple(REGIMES),
        small_memories=tuple(MEMORIES),
        trials=10,
        episodes=500,
        eval_every=20,
        steps=200,
        updates_per_episode=100,
        capacity=20_000,
        trial_batch=10,
    ),
}


#: The runs of the tuned scales: 20,000 steps (the zoo's budget on Pendulum-v1; Magman's
#: learners' curves), MountainCar the zoo's 50,000 steps; memories a tenth of the run.
_TUNED_RUNS: dict[str, Any] = {
    "episodes": 100,
    "eval_every": 10,
    "steps": 200,
    "budgets": (("gymnax/MountainCarContinuous-v0", 50, 1000, 5),),
    "updates_per_episode": None,
    "learner": "tuned",
    "capacity": 2000,
    "capacity_fraction": 0.1,
}

#: The scales with tuned learners (``--learner tuned``): each agent's own settings, one update
#: per environment step, so a cell costs far more than at paper settings (docs/benchmark.md:
#: the measured cost per cell and how the quick scale was cut to fit).
TUNED_SCALES: dict[str, BenchmarkScale] = {
    # tests: one task, one agent, two memories, two regimes (2 programs, 4 cells)
    "smoke": BenchmarkScale(
        tasks=("pendulum",),
        agents=("sac",),
        memories=("fifo", "dual-b0.25"),
        regimes=("decay", "persistent"),
        small_memories=(),
        trials=2,
        episodes=4,
        eval_every=2,
        steps=40,
        updates_per_episode=None,
        capacity=40,
        trial_batch=2,
        learner="tuned",
        capacity_fraction=0.25,
    ),
    # about 3.6 h on 2 cores with --workers 2 (docs/benchmark.md: the cost per cell, the cut)
    "quick": BenchmarkScale(
        tasks=("gymnax/Pendulum-v1", "magman", "gymnax/MountainCarContinuous-v0"),
        agents=("td3", "sac"),
        memories=("fifo", "dual-b0.25", "full"),
        regimes=("decay", "persistent", "small-memory"),
        small_memories=("fifo", "dual-b0.25"),
        trials=5,
        trial_batch=5,
        left_out=(("gymnax/MountainCarContinuous-v0", "td3"),),
        persistent_memories=("fifo",),  # the learners' check: FIFO's score under persistent ε
        **_TUNED_RUNS,
    ),
    "full": BenchmarkScale(
        tasks=TASKS,
        agents=AGENTS,
        memories=tuple(MEMORIES),
        regimes=tuple(REGIMES),
        small_memories=tuple(MEMORIES),
        trials=10,
        trial_batch=10,
        **_TUNED_RUNS,
    ),
}


def scales(learner: str) -> dict[str, BenchmarkScale]:
    """The named scales of ``learner`` (paper: :data:`BENCHMARK_SCALES`; tuned:
    :data:`TUNED_SCALES`); ValueError on an unknown learner."""
    if learner not in LEARNERS:
        raise ValueError(f"unknown learner {learner!r}; choose from {list(LEARNERS)}")
    return BENCHMARK_SCALES if learner == "paper" else TUNED_SCALES


@dataclasses.dataclass(frozen=True)
class Cell:
    """One configuration of the benchmark."""

    task: str
    agent: str
    regime: str
    memory: str
    run: Run

    @property
    def group(self) -> str:
        """task.agent.regime: the cell's variant, a file-safe name."""
        return f"{slug(self.task)}.{self.agent}.{self.regime}"


def slug(task: str) -> str:
    """A task name as a file-safe name (gymnax/Pendulum-v1 -> gymnax-Pendulum-v1)."""
    return re.sub(r"[^A-Za-z0-9._+-]", "-", task)


def _schedule(regime: str, episodes: int) -> dict[str, Any]:
    """The regime's schedule ε_k over ``episodes``, as ExplorationConfig fields."""
    decays = REGIMES[regime][2]
    stop = max(1, round(EXPLORING_SHARE * episodes))
    return {
        "schedule": "linear",
        "epsilon0": 1.0,
        "floor": 0.0,
        "slope": 1.0 / stop if decays else 0.0,
        "stop_episode": stop if decays else None,
    }


def exploration(agent: str, regime: str, episodes: int) -> ExplorationConfig:
    """The regime's schedule ε_k with the agent's own noise process (paper learners)."""
    schedule = _schedule(regime, episodes)
    if agent == "td3":
        schedule.update(process="gaussian", sigma=0.1)
    return ExplorationConfig(**schedule)


def _require_subset(kind: str, chosen: tuple[str, ...], known: tuple[str, ...]) -> None:
    unknown = [name for name in chosen if name not in known]
    if unknown:
        raise ValueError(f"unknown {kind} {unknown}; choose from {list(known)}")
    if not chosen:
        raise ValueError(f"choose at least one of the {kind}")


def choose(
    scale: str,
    tasks: tuple[str, ...] | None = None,
    agents: tuple[str, ...] | None = None,
    memories: tuple[str, ...] | None = None,
    regimes: tuple[str, ...] | None = None,
    learner: str = "paper",
    trials: int | None = None,
    episodes: int | None = None,
    capacity: int | None = None,
    capacity_fraction: float | None = None,
) -> BenchmarkScale:
    """The scale ``scale`` of ``learner`` (:func:`scales`) with what is given replaced (None
    keeps the scale's): its tasks, agents, memories or regimes; its trials; every task's
    episodes (each keeps its steps and eval_every); C, as a number of experiences
    (``capacity``) or as a share of each run (``capacity_fraction``). Any registered task or
    agent may be chosen (``register_task``, ``register_agent``; ``--import``). ValueError on
    an unknown name or a bad value; the FIFO baseline is always kept, since every score
    compares to it."""
    named = scales(learner)
    if scale not in named:
        raise ValueError(f"unknown benchmark scale {scale!r}; choose from {list(named)}")
    spec = named[scale]
    changes: dict[str, Any] = {}
    for name in memories or ():
        memory_spec(name)  # an unknown name or width is refused, naming it
    for kind, chosen, known in (
        ("tasks", tasks, task_names()),
        ("agents", agents, agent_names()),
        ("memories", memories, memories),  # each known (above); at least one
        ("regimes", regimes, tuple(REGIMES)),
    ):
        if chosen is not None:
            chosen = tuple(dict.fromkeys(chosen))
            _require_subset(kind, chosen, known)
            changes[kind] = chosen
    if "memories" in changes:
        if BASELINE not in changes["memories"]:
            changes["memories"] = (BASELINE, *changes["memories"])

        def kept(subset: tuple[str, ...]) -> tuple[str, ...]:  # a regime's, of those chosen
            return tuple(m for m in subset if m in changes["memories"]) or (BASELINE,)

        changes["small_memories"] = kept(spec.small_memories)
        if spec.persistent_memories is not None:
            changes["persistent_memories"] = kept(spec.persistent_memories)
    if trials is not None:
        require_int("trials", trials, 1)
        changes["trials"] = trials
        changes["trial_batch"] = min(spec.trial_batch, trials)
    if episodes is not None:
        require_int("episodes", episodes, 1)
        changes["episodes"] = episodes
        changes["budgets"] = tuple((t, episodes, s, e) for t, _, s, e in spec.budgets)
    if capacity is not None and capacity_fraction is not None:
        raise ValueError("give capacity or capacity_fraction, not both")
    if capacity is not None:
        require_int("capacity", capacity, 2, MAX_CAPACITY)
        changes.update(capacity=capacity, capacity_fraction=None)
    if capacity_fraction is not None:
        changes["capacity_fraction"] = capacity_fraction
    try:
        return dataclasses.replace(spec, **changes)
    except ValueError as error:
        raise ValueError(f"benchmark {scale!r} ({learner} learners): {error}") from None


def base_config(spec: BenchmarkScale, task: str, agent: str, regime: str, seed: int) -> TrainConfig:
    """A cell's config before its memory: the task and its budget, the agent with the scale's
    learner settings, the regime's exploration (laid over the agent's own noise)."""
    episodes, steps, eval_every = spec.budget(task)
    run = {"trials": spec.trials, "episodes": episodes, "eval_every": eval_every, "steps": steps}
    if spec.learner == "paper":
        return TrainConfig(
            task=task,
            agent=agent,
            seed=seed,
            **run,
            **paper_learner(agent, updates_per_episode=spec.updates_per_episode),
            exploration=exploration(agent, regime, episodes),
        )
    config, _ = tuned_config(TrainConfig(task=task, agent=agent, seed=seed))
    # the schedule's fields replace the entry's (decay: read only by an exponential schedule)
    noise = dataclasses.replace(
        config.exploration, decay=ExplorationConfig().decay, **_schedule(regime, episodes)
    )
    return dataclasses.replace(config, **run, exploration=noise)


def cells(spec: BenchmarkScale, seed: int = 0) -> list[Cell]:
    """Every cell of ``spec``, memories innermost (a group's cells side by side). Every config
    is built here, so a bad combination (or a task whose extra is not installed) fails before
    any work, naming it."""
    found = []
    for task in spec.tasks:
        try:
            found += _task_cells(spec, task, seed)
        except ImportError as error:  # a gymnax or Brax task without its extra
            others = [t for t in spec.tasks if t != task] or ["magman", "pendulum"]
            raise ValueError(
                f"{error}; or leave the task out (--tasks {' '.join(others)})"
            ) from error
    return found


def _task_cells(spec: BenchmarkScale, task: str, seed: int) -> list[Cell]:
    found = []
    episodes, steps, _ = spec.budget(task)
    every = episodes * steps
    exploring = max(1, round(EXPLORING_SHARE * episodes))
    for agent in spec.agents:
        if (task, agent) in spec.left_out:
            continue
        for regime in spec.regimes:
            base = base_config(spec, task, agent, regime, seed)
            capacity = spec.regime_capacity(task, regime)
            memories = spec.regime_memories(regime)
            for memory in memories:
                label, overrides = memory_spec(memory)
                name = f"{slug(task)}.{agent}.{regime}/{memory}"
                try:
                    config = dataclasses.replace(base, **overrides(capacity, every, exploring))
                except ValueError as error:
                    raise ValueError(f"benchmark cell {name}: {error}") from error
                found.append(Cell(task, agent, regime, memory, Run(name, label, config)))
    return found


def memory_shares(spec: BenchmarkScale, regime: str) -> str:
    """C of ``regime`` as a share of the run's experiences, e.g. "1/40" (one per distinct
    value over the tasks, joined by ", ")."""
    shares = []
    for task in spec.tasks:
        episodes, steps, _ = spec.budget(task)
        share = f"1/{episodes * steps / spec.regime_capacity(task, regime):.3g}"
        if share not in shares:
            shares.append(share)
    return ", ".join(shares)


def jobs_of(found: list[Cell], spec: BenchmarkScale) -> list[Job]:
    """Every cell split into trial batches of ``spec.trial_batch``."""
    return [
        Job(cell.run, first, min(first + spec.trial_batch, cell.run.config.trials))
        for cell in found
        for first in range(0, cell.run.config.trials, spec.trial_batch)
    ]


# ----------------------------------------------------------------------------- the cost


def network_weights(config: TrainConfig) -> int:
    """The weights an update of ``config``'s agent trains: its actor's and its critics' (two
    for td3 and sac), from the networks' sizes."""
    settings = config.learner_settings
    state, action = config.params.state_box.dim, config.params.action_box.dim

    def dense(sizes: tuple[int, ...]) -> int:
        return sum(n_in * n_out for n_in, n_out in itertools.pairwise(sizes))

    actor = dense((state, *settings.actor_hidden, action))
    if settings.critic_state_hidden is None:
        critic = dense((state + action, *settings.critic_hidden, 1))
    else:
        joined = settings.critic_state_hidden + action
        critic = state * settings.critic_state_hidden + dense((joined, *settings.critic_hidden, 1))
    return actor + (2 if config.agent in ("td3", "sac") else 1) * critic


def update_seconds(config: TrainConfig, model: CostModel | None = None) -> float:
    """Seconds per trial of one of ``config``'s updates under ``model`` (default
    :func:`~retain.experiments.cost.cost_model`): the larger of the update's fixed cost and its
    products' (batch rows × weights) cost."""
    model = cost_model() if model is None else model
    fixed = model.seconds_per_update
    agent = config.agent if config.agent in fixed else "ddpg"
    per_weight = model.seconds_per_row_weight.get(agent, model.seconds_per_row_weight["ddpg"])
    rows = config.learner_settings.batch_size * network_weights(config)
    return max(fixed[agent], rows * per_weight)


def estimate_seconds(
    spec: BenchmarkScale, workers: int = 1, model: CostModel | None = None
) -> tuple[float, int]:
    """(seconds of wall time, distinct programs) that ``spec`` should take with ``workers`` jobs
    at once under ``model`` (default :func:`~retain.experiments.cost.cost_model`: this
    machine's if measured, else the project machine's): a guide, not a promise."""
    model = cost_model() if model is None else model
    compute = 0.0
    programs: set[tuple[str, str, str, int]] = set()
    for cell in cells(spec):
        compute += cell_seconds(cell, model)
        programs.add(program_of(cell))
    compile_total = sum(compile_seconds(program[0], model) for program in programs)
    return (compute + compile_total) / max(1, workers), len(programs)


def cell_seconds(cell: Cell, model: CostModel) -> float:
    """Seconds that ``cell``'s trials should train under ``model``, its compiling left out
    (programs are shared between cells: :func:`program_of`)."""
    config = cell.run.config
    family = "brax" if cell.task.startswith("brax/") else "other"
    run_steps = config.episodes * config.steps
    # the warm-up's steps act uniformly and train nothing
    learning = max(0.0, 1.0 - config.learner_settings.learning_starts / run_steps)
    updates = config.episodes * config.updates_per_episode * learning
    stepping = run_steps * model.seconds_per_step[family]
    factor = model.kde_factor if config.memory in ("dual", "kde") else 1.0
    return config.trials * (stepping + updates * update_seconds(config, model)) * factor


def program_of(cell: Cell) -> tuple[str, str, str, int]:
    """What decides which compiled programs a cell needs, as the cost model counts them:
    (task, agent, memory kind, capacity)."""
    config = cell.run.config
    return cell.task, cell.agent, config.memory, config.capacity


def compile_seconds(task: str, model: CostModel) -> float:
    """Seconds ``model`` expects compiling one cell's programs on ``task`` to take."""
    return model.compile_seconds["brax" if task.startswith("brax/") else "other"]


# ----------------------------------------------------------------------------- running


def _record(spec: BenchmarkScale, scale: str, seed: int) -> dict[str, Any]:
    return {
        "format": BENCHMARK_FORMAT,
        "version": BENCHMARK_VERSION,
        "scale": scale,
        "seed": seed,
        "spec": spec.to_dict(),
    }


def read_benchmark_file(out: str | os.PathLike) -> dict[str, Any]:
    """What a benchmark directory holds (``benchmark.json``); ValueError if absent or damaged."""
    return read_checked(
        Path(out) / "benchmark.json",
        BENCHMARK_FORMAT,
        BENCHMARK_VERSION,
        "benchmark",
        lambda held: (
            isinstance(held.get("scale"), str)
            and isinstance(held.get("seed"), int)
            and isinstance(held.get("spec"), Mapping)
        ),
    )


def stored_benchmark(out: str | os.PathLike) -> tuple[BenchmarkScale, str, int]:
    """(spec, scale name, seed) recorded in a benchmark directory."""
    held = read_benchmark_file(out)
    try:
        spec = BenchmarkScale.from_dict(held["spec"])
        if held["scale"] not in scales(spec.learner):
            raise ValueError(f"unknown scale {held['scale']!r}")
        cells(spec, held["seed"])
    except (TypeError, ValueError) as error:
        raise ValueError(f"{out}/benchmark.json is damaged or unknown here: {error}") from error
    return spec, held["scale"], held["seed"]


def execute_benchmark(
    spec: BenchmarkScale,
    scale: str,
    out: str | os.PathLike,
    seed: int = 0,
    backend: Backend = "local",
    progress: bool = True,
    address: str | None = None,
    workers: int | Literal["auto"] = 1,
) -> dict[str, float]:
    """Run every unfinished job of ``spec`` into ``out`` (resuming where it stopped). Refuses a
    directory that holds another benchmark (other cells, scale or seed), naming both. Returns
    {"done", "ran", "seconds"}."""
    out = Path(out)
    found = cells(spec, seed)
    if (out / "benchmark.json").exists():
        held, held_scale, held_seed = stored_benchmark(out)
        if (held_scale, held_seed, held) != (scale, seed, spec):
            raise ValueError(
                f"{out} holds a benchmark at scale {held_scale!r} ({held.learner} learners), "
                f"seed {held_seed} with other cells; use another --out for this one (scale "
                f"{scale!r}, {spec.learner} learners, seed {seed})"
            )
    jobs = jobs_of(found, spec)
    model_jobs = [job for job in jobs if has_model(job.run.config.params)]
    return execute_jobs(
        jobs,
        out,
        backend,
        progress,
        address,
        workers,
        lambda: write_json(out / "benchmark.json", _record(spec, scale, seed)),
        reference_tasks(_one_per_task(model_jobs), out, seed),
    )


def _one_per_task(jobs: list[Job]) -> list[Job]:
    """One job per task (the reference depends on the simulator and episode length only)."""
    seen: dict[str, Job] = {}
    for job in jobs:
        seen.setdefault(job.run.config.task, job)
    return list(seen.values())


def result_bytes(spec: BenchmarkScale) -> int:
    """An upper bound of the disk space the results of every job of ``spec`` take."""
    return sum(
        estimate_result_bytes(job.run.config, job.last - job.first)
        for job in jobs_of(cells(spec), spec)
    )


def cost_line(spec: BenchmarkScale, workers: int, out: str | os.PathLike | None = None) -> str:
    """One line: the cells of ``spec`` with every count, its jobs and programs, its estimated
    wall time here with ``workers``, and (with ``out``) where the results go and their size."""
    seconds, programs = estimate_seconds(spec, workers)
    found = cells(spec)
    hours = seconds / 3600
    when = f"{hours:.1f} h" if hours >= 1 else f"{math.ceil(seconds / 60)} min"
    fewer = [
        f"{len(spec.regime_memories(r))} in {r}"
        for r in spec.regimes
        if spec.regime_memories(r) != spec.memories
    ]
    small = f" ({', '.join(fewer)})" if fewer else ""
    left = f", {len(spec.left_out)} task-agent pair(s) left out" if spec.left_out else ""
    where = ""
    if out is not None:
        where = f"; results in {out}, at most {result_bytes(spec) / 2**20:.0f} MiB"
    return (
        f"{len(found)} cells ({len(spec.tasks)} tasks x {len(spec.agents)} agents x "
        f"{len(spec.regimes)} regimes x {len(spec.memories)} memories{small}{left}, "
        f"{spec.learner} learners), {len(jobs_of(found, spec))} jobs, {programs} programs to "
        f"compile; estimated {when} with {workers} worker(s) by {cost_model().describe()}{where}"
    )


def cell_lines(spec: BenchmarkScale) -> list[str]:
    """One line per (task, agent) of ``spec``: its run, and per regime C and the memories."""
    found = cells(spec)
    lines = []
    for task, agent in dict.fromkeys((c.task, c.agent) for c in found):
        episodes, steps, _ = spec.budget(task)
        parts = []
        for regime in spec.regimes:
            held = [c for c in found if (c.task, c.agent, c.regime) == (task, agent, regime)]
            fifo = next(c.run.config.capacity for c in held if c.memory == BASELINE)
            parts.append(f"{regime} (C {fifo:,}): {' '.join(c.memory for c in held)}")
        lines.append(f"  {task} · {agent}, {episodes} x {steps} steps: " + "; ".join(parts))
    return lines
