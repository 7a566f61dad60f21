"""A sweep's jobs and its record: what runs, where its results go, what is done.

Layout of a reproduction directory::

    DIR/sweep.json                                what was asked (figures, scale, seed)
    DIR/runs/<run name>/trials-<i0>-<i1>/          one results directory per job

A job is done when its results directory reads back (checksums match) with the expected config;
an interrupted job leaves only a staging directory, which is ignored and redone. Rerunning the
same command therefore skips finished jobs and redoes only the unfinished one. Who runs the
jobs is :mod:`retain.experiments.workers`; :mod:`retain.experiments.sweep` puts both together.
"""

from __future__ import annotations

import dataclasses
import functools
import os
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from retain.engine.config import TrainConfig
from retain.engine.driver import relative_cost
from retain.engine.profiles import PROFILES
from retain.engine.results import RunResult, join_named, read_result
from retain.experiments.figures import FIGURES, SCALE_SPECS, Run, all_runs, figures
from retain.persist import read_checked, write_json

__all__ = [
    "SWEEP_FORMAT",
    "SWEEP_VERSION",
    "Job",
    "check_sweep_file",
    "collect",
    "is_done",
    "longest_first",
    "plan",
    "read_sweep_file",
    "reference_tasks",
    "same_run",
    "write_sweep_file",
]

SWEEP_FORMAT = "retain.sweep"
SWEEP_VERSION = 1


@dataclasses.dataclass(frozen=True)
class Job:
    """Trials [first, last) of one run."""

    run: Run
    first: int
    last: int

    def path(self, out: Path) -> Path:
        """Where this job's results directory lives."""
        return out / "runs" / self.run.name / f"trials-{self.first:03d}-{self.last:03d}"


def plan(which: str, scale: str, seed: int = 0, profile: str = "paper-text") -> list[Job]:
    """Every job of the named figures at ``scale``: each run split into trial batches."""
    batch = SCALE_SPECS[scale].trial_batch
    jobs = []
    for r in all_runs(which, scale, seed, profile):
        for first in range(0, r.config.trials, batch):
            jobs.append(Job(r, first, min(first + batch, r.config.trials)))
    return jobs


def is_done(job: Job, out: Path) -> bool:
    """Whether the job's results exist, are intact and are for this job's config."""
    path = job.path(out)
    if not path.exists():
        return False
    try:
        result = read_result(path)
    except ValueError:
        return False  # damaged or incomplete: redo
    return same_run(result.config, job.run.config) and result.first_trial == job.first


def same_run(held: TrainConfig, wanted: TrainConfig) -> bool:
    """Whether results trained under ``held`` are trials of ``wanted``: the same config but
    perhaps another trial count (trial i's key does not depend on it, so a run extended to
    more trials keeps the jobs it has)."""
    if held.trials == wanted.trials:
        return held == wanted
    return dataclasses.replace(held, trials=wanted.trials) == wanted


def read_sweep_file(out: str | os.PathLike) -> dict:
    """The record of what a reproduction directory holds: format, scale, seed, figures,
    profile ("paper-text" for records written before profiles existed).

    ValueError if there is none, or it is damaged or not retain's.
    """
    return read_checked(
        Path(out) / "sweep.json",
        SWEEP_FORMAT,
        SWEEP_VERSION,
        "reproduction",
        lambda held: (
            held.get("scale") in SCALE_SPECS
            and isinstance(held.get("seed"), int)
            and isinstance(held.get("figures"), list)
            and all(f in FIGURES for f in held["figures"])
            and held.setdefault("profile", "paper-text") in PROFILES
        ),
    )


def check_sweep_file(out: Path, which: str, scale: str, seed: int, profile: str) -> list[str]:
    """Refuse to mix two different sweeps in one directory; returns the figures it will hold."""
    if not (out / "sweep.json").exists():
        return list(figures(which))
    held = read_sweep_file(out)
    if (held["scale"], held["seed"], held["profile"]) != (scale, seed, profile):
        raise ValueError(
            f"{out} holds a sweep with scale={held['scale']!r}, seed={held['seed']!r}, "
            f"profile={held['profile']!r}; use another --out for scale={scale!r}, "
            f"seed={seed!r}, profile={profile!r}"
        )
    return sorted(set(held["figures"]) | set(figures(which)))


def write_sweep_file(
    out: Path, scale: str, seed: int, figures_held: list[str], profile: str
) -> None:
    """Record what this directory holds (atomically)."""
    out.mkdir(parents=True, exist_ok=True)
    record = {
        "format": SWEEP_FORMAT,
        "version": SWEEP_VERSION,
        "scale": scale,
        "seed": seed,
        "figures": figures_held,
        "profile": profile,
    }
    write_json(out / "sweep.json", record)


def longest_first(jobs: list[Job]) -> list[Job]:
    """``jobs`` ordered by estimated compute, largest first (ties keep their order), so that
    parallel workers finish together instead of one running the last long job alone."""
    return sorted(jobs, key=lambda job: -(job.last - job.first) * relative_cost(job.run.config))


def reference_tasks(
    jobs: list[Job], out: str | os.PathLike, seed: int
) -> tuple[Callable[[], Any], ...]:
    """One task per near-optimal reference that the report of ``jobs`` will need and ``out``
    does not hold yet (:func:`retain.experiments.optimal.cached_reference`)."""
    from retain.experiments.optimal import cached_reference, reference_path

    tasks: dict[Path, Callable[[], Any]] = {}
    for config in {job.run.config: None for job in jobs}:  # each config once, in order
        path = reference_path(config, out, seed)
        if path not in tasks and not path.exists():
            tasks[path] = functools.partial(cached_reference, config, out, seed)
    return tuple(tasks.values())


def collect(r: Run, out: str | os.PathLike) -> RunResult:
    """All trials of run ``r`` from its jobs' results directories, merged in trial order."""
    out = Path(out)
    folder = out / "runs" / r.name
    parts = sorted(
        (read_result(path) for path in folder.glob("trials-*") if path.is_dir()),
        key=lambda result: result.first_trial,
    )
    parts = [
        p
        for p in parts
        if same_run(p.config, r.config) and p.first_trial + p.task.shape[0] <= r.config.trials
    ]
    covered = sum(p.task.shape[0] for p in parts)
    if covered != r.config.trials:
        raise ValueError(
            f"{folder} holds {covered} of {r.config.trials} trials; rerun the same "
            "`retain reproduce` or `retain study` command to finish it"
        )
    merged = {
        name: np.concatenate([getattr(p, name) for p in parts], axis=0)
        for name in ("task", "generalization", "train_reward")
    }
    saturation = (
        np.concatenate([p.saturation for p in parts], axis=0)
        if parts and all(p.saturation is not None for p in parts)
        else None
    )
    prints = [p.numerics for p in parts]
    return RunResult(
        config=r.config,
        seconds=sum(p.seconds for p in parts),
        passive=join_named([p.passive for p in parts]),
        saturation=saturation,
        kernel=join_named([p.kernel for p in parts]),
        filled=join_named([p.filled for p in parts]),
        # the fingerprint that made every part; None if one lacks it or they differ
        numerics=prints[0] if prints and all(n == prints[0] for n in prints) else None,
        **merged,
    )
