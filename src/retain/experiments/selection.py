"""Experience selection side by side (the authors' JMLR 2018 study, docs/selection.md): every
retention rule × every sampling rule, on Magman and on the pendulum swing-up, one table.

Rows: FIFO, Expl(0.25), Expl(0.5), Expl(1.2), TDE(1.2), Reservoir, FULL. Sampling: Uniform,
PER (rank-based), PER+IS, Uniform+FIS. Protocol: a memory of 10,000 experiences (FULL: every
experience of the run, 400,000 at paper scale), the authors' exploration (clipped random walk,
ε linear to a floor of 0.1 at a quarter of training), fan-in output layers, 2000 episodes.

Scores are the training episodes' 10 × mean reward per step in the authors' reward scale
(Magman: eq. 10 / 10, so the score is eq. 10 per step; pendulum: its reward). Columns, over the
last half of training (the last 1000 episodes at paper scale): mean (over trials of each
trial's mean), % good (share of episodes scoring > -0.4) and subopt (best score minus the
near-optimal reference's). Bold: the best mean and every mean a one-way ANOVA does not tell
from it (p >= 0.1).
"""

from __future__ import annotations

import dataclasses
import os
from pathlib import Path
from typing import Any, Literal

import numpy as np
from scipy import stats as scipy_stats

from retain.agents.ddpg import DDPGConfig
from retain.engine.config import TrainConfig
from retain.engine.exploration import ExplorationConfig
from retain.engine.results import RunResult
from retain.experiments.figures import Run, ScaleSpec
from retain.experiments.jobs import is_done
from retain.experiments.stats import greater
from retain.experiments.sweep import Backend, Job, collect, execute_jobs, reference_tasks
from retain.persist import read_checked, write_atomic, write_json

SELECTION_FORMAT = "retain.selection"
SELECTION_VERSION = 1

#: (name, label, overrides) of each retention row.
RETENTIONS: tuple[tuple[str, str, dict[str, Any]], ...] = (
    ("fifo", "FIFO", {"memory": "fifo"}),
    ("expl-0.25", "Expl(0.25)", {"memory": "expl", "rank_alpha": 0.25}),
    ("expl-0.5", "Expl(0.5)", {"memory": "expl", "rank_alpha": 0.5}),
    ("expl-1.2", "Expl(1.2)", {"memory": "expl", "rank_alpha": 1.2}),
    ("tde-1.2", "TDE(1.2)", {"memory": "tde-rank", "rank_alpha": 1.2}),
    ("reservoir", "Reservoir", {"memory": "reservoir"}),
    ("full", "FULL", {"memory": "full"}),
)
#: (name, label, TrainConfig.sampling) of each sampling column group.
SAMPLINGS: tuple[tuple[str, str, str], ...] = (
    ("uniform", "Uniform", "uniform"),
    ("per", "PER", "rank"),
    ("per-is", "PER+IS", "rank-is"),
    ("fis", "Uniform+FIS", "fis"),
)
SELECTION_TASKS: tuple[str, ...] = ("magman", "pendulum")
#: A training episode is "good" when its score exceeds this (JMLR 2018).
GOOD_SCORE = -0.4
#: Bold: means a one-way ANOVA against the best does not tell apart at this level.
ANOVA_LEVEL = 0.1
#: Score = SCORE_FACTOR[task] x the engine's training reward per step (see the module doc).
SCORE_FACTOR = {"magman": 1.0, "pendulum": 10.0}


#: The selection table's scales (the 2018 study's memories of 10,000 experiences).
SELECTION_SCALES: dict[str, ScaleSpec] = {
    "paper": ScaleSpec(trials=30, episodes=2000, eval_every=20, trial_batch=10, capacity=10_000),
    "quick": ScaleSpec(trials=10, episodes=300, eval_every=20, trial_batch=10, capacity=10_000),
    "smoke": ScaleSpec(
        trials=2,
        episodes=4,
        eval_every=2,
        trial_batch=2,
        capacity=100,
        steps=40,
        updates_per_episode=8,
    ),
}


def base_config(task: str, scale: str, seed: int = 0) -> TrainConfig:
    """The protocol's config for ``task`` at ``scale`` (uniform FIFO)."""
    s = SELECTION_SCALES[scale]
    exploration = ExplorationConfig(
        process="random_walk", schedule="linear", slope=0.9 / (0.25 * s.episodes), floor=0.1
    )
    return TrainConfig(
        task=task,
        capacity=s.capacity,
        trials=s.trials,
        episodes=s.episodes,
        eval_every=s.eval_every,
        steps=s.steps,
        seed=seed,
        ddpg=DDPGConfig(updates_per_episode=s.updates_per_episode, last_layer_init="fan_in"),
        exploration=exploration,
        **(
            {"coil_origin": 0.0, "rail_bounce": 0.001, "rail_penalty": 10.0, "reward_scale": 0.1}
            if task == "magman"
            else {}
        ),
    )


SAMPLING_NAMES: tuple[str, ...] = tuple(name for name, _, _ in SAMPLINGS)


def _require_subset(what: str, chosen: tuple[str, ...], known: tuple[str, ...]) -> None:
    unknown = [c for c in chosen if c not in known]
    if unknown or not chosen:
        raise ValueError(f"unknown {what} {unknown or list(chosen)!r}; choose from {known}")


def selection_runs(
    scale: str,
    seed: int = 0,
    tasks: tuple[str, ...] = SELECTION_TASKS,
    samplings: tuple[str, ...] = SAMPLING_NAMES,
) -> tuple[Run, ...]:
    """Every run of the table: task × retention × sampling, named "<task>-<row>-<sampling>";
    ``tasks`` and ``samplings`` (column names: uniform, per, per-is, fis) choose a part."""
    if scale not in SELECTION_SCALES:
        raise ValueError(f"unknown scale {scale!r}; choose from {tuple(SELECTION_SCALES)}")
    _require_subset("task(s)", tasks, SELECTION_TASKS)
    _require_subset("sampling(s)", samplings, SAMPLING_NAMES)
    runs = []
    for task in tasks:
        base = base_config(task, scale, seed)
        for row, row_label, overrides in RETENTIONS:
            changes = dict(overrides)
            if row == "full":
                changes["capacity"] = base.episodes * base.steps  # every experience of the run
            for col, col_label, sampling in SAMPLINGS:
                if col not in samplings:
                    continue
                config = dataclasses.replace(base, sampling=sampling, **changes)
                runs.append(Run(f"{task}-{row}-{col}", f"{row_label}, {col_label}", config))
    return tuple(runs)


def jobs_of(runs: tuple[Run, ...], scale: str) -> list[Job]:
    """Each run split into trial batches."""
    batch = SELECTION_SCALES[scale].trial_batch
    return [
        Job(r, first, min(first + batch, r.config.trials))
        for r in runs
        for first in range(0, r.config.trials, batch)
    ]


def _check_record(out: Path, scale: str, seed: int) -> None:
    path = out / "selection.json"
    if not path.exists():
        return
    held = read_checked(path, SELECTION_FORMAT, SELECTION_VERSION, "selection study")
    if (held.get("scale"), held.get("seed")) != (scale, seed):
        raise ValueError(
            f"{out} holds a selection study with scale={held.get('scale')!r}, "
            f"seed={held.get('seed')!r}; use another --out for scale={scale!r}, seed={seed!r}"
        )


def stored_selection(
    out: str | os.PathLike,
) -> tuple[str, int, tuple[str, ...], tuple[str, ...]]:
    """(scale, seed, tasks, samplings) of the selection study in ``out``: the scale and seed
    its selection.json records, and the part of the table its jobs hold (the tasks with a
    finished column, the samplings finished for each of them), as ``--tasks`` and
    ``--samplings`` chose it. ValueError if there is no study or no finished column."""
    out = Path(out)
    path = out / "selection.json"
    if not path.exists():
        raise ValueError(f"{out} holds no selection study (no selection.json)")
    held = read_checked(path, SELECTION_FORMAT, SELECTION_VERSION, "selection study")
    scale, seed = held["scale"], held["seed"]
    done = {
        (task, sampling): all(
            is_done(job, out)
            for job in jobs_of(selection_runs(scale, seed, (task,), (sampling,)), scale)
        )
        for task in SELECTION_TASKS
        for sampling in SAMPLING_NAMES
    }
    tasks = tuple(t for t in SELECTION_TASKS if any(done[t, s] for s in SAMPLING_NAMES))
    samplings = tuple(s for s in SAMPLING_NAMES if tasks and all(done[t, s] for t in tasks))
    if not samplings:
        raise ValueError(f"{out}: no column of the selection table is finished for every task")
    return scale, seed, tasks, samplings


def execute_selection(
    scale: str,
    out: str | os.PathLike,
    seed: int = 0,
    tasks: tuple[str, ...] = SELECTION_TASKS,
    samplings: tuple[str, ...] = SAMPLING_NAMES,
    backend: Backend = "local",
    progress: bool = True,
    address: str | None = None,
    workers: int | Literal["auto"] = 1,
) -> dict[str, float]:
    """Run every unfinished job of the table (resumable, as ``retain reproduce``)."""
    out = Path(out)
    runs = selection_runs(scale, seed, tasks, samplings)
    _check_record(out, scale, seed)
    record = {
        "format": SELECTION_FORMAT,
        "version": SELECTION_VERSION,
        "scale": scale,
        "seed": seed,
    }
    jobs = jobs_of(runs, scale)
    return execute_jobs(
        jobs,
        out,
        backend,
        progress,
        address,
        workers,
        lambda: write_json(out / "selection.json", record),
        reference_tasks(jobs, out, seed),
    )


@dataclasses.dataclass(frozen=True)
class Cell:
    """One configuration's columns."""

    mean: float
    good: float
    subopt: float
    per_trial: np.ndarray  # (trials,) each trial's mean score over the window
    seconds: float


def cell(result: RunResult, reference: float) -> Cell:
    """The table's columns for one configuration; ``reference``: the near-optimal score."""
    scores = result.train_reward * SCORE_FACTOR[result.config.task]  # (trials, episodes)
    window = scores[:, scores.shape[1] // 2 :]
    return Cell(
        mean=float(np.mean(window)),
        good=float(np.mean(window > GOOD_SCORE)),
        subopt=float(np.max(window) - reference),
        per_trial=np.mean(window, axis=1),
        seconds=result.seconds,
    )


def bold(cells: dict[str, Cell]) -> set[str]:
    """The best mean and those a one-way ANOVA against it does not tell apart (p >= 0.1)."""
    best = max(cells, key=lambda name: cells[name].mean)
    chosen = {best}
    for name, c in cells.items():
        if name == best:
            continue
        a, b = cells[best].per_trial, c.per_trial
        if len(a) < 2 or len(b) < 2 or (np.ptp(a) == 0 and np.ptp(b) == 0):
            same = bool(np.mean(a) == np.mean(b))
        else:
            same = bool(scipy_stats.f_oneway(a, b).pvalue >= ANOVA_LEVEL)
        if same:
            chosen.add(name)
    return chosen


def conclusions(cells: dict[str, dict[str, Cell]], samplings: tuple[str, ...]) -> list[str]:
    """The authors' published conclusions (JMLR 2018), each decided on ``cells`` (task ->
    configuration -> :class:`Cell`) with the tests the table uses."""
    lines = []
    winners = {task: max(c, key=lambda name: c[name].mean) for task, c in cells.items()}
    rows = {task: name.removeprefix(f"{task}-") for task, name in winners.items()}
    if len(cells) > 1:
        same = len(set(rows.values())) == 1
        everywhere = all(
            f"{task}-{next(iter(rows.values()))}" in bold(c) for task, c in cells.items()
        )
        verdict = "not supported" if same or everywhere else "supported"
        best = ", ".join(f"{task}: {row}" for task, row in rows.items())
        lines.append(
            f"- *No single strategy wins everywhere*: **{verdict}** (best mean per task: {best}"
            + ("; the same configuration is best or bold on every task" if everywhere else "")
            + ")."
        )
    if "uniform" in samplings:
        for task, c in cells.items():
            fifo = c[f"{task}-fifo-uniform"]
            parts = []
            for row, label, _ in RETENTIONS:
                if not row.startswith("expl"):
                    continue
                test = greater(
                    c[f"{task}-{row}-uniform"].per_trial, fifo.per_trial, (label, "FIFO"), task
                )
                mark = "better" if test.supported() else "not better"
                parts.append(f"{label} {test.mean_a:.3f} {mark} (p = {test.p_value:.2g})")
            lines.append(
                f"- *Exploration-based retention helps when exploration decays* ({task}, uniform "
                f"sampling, FIFO {fifo.mean:.3f}; Welch, one-sided, p < 0.05): " + "; ".join(parts)
            )
        for task, c in cells.items():
            full = f"{task}-full-uniform"
            verdict = "supported" if full not in bold(c) else "not supported"
            lines.append(
                f"- *FULL is not always best* ({task}): **{verdict}** (FULL, uniform: "
                f"{c[full].mean:.3f}; best: {winners[task].removeprefix(task + '-')} "
                f"{c[winners[task]].mean:.3f})."
            )
    return lines


def render_selection(
    out: str | os.PathLike,
    scale: str,
    seed: int = 0,
    tasks: tuple[str, ...] = SELECTION_TASKS,
    samplings: tuple[str, ...] = SAMPLING_NAMES,
) -> Path:
    """Write DIR/report.md (the table per task, the per-configuration times, the authors'
    conclusions decided) and, with uniform sampling, DIR/selection-curves.png (FULL against
    FIFO); returns the report's path. Every job of the chosen part must be done."""
    from retain.experiments import plots
    from retain.experiments.optimal import cached_reference

    out = Path(out)
    runs = selection_runs(scale, seed, tasks, samplings)
    results = {r.name: collect(r, out) for r in runs}
    columns = [(name, label) for name, label, _ in SAMPLINGS if name in samplings]
    lines = [
        f"# Experience selection: retention × sampling ({scale} scale, seed {seed})",
        "",
        "Score: 10 × mean reward per step of the training episodes in the authors' reward scale "
        "(Magman: eq. 10 per step). Over the last half of training: **mean** (over trials), "
        f"**% good** (episodes scoring > {GOOD_SCORE}), **subopt** (best episode minus the "
        "near-optimal reference). Bold: the best mean of the task and every mean a one-way "
        f"ANOVA does not tell from it (p ≥ {ANOVA_LEVEL}). Protocol: docs/selection.md.",
        "",
    ]
    curves, all_cells = [], {}
    for task in tasks:
        first = next(r for r in runs if r.config.task == task).config
        ref_score = cached_reference(first, out, seed).task * SCORE_FACTOR[task]
        cells = {
            f"{task}-{row}-{col}": cell(results[f"{task}-{row}-{col}"], ref_score)
            for row, _, _ in RETENTIONS
            for col, _ in columns
        }
        all_cells[task] = cells
        strong = bold(cells)
        lines += [
            f"## {task} ({first.trials} trials × {first.episodes} episodes; near-optimal "
            f"score {ref_score:.3f})",
            "",
            "| retention | "
            + " | ".join(f"{label} mean / % good / subopt" for _, label in columns)
            + " |",
            "| --- |" + " --- |" * len(columns),
        ]
        for row, row_label, _ in RETENTIONS:
            parts = []
            for col, _ in columns:
                name = f"{task}-{row}-{col}"
                c = cells[name]
                mean = f"**{c.mean:.3f}**" if name in strong else f"{c.mean:.3f}"
                parts.append(f"{mean} / {100 * c.good:.0f}% / {c.subopt:.3f}")
            lines.append(f"| {row_label} | " + " | ".join(parts) + " |")
        lines += [
            "",
            "Training time per configuration (min, all trials; "
            f"total {sum(c.seconds for c in cells.values()) / 60:.1f} min):",
            "",
            "| retention | " + " | ".join(label for _, label in columns) + " |",
            "| --- |" + " --- |" * len(columns),
        ]
        for row, row_label, _ in RETENTIONS:
            times = [f"{cells[f'{task}-{row}-{col}'].seconds / 60:.1f}" for col, _ in columns]
            lines.append(f"| {row_label} | " + " | ".join(times) + " |")
        lines.append("")
        if "uniform" in samplings:
            fifo, full = results[f"{task}-fifo-uniform"], results[f"{task}-full-uniform"]
            curves.append((task, fifo, full, ref_score))
    lines += ["## The authors' conclusions, decided on this table", ""]
    lines += [*conclusions(all_cells, samplings), ""]
    if curves:
        plots.selection_curves(curves, out / "selection-curves", SCORE_FACTOR)
        lines += ["![FULL against FIFO](selection-curves.png)", ""]
    path = out / "report.md"
    write_atomic(path, "\n".join(lines).encode())
    return path
