"""``retain study``: a sensitivity study of the paper's claims."""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Literal

import tyro

from retain.cli._common import (
    _print_done,
    sweep_options,
)
from retain.engine.profiles import ProfileName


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
        **sweep_options(command),
    )
    _print_done(done)
    print(f"study report: {render_study(command.out)}")
