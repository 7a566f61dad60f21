"""``retain benchmark``: tasks × agents × regimes × memories."""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Literal

from retain.cli._common import (
    Imports,
    _print_done,
    import_policies,
    sweep_options,
)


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
        **sweep_options(command),
    )
    _print_done(done)
    print(f"benchmark report: {render_benchmark(command.out)}")
