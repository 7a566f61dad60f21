"""The ``retain`` command line.

    retain train --memory dual --beta 0.25 --trials 30 --episodes 2000 --seed 0 --out runs/dual
    retain rollout --episodes 5

Each subcommand is a documented config dataclass that tyro turns into flags.
"""

from __future__ import annotations

import dataclasses
import itertools
import re
import shutil
import sys
import time
import typing
from collections.abc import Callable
from pathlib import Path
from typing import Annotated, Any, Literal

import numpy as np
import tyro
from tqdm.auto import tqdm

from retain._checks import require_number
from retain.compile_cache import enable_compile_cache
from retain.engine.checkpoint import CHECKPOINT_SECONDS
from retain.engine.config import MODEL_TASKS, TrainConfig
from retain.engine.profiles import PROFILES, ProfileName, profile_config
from retain.envs.magman import GENERALIZATION_STARTS, TASK_START, MagmanEnv
from retain.envs.planner import MPCConfig
from retain.persist import OutputError, require_room, write_json

#: ``--import MODULE ...``: modules that register one's own policies (``register_retention``),
#: imported before results holding them are read. A package can declare them instead, in the
#: ``retain.policies`` entry-point group, and nothing need be passed.
Imports = Annotated[tuple[str, ...], tyro.conf.arg(name="import", metavar="MODULE")]


def import_policies(modules: tuple[str, ...]) -> None:
    """Import each module of ``--import`` (so the policies it registers are known);
    ValueError naming the module if it cannot be imported."""
    import importlib
    import os

    if modules and "" not in sys.path and os.getcwd() not in sys.path:
        sys.path.insert(0, os.getcwd())  # as `python -m` does: a module beside the user's files
    for module in modules:
        try:
            importlib.import_module(module)
        except ImportError as error:
            raise ValueError(f"--import {module}: {error}") from error


@dataclasses.dataclass(frozen=True)
class RolloutConfig:
    """Roll out simple open-loop controllers on the Gymnasium Magman env and report rewards."""

    episodes: int = 20
    """Episodes per controller and start state."""
    n_coils: int = 3
    """Number of coils (1..4)."""
    substeps: int = 2
    """RK4 sub-steps per control period."""
    controllers: tuple[Literal["zero", "random", "hold"], ...] = ("zero", "random", "hold")
    """zero: no current; random: uniform currents each step; hold: one random current vector
    per episode."""
    seed: int = 0
    """Seed of the controllers' random currents."""

    def __post_init__(self) -> None:
        if self.episodes < 1:
            raise ValueError(f"episodes must be >= 1, got {self.episodes}")
        if not self.controllers:
            raise ValueError("controllers must name at least one controller")


def rollout(config: RolloutConfig) -> dict[str, tuple[float, float]]:
    """Mean reward per step (task start, generalization starts) for each controller."""
    env = MagmanEnv(n_coils=config.n_coils, substeps=config.substeps)
    rng = np.random.default_rng(config.seed)
    starts = [TASK_START, *GENERALIZATION_STARTS]
    results: dict[str, tuple[float, float]] = {}
    total = len(config.controllers) * config.episodes * len(starts)
    began = time.perf_counter()
    with tqdm(total=total, desc="rollout", unit="episode") as bar:
        for name in config.controllers:
            per_start = np.zeros(len(starts))
            for _ in range(config.episodes):
                held = rng.uniform(0.0, 0.6, config.n_coils)
                for k, start in enumerate(starts):
                    env.reset(options={"state": start})
                    rewards, truncated = [], False
                    while not truncated:
                        if name == "zero":
                            action = np.zeros(config.n_coils)
                        elif name == "random":
                            action = rng.uniform(0.0, 0.6, config.n_coils)
                        else:
                            action = held
                        _, reward, _, truncated, _ = env.step(action)
                        rewards.append(reward)
                    per_start[k] += np.mean(rewards) / config.episodes
                    bar.update()
            results[name] = (float(per_start[0]), float(per_start[1:].mean()))
    elapsed = time.perf_counter() - began
    print(f"\n{'controller':<12}{'task reward/step':>18}{'generalization':>16}")
    for name, (task, general) in results.items():
        print(f"{name:<12}{task:>18.3f}{general:>16.3f}")
    steps = total * 200
    print(f"{steps} env steps in {elapsed:.1f} s ({steps / elapsed:,.0f} steps/s)")
    return results


def _field_docs(cls: type) -> dict[str, str]:
    """The docstring under each field of the dataclass ``cls``, read from its source (what
    tyro shows for a field of a class it reads itself)."""
    import ast
    import inspect
    import textwrap

    body = ast.parse(textwrap.dedent(inspect.getsource(cls))).body[0].body
    docs = {}
    for field, doc in itertools.pairwise(body):
        if (
            isinstance(field, ast.AnnAssign)
            and isinstance(field.target, ast.Name)
            and isinstance(doc, ast.Expr)
            and isinstance(doc.value, ast.Constant)
            and isinstance(doc.value.value, str)
        ):
            docs[field.target.id] = inspect.cleandoc(doc.value.value)
    return docs


#: ``retain train --help`` shows the common options first, then these groups; every flag keeps
#: its name (``--rank-alpha``, not ``--jmlr.rank-alpha``).
TRAIN_GROUPS: dict[str, tuple[str, tuple[str, ...]]] = {
    "jmlr": (
        "The authors' 2018 study (JMLR): stochastic-rank retention (expl, tde-rank), rank-based "
        "and FIS sampling, the parts of a synthetic experience.",
        ("rank_alpha", "per_rank_alpha", "is_beta", "is_beta_final", "fis_reuse", "synthetic"),
    ),
    "advanced": (
        "Advanced: the KDE kernel, a rising β, prioritized sampling, passive memories, and the "
        "simulator's open choices (docs/protocol.md).",
        (
            "kde_c",
            "beta_final",
            "beta_ramp_episodes",
            "per_alpha",
            "per_beta",
            "passive",
            "replacement",
            "substeps",
            "coil_origin",
            "rail_bounce",
            "rail_penalty",
            "reward_scale",
        ),
    ),
}
#: TrainConfig fields the command line does not set (a MemoryLayout and a task's params object
#: are Python API only).
_NOT_ON_THE_COMMAND_LINE = ("memories", "task_params", "agent_options")


def _option(hints: dict, docs: dict, name: str, default: Any) -> tuple:
    """A make_dataclass field for TrainConfig's ``name``: its type, help and ``default``."""
    kind = Annotated[hints[name], tyro.conf.arg(help=docs.get(name))]
    if dataclasses.is_dataclass(default):  # a group (exploration: the agent's, resolved)
        return name, type(default), dataclasses.field(default_factory=lambda: default)
    return name, kind, dataclasses.field(default=default)


def _train_command_class() -> type:
    """TrainCommand, built from TrainConfig's own fields, types and docstrings (nothing copied
    by hand): the common options, the groups of :data:`TRAIN_GROUPS`, and out, progress,
    profile."""
    hints = typing.get_type_hints(TrainConfig)
    docs = _field_docs(TrainConfig)
    defaults = TrainConfig()
    grouped = {name for _, names in TRAIN_GROUPS.values() for name in names}
    fields = [
        _option(hints, docs, f.name, getattr(defaults, f.name))
        for f in dataclasses.fields(TrainConfig)
        if f.name not in grouped and f.name not in _NOT_ON_THE_COMMAND_LINE
    ]
    for group, (doc, names) in TRAIN_GROUPS.items():
        options = dataclasses.make_dataclass(
            f"{group.capitalize()}Options",
            [_option(hints, docs, n, getattr(defaults, n)) for n in names],
            frozen=True,
        )
        options.__module__ = __name__
        options.__doc__ = doc
        kind = Annotated[options, tyro.conf.OmitArgPrefixes]
        fields.append((group, kind, dataclasses.field(default_factory=options)))
    for name, kind, default in (
        ("out", Path | None, None),
        ("checkpoint_seconds", float, CHECKPOINT_SECONDS),
        ("progress", bool, True),
        ("profile", ProfileName, "paper-text"),
    ):
        option = Annotated[kind, tyro.conf.arg(help=_TRAIN_EXTRAS[name])]
        fields.append((name, option, dataclasses.field(default=default)))
    imports = tyro.conf.arg(name="import", metavar="MODULE", help=_TRAIN_EXTRAS["imports"])
    fields.append(("imports", Annotated[tuple[str, ...], imports], dataclasses.field(default=())))
    option = tyro.conf.arg(metavar="FIELD=VALUE", help=_TRAIN_EXTRAS["agent_option"])
    fields.append(
        ("agent_option", Annotated[tuple[str, ...], option], dataclasses.field(default=()))
    )
    command = dataclasses.make_dataclass("TrainCommand", fields, frozen=True)
    command.__module__ = __name__
    command.__doc__ = (
        "Train an agent (DDPG, TD3, SAC, or yours) on a task (the magnetic manipulator, the "
        "pendulum swing-up, gymnax, Brax, or yours): all trials of one configuration, vmapped."
    )
    return command


_TRAIN_EXTRAS = {
    "out": "Results directory (config.json, metrics.npz, metrics.csv.gz, manifest.json); "
    "written atomically. While training, the run's state is checkpointed beside it in "
    "OUT.checkpoint: the same command run again after a kill resumes there, bit for bit.",
    "checkpoint_seconds": "With --out: seconds between checkpoints of the run's state.",
    "progress": "Show a progress bar.",
    "profile": "Start from this profile's values (docs/protocol.md); flags given explicitly win.",
    "imports": "Import these modules first, so that the agents (and memory policies) they "
    "register are names of --agent.",
    "agent_option": "A registered agent's own option (its options class's field), e.g. "
    "--agent-option delta=2.0; values are read as JSON, else as text.",
}


def agent_options_of(agent: str, assignments: tuple[str, ...]) -> Any:
    """The options of agent ``agent`` with ``assignments`` ("FIELD=VALUE", the value read as
    JSON, else as text) set, or None if there are none; ValueError naming a bad one."""
    import json

    from retain.agents.registry import agent_options

    if not assignments:
        return None
    kind = agent_options(agent)
    if kind is None:
        raise ValueError(f"--agent-option: agent {agent!r} has no options of its own")
    fields = {f.name for f in dataclasses.fields(kind)}
    values = {}
    for assignment in assignments:
        name, sep, text = assignment.partition("=")
        if not sep or name not in fields:
            raise ValueError(
                f"--agent-option {assignment!r}: give FIELD=VALUE with FIELD one of "
                f"{sorted(fields)} ({kind.__name__})"
            )
        try:
            value = json.loads(text)
        except json.JSONDecodeError:
            value = text
        values[name] = tuple(value) if isinstance(value, list) else value
    return kind(**values)


TrainCommand = _train_command_class()


def train_config(command: Any) -> TrainConfig:
    """The TrainConfig a :data:`TrainCommand` asks for (ValueError if it refuses a value)."""
    values = {
        f.name: getattr(command, f.name)
        for f in dataclasses.fields(TrainConfig)
        if hasattr(command, f.name)
    }
    for group in TRAIN_GROUPS:
        options = getattr(command, group)
        values.update({f.name: getattr(options, f.name) for f in dataclasses.fields(options)})
    return TrainConfig(
        **values, agent_options=agent_options_of(command.agent, command.agent_option)
    )


def train_command(config: TrainConfig) -> Any:
    """The :data:`TrainCommand` whose options are ``config``'s (its defaults for a profile)."""
    fields = {f.name: f for f in dataclasses.fields(TrainCommand)}
    values = {name: getattr(config, name) for name in fields if hasattr(config, name)}
    for group, (_, names) in TRAIN_GROUPS.items():
        options = fields[group].default_factory  # the group's dataclass
        values[group] = options(**{n: getattr(config, n) for n in names})
    return TrainCommand(**values)


def train(command: Any) -> None:
    """Run ``retain train`` (a :data:`TrainCommand`): train, print a one-line summary, write
    the results directory."""
    from retain.engine.tuned import describe

    import_policies(command.imports)  # before the config: it may name an agent they register
    config = train_config(command)
    print(f"{describe(config)}; flags given explicitly win")
    from retain.engine.driver import estimate_bytes, run
    from retain.engine.results import estimate_result_bytes, write_result

    checkpoint = None
    if command.out is not None:  # refused before training, not after it
        # a killed run resumes from here when the same command runs again
        checkpoint = Path(f"{command.out}.checkpoint")
        need = estimate_result_bytes(config) + estimate_bytes(config)
        require_room(command.out, need, "the results and the run's checkpoint")
    result = run(
        config,
        progress=command.progress,
        checkpoint=checkpoint,
        checkpoint_seconds=require_number("checkpoint_seconds", command.checkpoint_seconds, 0.0),
    )
    print(result.summary())
    if command.out is not None:
        try:
            print(f"results written to {write_result(result, command.out)}")
        except OutputError as error:  # the disk filled while training: keep the trained run
            raise OutputError(f"{error}; {_rescue(result)}") from error
        shutil.rmtree(checkpoint, ignore_errors=True)  # the results are kept


def _rescue(result: Any) -> str:
    """Write a result that could not be written where asked to the temporary directory, and
    say where it went (or that it could not be kept)."""
    import tempfile

    from retain.engine.results import write_result

    try:
        kept = write_result(result, Path(tempfile.mkdtemp(prefix="retain-unsaved-")) / "result")
    except OSError as error:
        return f"the trained result could not be kept anywhere ({error})"
    return f"the trained result was written to {kept} instead: move it once there is room"


@dataclasses.dataclass(frozen=True)
class ReproduceCommand:
    """Reproduce the paper's figures: train every configuration, plot, write DIR/report.md.
    `selection`: the authors' 2018 table instead, retention x sampling on both tasks
    (docs/selection.md).

    Rerun the same command after an interruption: finished jobs are kept, the rest is done."""

    figure: tyro.conf.Positional[Literal["fig3", "fig4", "fig5", "all", "selection"]] = "all"
    """Which figure(s) to reproduce, or selection (the JMLR 2018 table)."""
    scale: Literal["smoke", "quick", "paper"] = "quick"
    """paper: 30 trials x 2000 episodes (~1 h); quick: 10 x 300 (<= 15 min); smoke: tests.
    selection: 56 configurations (28 per task) at the same trials x episodes."""
    tasks: tuple[Literal["magman", "pendulum"], ...] = ("magman", "pendulum")
    """selection only: the tasks of the table."""
    samplings: tuple[Literal["uniform", "per", "per-is", "fis"], ...] = (
        "uniform",
        "per",
        "per-is",
        "fis",
    )
    """selection only: the sampling columns (uniform, per, per-is = PER+IS, fis = Uniform+FIS)."""
    out: Path = Path("runs/reproduce")
    """Directory for the results of every job, the figures and report.md."""
    seed: int = 0
    """The one seed of every configuration."""
    backend: Literal["local", "ray"] = "local"
    """Where jobs run: local (this process), or ray (Ray tasks; needs `pip install retain[ray]`)."""
    address: str | None = None
    """ray only: the cluster to join (e.g. ray://head:10001); a local Ray instance when unset."""
    band: Literal["t", "iqm"] = "t"
    """Confidence bands: mean and 90% t-interval, or IQM and a 90% bootstrap interval."""
    profile: ProfileName = "paper-text"
    """The open choices under every configuration (docs/protocol.md): the paper's text, or
    every choice of the authors' own code; recorded in DIR/sweep.json."""
    workers: int | Literal["auto"] = 1
    """local only: jobs run at once, each in its own process pinned to its own cores; auto =
    one per core (on 2 cores, 1.7x the throughput of one job's threads)."""
    progress: bool = True
    """Show progress bars."""


def reproduce(command: ReproduceCommand) -> None:
    """Run ``retain reproduce``: the sweep (resuming), then the report and a summary table."""
    from retain.experiments.report import render
    from retain.experiments.sweep import execute

    if command.figure == "selection":
        _reproduce_selection(command)
        return
    if command.tasks != ("magman", "pendulum") or len(command.samplings) != 4:
        raise SystemExit("--tasks and --samplings are for `retain reproduce selection`")
    done = execute(
        command.figure,
        command.scale,
        command.out,
        seed=command.seed,
        backend=command.backend,
        progress=command.progress,
        address=command.address,
        workers=command.workers,
        profile=command.profile,
    )
    _print_done(done)
    _print_report(*render(command.out, band=command.band))


def _reproduce_selection(command: ReproduceCommand) -> None:
    from retain.experiments.selection import execute_selection, render_selection

    if command.profile != "paper-text":
        raise SystemExit(
            "`retain reproduce selection` has its own protocol (docs/selection.md); "
            "--profile is for the paper's figures"
        )
    if not command.tasks or not command.samplings:
        raise SystemExit("--tasks and --samplings need at least one value each")
    tasks, samplings = tuple(dict.fromkeys(command.tasks)), tuple(dict.fromkeys(command.samplings))
    done = execute_selection(
        command.scale,
        command.out,
        seed=command.seed,
        tasks=tasks,
        samplings=samplings,
        backend=command.backend,
        progress=command.progress,
        address=command.address,
        workers=command.workers,
    )
    _print_done(done)
    path = render_selection(command.out, command.scale, command.seed, tasks, samplings)
    print(path.read_text())
    print(f"report: {path}")


@dataclasses.dataclass(frozen=True)
class StudyCommand:
    """Run a sensitivity study (variants x methods), then write DIR/study.md and its figures.

    Rerun the same command after an interruption: finished jobs are kept, the rest is done."""

    study: tyro.conf.Positional[str] = "open-choices"
    """A built-in study (open-choices, kernel-width) or a study file (.toml / .json; see
    docs/study.md)."""
    scale: Literal["smoke", "screen", "confirm"] = "screen"
    """screen: 10 trials x 2000 episodes per cell; confirm: 30 x 2000; smoke: tests."""
    methods: tuple[str, ...] | None = None
    """Built-in methods to run instead of the study's (e.g. fifo dual-b0.25; "paper" = every
    configuration of Figures 3-5)."""
    variants: tuple[str, ...] | None = None
    """Run only these variants of the study (by name)."""
    profile: ProfileName | None = None
    """Profile under every run, instead of the study's own."""
    extend: tuple[str, ...] = ()
    """Cells ("variant/method", e.g. noise/fifo) to train with --trials trials instead of the
    scale's: the added trials get new seeds, the stored ones are kept (docs/study.md)."""
    trials: int | None = None
    """With --extend: the extended cells' trial count."""
    out: Path = Path("runs/study")
    """Directory for the results of every job, the figures and study.md."""
    seed: int = 0
    """The one seed of every run."""
    backend: Literal["local", "ray"] = "local"
    """Where jobs run: local (this machine), or ray (Ray tasks; needs `pip install retain[ray]`)."""
    address: str | None = None
    """ray only: the cluster to join (e.g. ray://head:10001); a local Ray instance when unset."""
    workers: int | Literal["auto"] = 1
    """local only: jobs run at once, each in its own process pinned to its own cores; auto =
    one per core."""
    progress: bool = True
    """Show progress bars."""


def study(command: StudyCommand) -> None:
    """Run ``retain study``: the jobs (resuming), then the study report."""
    from retain.experiments import study as studies
    from retain.experiments.study_report import render_study

    chosen = studies.select(
        studies.load_study(command.study), command.methods, command.variants, command.profile
    )
    if (command.trials is None) != (not command.extend):
        raise ValueError("--extend CELL... and --trials N go together")
    if command.extend:
        chosen = studies.extend(chosen, dict.fromkeys(command.extend, command.trials))
    done = studies.execute(
        chosen,
        command.scale,
        command.out,
        seed=command.seed,
        backend=command.backend,
        progress=command.progress,
        address=command.address,
        workers=command.workers,
    )
    _print_done(done)
    print(f"study report: {render_study(command.out)}")


@dataclasses.dataclass(frozen=True)
class BenchmarkCommand:
    """Which memory for my problem: train every task x agent x exploration regime x memory,
    then write DIR/benchmark.md (normalized scores, IQM, probability of improvement over
    FIFO, performance profiles; docs/guide.md reads it).

    Prints the cells and the estimated time before any work. Rerun the same command after an
    interruption: finished jobs are kept, the rest is done."""

    scale: Literal["smoke", "quick", "full"] = "quick"
    """With paper learners, quick: 3 tasks x 3 agents x 3 regimes x 8 memories, 10 trials x
    300 episodes per cell; with tuned learners, the cut docs/benchmark.md describes; full:
    every task, memory and regime, for Ray or a GPU; smoke: tests."""
    learner: Literal["paper", "tuned"] = "paper"
    """paper: every agent with the 2016 paper's DDPG learner settings (the committed run);
    tuned: each agent's tuned entry for the task or its own defaults (batch 256, one update
    per environment step)."""
    out: Path = Path("runs/benchmark")
    """Directory for the results of every job, the figures and benchmark.md."""
    tasks: tuple[str, ...] | None = None
    """Tasks instead of the scale's: built-in names, or your own (--import the module that
    registers it with retain.envs.register_task)."""
    agents: tuple[str, ...] | None = None
    """Agents instead of the scale's (ddpg, td3, sac)."""
    memories: tuple[str, ...] | None = None
    """Memories instead of the scale's (fifo, dual-b0.25, dual-b0.5, dual-b0.25-0.75, kde,
    expl-0.5, reservoir, full); a KDE memory with another kernel width takes it as a suffix
    (dual-b0.25-c3, kde-cauto: C = 3, or chosen from the data); fifo, the baseline, is always
    kept."""
    regimes: tuple[str, ...] | None = None
    """Exploration regimes instead of the scale's (decay, persistent, small-memory)."""
    trials: int | None = None
    """Trials per cell instead of the scale's."""
    episodes: int | None = None
    """Episodes per run instead of the scale's, on every task (each keeps its steps per
    episode and eval_every, which it must be a multiple of)."""
    capacity: int | None = None
    """C, every memory's total capacity in experiences, instead of the scale's (small-memory:
    C/4; FULL: every experience of the run)."""
    capacity_fraction: float | None = None
    """C as this share of each run's experiences instead (e.g. 0.1: a tenth of the run)."""
    seed: int = 0
    """The one seed of every run."""
    backend: Literal["local", "ray"] = "local"
    """Where jobs run: local (this machine), or ray (Ray tasks; needs `pip install retain[ray]`)."""
    address: str | None = None
    """ray only: the cluster to join (e.g. ray://head:10001); a local Ray instance when unset."""
    workers: int | Literal["auto"] = 1
    """local only: jobs run at once, each in its own process pinned to its own cores; auto =
    one per core."""
    estimate: bool = False
    """Print the cells (one line per task and agent), the estimated time and disk space, and
    stop."""
    imports: Imports = ()
    """Modules that register your own tasks or policies, imported first."""
    progress: bool = True
    """Show progress bars."""


def benchmark(command: BenchmarkCommand) -> None:
    """Run ``retain benchmark``: the cost, the jobs (resuming), then the report."""
    from retain.experiments import benchmark as bench
    from retain.experiments.benchmark_report import render_benchmark
    from retain.experiments.workers import resolve_workers

    import_policies(command.imports)
    spec = bench.choose(
        command.scale,
        command.tasks,
        command.agents,
        command.memories,
        command.regimes,
        learner=command.learner,
        trials=command.trials,
        episodes=command.episodes,
        capacity=command.capacity,
        capacity_fraction=command.capacity_fraction,
    )
    workers = resolve_workers(command.workers) if command.backend == "local" else 1
    print(f"benchmark {command.scale}: {bench.cost_line(spec, workers, command.out)}", flush=True)
    if command.estimate:
        print("\n".join(bench.cell_lines(spec)))
        return
    done = bench.execute_benchmark(
        spec,
        command.scale,
        command.out,
        seed=command.seed,
        backend=command.backend,
        progress=command.progress,
        address=command.address,
        workers=command.workers,
    )
    _print_done(done)
    print(f"benchmark report: {render_benchmark(command.out)}")


@dataclasses.dataclass(frozen=True)
class ReportCommand:
    """Re-render the figures and report.md of a reproduction directory from stored results (or
    benchmark.md of a `retain benchmark` directory, study.md of a `retain study` one, the
    selection table of a `retain reproduce selection` one), or draw one `retain train --out`
    run's learning curves and summary. Given several `retain train --out` runs of one task,
    draw them in one figure and test each one's final scores against the first's."""

    dirs: tyro.conf.Positional[tuple[Path, ...]]
    """The directory a `retain reproduce`, `retain study`, `retain benchmark` or `retain train
    --out` wrote; or several `retain train --out` directories to compare (the first is the
    baseline)."""
    band: Literal["t", "iqm"] = "t"
    """Confidence bands: mean and 90% t-interval, or IQM and a 90% bootstrap interval."""
    to: Path = Path("comparison")
    """Where a comparison of several runs writes comparison.md and comparison.png."""
    imports: Imports = ()
    """Modules that register your own policies, imported before the results are read."""

    @property
    def out(self) -> Path:
        """The one directory to re-render."""
        return self.dirs[0]


def report(command: ReportCommand) -> None:
    """Run ``retain report``."""
    from retain.experiments.report import (
        is_result_directory,
        render,
        render_comparison,
        render_result,
        verdict,
    )

    import_policies(command.imports)
    if not command.dirs:
        raise ValueError(
            "give the directory to re-render, or several `retain train --out` directories to "
            "compare"
        )
    if len(command.dirs) > 1:  # runs to compare
        path, rows = render_comparison(list(command.dirs), command.to, band=command.band)
        print(f"\n{'run':<24}{'trials':>7}{'final task':>22}{'final generalization':>24}")
        for row in rows:
            print(f"{row.name:<24}{row.trials:>7}{row.task:>22}{row.generalization:>24}")
        baseline = rows[0].name
        for row in rows[1:]:
            (dt, pt), (dg, pg) = row.task_difference, row.generalization_difference
            print(
                f"{row.name} against {baseline}: task {dt:+.3f}, {verdict(dt, pt)}; "
                f"generalization {dg:+.3f}, {verdict(dg, pg)}"
            )
        print(f"\nreport: {path} (learning curves: {path.with_name('comparison.png')})")
        return
    if (command.out / "benchmark.json").exists():  # a `retain benchmark` directory
        from retain.experiments.benchmark_report import render_benchmark

        print(f"benchmark report: {render_benchmark(command.out)}")
        return
    if (command.out / "study.json").exists():  # a `retain study` directory
        from retain.experiments.study_report import render_study

        print(f"study report: {render_study(command.out)}")
        return
    if (command.out / "selection.json").exists():  # a `retain reproduce selection` directory
        from retain.experiments.selection import render_selection, stored_selection

        print(f"selection report: {render_selection(command.out, *stored_selection(command.out))}")
        return
    if is_result_directory(command.out):  # one `retain train --out` run
        path, table = render_result(command.out, band=command.band)
        print(f"\n{'':<20}{'task':>20}{'generalization':>24}")
        for what, task, general in table:
            print(f"{what:<20}{task:>20}{general:>24}")
        print(f"\nreport: {path} (learning curves: {path.with_name('learning_curves.png')})")
        return
    _print_report(*render(command.out, band=command.band))


def _print_done(done: dict[str, float]) -> None:
    print(
        f"{done['ran']} job(s) run, {done['done']} already done, in {done['seconds'] / 60:.1f} min"
    )


def _print_report(path: Path, claims: list, table: list[tuple[str, str, str]]) -> None:
    print(f"\n{'configuration':<34}{'final task':>18}{'final generalization':>24}")
    for label, task, general in table:
        print(f"{label:<34}{task:>18}{general:>24}")
    print(f"\n{'claim':<100} verdict")
    for claim in claims:
        print(f"{claim.statement[:99]:<100} {'supported' if claim.supported else 'not supported'}")
    print(f"\nreport: {path}")


@dataclasses.dataclass(frozen=True)
class OptimalCommand:
    """The near-optimal reference: MPC on the true model from the task start and every
    generalization start; mean eq. 10 reward per step per start (the pendulum: its reward)."""

    task: str = "magman"
    """The task: magman, or pendulum (the swing-up; the Magman options below do not apply).
    Only these two have the model the planner needs."""
    profile: ProfileName = "paper-text"
    """The simulator's open choices (coil positions, rail ends) of this profile."""
    n_coils: int = 3
    """Coils of the magnetic manipulator (1..4)."""
    coil_origin: float | None = None
    """Position of coil 1 [m]; None: the profile's."""
    rail_bounce: float | None = None
    """Inward speed after a rail end [m/s]; None: the profile's."""
    seed: int = 0
    """Seed of the planner's samples."""
    mpc: MPCConfig = dataclasses.field(default_factory=MPCConfig)
    """Planner settings (for the pendulum the defaults span θ̇ ∈ [-40, 40] in the grid)."""
    out: Path | None = None
    """Also write the figures to this JSON file (atomically)."""


def optimal(command: OptimalCommand) -> None:
    """Run ``retain optimal``: print the reference's score per start."""
    from retain.envs.planner import PENDULUM_MPC, reference

    if command.out is not None:
        require_room(Path(command.out).parent, 64 * 1024, "the reference")
    if command.task not in MODEL_TASKS:
        raise ValueError(
            f"the reference plans on the task's model; task {command.task!r} has none (magman "
            "and pendulum do): its runs have no near-optimal score to compare against"
        )
    mpc = command.mpc
    if command.task == "pendulum":
        magman_options = [
            name
            for name in ("coil_origin", "rail_bounce", "n_coils")
            if getattr(command, name) != OptimalCommand.__dataclass_fields__[name].default
        ]
        if magman_options or command.profile != "paper-text":
            raise ValueError(
                f"{', '.join(magman_options) or 'profile'} belong to the Magman task, not "
                "--task pendulum"
            )
        params = TrainConfig(task="pendulum").params
        mpc = PENDULUM_MPC if mpc == MPCConfig() else mpc
    else:
        config = profile_config(TrainConfig(n_coils=command.n_coils), command.profile)
        changes = {
            name: getattr(command, name)
            for name in ("coil_origin", "rail_bounce")
            if getattr(command, name) is not None
        }
        params = dataclasses.replace(config, **changes).params
    with tqdm(total=1, desc="MPC from every start", unit="run") as bar:
        result = reference(params, mpc, command.seed)
        bar.update()
    names = [
        f"task start {params.task_start}",
        *(f"generalization {s}" for s in params.generalization_starts),
    ]
    print(f"\n{'start':<34}{'MPC reward/step':>18}")
    for name, value in zip(names, result.per_start, strict=True):
        print(f"{name:<34}{value:>18.3f}")
    print(f"{'generalization (mean)':<34}{result.generalization:>18.3f}")
    print(
        f"zero {'current' if command.task == 'magman' else 'voltage'}: task "
        f"{result.zero_task:.3f}, generalization {result.zero_generalization:.3f}; "
        f"{result.seconds:.1f} s"
    )
    if command.out is not None:
        write_json(Path(command.out), result._asdict())  # a few hundred bytes
        print(f"written to {command.out}")


@dataclasses.dataclass(frozen=True)
class ExportCommand:
    """Write every result under DIR (a results, reproduction or study directory) as one tidy
    table (run, trial, episode, metric, value) or as TensorBoard scalars."""

    dir: tyro.conf.Positional[Path]
    """The directory to export (searched recursively for results)."""
    format: Literal["csv", "parquet", "tensorboard"] = "csv"
    """csv; parquet (needs pandas and pyarrow); tensorboard (event files, one run per
    configuration and trial plus the mean; needs the tb extra)."""
    out: Path | None = None
    """What to write; default DIR/metrics.csv, DIR/metrics.parquet or the directory
    DIR/tensorboard."""
    imports: Imports = ()
    """Modules that register your own policies, imported before the results are read."""


def export(command: ExportCommand) -> None:
    """Run ``retain export``."""
    from retain.experiments.export import export as export_table

    import_policies(command.imports)

    path = export_table(command.dir, command.format, command.out)
    print(f"written to {path}")


@dataclasses.dataclass(frozen=True)
class VerifyCommand:
    """Re-run a sample of a stored reproduction's or study's jobs on this machine and compare:
    bit for bit where the numerics fingerprint is the one that made them, else their
    distributions (Welch tests against the stored trials) and the claims' verdicts. Exit code
    1 where a job disagrees (this machine's trials differ), 2 where every job agrees but a
    fragile verdict moved."""

    dir: tyro.conf.Positional[Path]
    """A directory `retain reproduce` or `retain study` wrote (e.g. studies/...)."""
    jobs: int = 3
    """How many jobs to re-run (one per configuration, chosen with --sample-seed)."""
    sample_seed: int = 0
    """Seed of the choice of jobs."""
    workers: int | Literal["auto"] = 1
    """Jobs run at once, each in its own process pinned to its own cores; auto = one per core."""
    keep: Path | None = None
    """Keep the re-run copy of the directory here (default: a temporary directory, removed)."""
    progress: bool = True
    """Show progress bars."""


def verify(command: VerifyCommand) -> None:
    """Run ``retain verify``: print the table; exit 1 where a job disagrees, 2 where only a
    verdict moved."""
    from retain.experiments.verify import verify as verify_directory

    found = verify_directory(
        command.dir,
        jobs=command.jobs,
        seed=command.sample_seed,
        workers=command.workers,
        progress=command.progress,
        keep=command.keep,
    )
    print(found.table())
    if found.outcome != "agrees":
        raise SystemExit(1 if found.outcome == "differs" else 2)


@dataclasses.dataclass(frozen=True)
class InfoCommand:
    """Print retain's version, the numerics fingerprint (what decides a result's bits) and the
    compile cache in use."""


def info(command: InfoCommand | None = None) -> None:
    """Run ``retain info`` (also ``retain --version``)."""
    import retain
    from retain.compile_cache import compile_cache_dir
    from retain.numerics import format_fingerprint, machine_id

    print(f"retain {retain.__version__}")
    print(format_fingerprint())
    cache = compile_cache_dir()
    print(f"compile cache    {'off' if cache is None else cache / machine_id()}")


#: Subcommand name -> (config dataclass, function that runs it).
COMMANDS: dict[str, tuple[type, Callable[[Any], object]]] = {
    "train": (TrainCommand, train),
    "reproduce": (ReproduceCommand, reproduce),
    "report": (ReportCommand, report),
    "study": (StudyCommand, study),
    "benchmark": (BenchmarkCommand, benchmark),
    "optimal": (OptimalCommand, optimal),
    "export": (ExportCommand, export),
    "rollout": (RolloutConfig, rollout),
    "verify": (VerifyCommand, verify),
    "info": (InfoCommand, info),
}


def _argument(args: list[str], flag: str) -> str | None:
    """The value of ``flag`` (e.g. ``--profile``) in ``args`` (last one wins), or None."""
    value = None
    for i, arg in enumerate(args):
        if arg == flag and i + 1 < len(args):
            value = args[i + 1]
        elif arg.startswith(f"{flag}="):
            value = arg.partition("=")[2]
    return value


def _imports_argument(args: list[str]) -> tuple[str, ...]:
    """The modules of ``--import`` in ``args`` (the values up to the next flag)."""
    modules: list[str] = []
    for i, arg in enumerate(args):
        if arg == "--import":
            modules.extend(itertools.takewhile(lambda a: not a.startswith("-"), args[i + 1 :]))
        elif arg.startswith("--import="):
            modules.append(arg.partition("=")[2])
    return tuple(modules)


def train_defaults(args: list[str]) -> TrainConfig:
    """The config whose values ``retain train ARGS`` starts from (flags given explicitly win):
    the agent's defaults on the task, its tuned entry if the pair has one
    (:mod:`retain.engine.tuned`), then ``--profile``'s values. ``args`` are the train
    command's; an agent or task that is not a name gives the plain defaults (the parse then
    names the problem)."""
    from retain.engine.tuned import tuned_config

    try:
        import_policies(_imports_argument(args))
        base = TrainConfig(
            agent=_argument(args, "--agent") or "ddpg", task=_argument(args, "--task") or "magman"
        )
    except ValueError:
        base = TrainConfig()
    base, _ = tuned_config(base)
    profile = _argument(args, "--profile")
    return profile_config(base, profile) if profile in PROFILES else base


def _box_sections(box: str) -> list[str]:
    """The text of each section of one of tyro's error boxes (title first), each section's
    wrapped lines joined again. tyro draws the box in UTF-8 or, where stdout is not UTF-8, as
    a title over a rule of dashes; colours are ANSI codes."""
    sections: list[list[str]] = [[]]
    for raw in re.sub(r"\x1b\[[0-9;]*m", "", box).splitlines():
        text = raw.strip().strip("│╭╮╰╯").strip()
        if not text:
            continue
        if not text.strip("─-"):  # a rule between sections (or the box's bottom)
            sections.append([])
        elif raw.strip().startswith("╭"):  # the title, drawn into the top of the box
            sections[-1].append(text.strip("─ "))
            sections.append([])
        else:
            sections[-1].append(text)
    return [" ".join(lines) for lines in sections if lines]


def _usage_error(box: str, command: str) -> str:
    """tyro's multi-line error box as the house style: ``retain <command>: <what is wrong>``,
    then one hint line (the closest option, or the subcommands) pointing to ``--help``."""
    sections = _box_sections(box)
    if len(sections) < 2:
        return box.rstrip()  # not a box: as tyro printed it
    what = sections[1]
    head, sep, rest = what.partition(": ")
    if sep and head.startswith("Error parsing ") and " --" not in head:
        what = rest  # "Error parsing TrainCommand: ...": the config refused a value
    hint = ""
    for section in sections[2:]:
        if section.startswith("Perhaps you meant:"):
            options = [w for w in section.split() if w.startswith("--")]
            hint = f"did you mean {options[0]}? " if options else ""
            break
        if section.startswith("Available subcommands:"):
            hint = f"{section[:1].lower()}{section[1:]}; "
            break
    prog = f"retain {command}" if command else "retain"
    return f"{prog}: {what}\n  {hint}see {prog} --help"


def _parse(args: list[str]) -> Any:
    """The command's config from ``args`` (tyro), a usage error as one line and a hint (exit
    2) rather than tyro's box; --help as tyro prints it."""
    import contextlib
    import io

    command = args[0] if args and args[0] in COMMANDS else ""
    captured = io.StringIO()
    try:
        with contextlib.redirect_stderr(captured):
            return _tyro_parse(args)
    except SystemExit as stop:
        if stop.code in (0, None):
            sys.stderr.write(captured.getvalue())
            raise
        print(_usage_error(captured.getvalue(), command), file=sys.stderr)
        raise SystemExit(2) from None


def _tyro_parse(args: list[str]) -> Any:
    if args[:1] == ["train"]:
        # the agent's defaults, its tuned entry on the task and --profile's values become the
        # defaults, so explicit flags still win
        default = train_command(train_defaults(args[1:]))
        return tyro.cli(
            TrainCommand, args=args[1:], default=default, prog="retain train", description=None
        )
    return tyro.extras.subcommand_cli_from_dict(
        {name: config_type for name, (config_type, _) in COMMANDS.items()},
        args=args,
        prog="retain",
        description="retain: experience retention for deep RL (de Bruin et al., IROS 2016).",
    )


def main(argv: list[str] | None = None) -> None:
    """Entry point of the ``retain`` command."""
    args = sys.argv[1:] if argv is None else argv
    if args in (["--version"], ["-V"]):
        info()
        return
    config = _parse(list(args))
    name, run = next(
        (name, run) for name, (kind, run) in COMMANDS.items() if isinstance(config, kind)
    )
    try:
        enable_compile_cache()  # each program compiles once per machine (RETAIN_COMPILE_CACHE)
        run(config)
    except OutputError as error:  # no room or no permission: one line, no traceback
        print(f"retain {name}: {error}", file=sys.stderr)
        raise SystemExit(1) from None
    except (ValueError, MemoryError) as error:  # found past parsing, or a config refused
        print(f"retain {name}: {error}\n  see retain {name} --help", file=sys.stderr)
        raise SystemExit(2) from error
    except KeyboardInterrupt:  # Ctrl-C: a message and the shell's code, not a traceback
        print(
            "retain: interrupted; results already written are kept (reproduce, study, "
            "benchmark and selection resume where they stopped when run again)",
            file=sys.stderr,
        )
        raise SystemExit(130) from None


if __name__ == "__main__":
    main()
