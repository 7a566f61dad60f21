"""``retain reproduce``: the paper's figures (or the authors' 2018 selection table) from one
command."""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Literal

import tyro

from retain.cli._common import (
    _print_done,
    _print_report,
    sweep_options,
)
from retain.engine.profiles import ProfileName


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
        **sweep_options(command),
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
        tasks=tasks,
        samplings=samplings,
        **sweep_options(command),
    )
    _print_done(done)
    path = render_selection(command.out, command.scale, command.seed, tasks, samplings)
    print(path.read_text())
    print(f"report: {path}")
