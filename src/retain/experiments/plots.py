"""Figures 3-5 as PNG and PDF: learning curves with confidence bands, state-space density maps."""

from __future__ import annotations

import io
from collections.abc import Sequence
from pathlib import Path

import matplotlib

matplotlib.use("Agg")  # files only; never needs a display

import matplotlib.pyplot as plt
import numpy as np
from matplotlib.ticker import MaxNLocator

from retain.box import Box
from retain.engine.results import RunResult
from retain.envs.magman import MagmanParams
from retain.experiments.figures import Run
from retain.experiments.stats import collapsed, final, iqm_band, t_band
from retain.memory.diagnostics import coverage, density_map
from retain.persist import write_atomic

#: One colour per method, the same in every figure.
COLORS: dict[str, str] = {
    "fifo": "#1f77b4",
    "hypothetical-a0.5": "#2ca02c",
    "hypothetical-a1": "#9467bd",
    "tde": "#d62728",
    "dual-b0.25": "#ff7f0e",
    "dual-b0.5": "#8c564b",
    "dual-b0.75": "#e377c2",
    "fifo-4000": "#7f7f7f",
    "passive-fifo": "#1f77b4",
    "passive-tde": "#d62728",
    "passive-kde": "#ff7f0e",
}


def _save(fig: plt.Figure, stem: Path) -> list[Path]:
    paths = []
    for suffix in (".png", ".pdf"):
        buffer = io.BytesIO()
        fig.savefig(buffer, format=suffix[1:], dpi=150, bbox_inches="tight")
        paths.append(write_atomic(stem.with_suffix(suffix), buffer.getvalue()))
    plt.close(fig)
    return paths


def learning_curves(
    results: Sequence[tuple[Run, RunResult]],
    title: str,
    stem: Path,
    band: str = "t",
    level: float = 0.9,
    reference: tuple[float, float] | None = None,
    every_trial: bool = False,
    unit: tuple[str, float] = ("mean reward per step", 1.0),
    colors: Sequence[str] | None = None,
) -> list[Path]:
    """Task and generalization performance against episodes, mean (or IQM) and a band.
    ``unit``: the y axis' label and the factor on the recorded per-step scores
    (:func:`~retain.envs.task.score_unit`). ``colors``: one per run (default: the house colour
    of each run's name).

    ``band="t"``: mean and ``level`` t-interval over trials; ``band="iqm"``: interquartile mean
    and a bootstrap interval. ``reference``: (task, generalization) of the near-optimal
    controller, drawn dashed. ``every_trial``: each trial's curve too, thin. Writes
    ``stem``.png and ``stem``.pdf; returns their paths.
    """
    fig, axes = plt.subplots(1, 2, figsize=(11, 4.4), sharex=True, layout="constrained")
    for ax, measure, heading in (
        (axes[0], "task", "(a) task performance"),
        (axes[1], "generalization", "(b) generalization performance"),
    ):
        for i, (run, result) in enumerate(results):
            curves = unit[1] * getattr(result, measure)
            centre, low, high = (iqm_band if band == "iqm" else t_band)(curves, level)
            x = result.eval_episodes
            style = "--" if run.name == "fifo-4000" else "-"
            color = COLORS.get(run.name) if colors is None else colors[i]
            if every_trial:
                for curve in curves:
                    ax.plot(x, curve, "-", color=color or "#1f77b4", alpha=0.3, linewidth=0.6)
            ax.plot(x, centre, style, color=color, label=run.label, linewidth=1.6)
            ax.fill_between(x, low, high, color=color, alpha=0.18, linewidth=0)
        if reference is not None:
            value = reference[0 if measure == "task" else 1]
            ax.axhline(value, color="black", linestyle="--", linewidth=1.0, label="MPC reference")
        ax.set_title(heading)
        ax.set_xlabel("episode")
        ax.set_ylabel(unit[0])
        ax.grid(alpha=0.3)
    n = results[0][1].task.shape[0]
    what = "mean and" if band == "t" else "IQM and bootstrap"
    fig.suptitle(f"{title} ({what} {level:.0%} confidence band, {n} trials)")
    axes[1].legend(loc="lower right", fontsize=8)
    return _save(fig, stem)


def coverages(states: np.ndarray, box: Box, bins: int = 20) -> np.ndarray:
    """Grid coverage of each trial's memory over the task's state ``box`` (``bins`` cells per
    dimension). (trials, n, S) -> (trials,)."""
    return np.array([coverage(s, box, bins=bins) for s in states])


def density_maps(result: RunResult, stem: Path, C: float = 40.0, trial: int = 0) -> list[Path]:
    """Fig. 4: density of FIFO, TDE and KDE memories' states after training, one trial shown.

    The density is eq. 7's kernel over the first two state dimensions ((y, ẏ) on Magman)
    normalized to [-1, 1] by the task's state box; C = 40 (σ = 0.16 of the half-range) resolves
    more detail in 2-D than the retention's C does in 5-D. Titles give each memory's grid
    coverage, mean ± sd over all trials.
    """
    params = result.config.params
    box = params.state_box
    if box.dim != 2:
        raise ValueError(f"density maps need a 2-D state space, {result.config.task} has {box.dim}")
    magman = isinstance(params, MagmanParams)
    names = (("fifo", "(a) FIFO"), ("tde", "(b) TDE"), ("kde", "(c) KDE (distribution-based)"))
    fig, axes = plt.subplots(1, 3, figsize=(14, 4.6), sharey=True, layout="constrained")
    extent = (box.low[0], box.high[0], box.low[1], box.high[1])
    image = None
    for ax, (name, heading) in zip(axes, names, strict=True):
        states = result.passive[name]
        _, _, density = density_map(states[trial], box, C=C, resolution=120)
        image = ax.imshow(
            density, origin="lower", extent=extent, aspect="auto", cmap="viridis", vmin=0.0
        )
        cover = coverages(states, box)
        ax.set_title(f"{heading}\ncoverage {cover.mean():.2f} ± {cover.std():.2f}")
        ax.set_xlabel("position y [m]" if magman else "state 0")
        ax.xaxis.set_major_locator(MaxNLocator(5))
        if magman:
            ax.axvline(params.y_ref, color="white", linewidth=0.8, linestyle=":")
    axes[0].set_ylabel("velocity ẏ [m/s]" if magman else "state 1")
    fig.colorbar(
        image, ax=axes, label=f"kernel density (eq. 7 kernel, C = {C:g})", shrink=0.9, pad=0.01
    )
    episodes = result.config.episodes
    fig.suptitle(
        f"Experience distributions over the state space after {episodes} episodes "
        f"(trial {trial}; coverage over {result.task.shape[0]} trials"
        + (", dotted: y_ref)" if magman else ")")
    )
    return _save(fig, stem)


def trial_outcomes(
    results: Sequence[tuple[Run, RunResult]],
    title: str,
    stem: Path,
    reference: tuple[float, float] | None = None,
) -> list[Path]:
    """Per-trial view beside the mean ± CI panels: thin task curves of every trial per
    configuration (collapsed trials in red), and strips of each trial's final task and
    generalization performance. Writes ``stem``.png/.pdf."""
    n = len(results)
    fig = plt.figure(figsize=(3.0 * max(n, 2), 7.2), layout="constrained")
    grid = fig.add_gridspec(2, n)
    top = [fig.add_subplot(grid[0, i]) for i in range(n)]
    for ax in top[1:]:
        ax.sharey(top[0])
    for ax, (run, result) in zip(top, results, strict=True):
        broke = collapsed(result.task)
        for curve, bad in zip(result.task, broke, strict=True):
            ax.plot(
                result.eval_episodes,
                curve,
                color="#d62728" if bad else COLORS.get(run.name, "#1f77b4"),
                linewidth=0.7,
                alpha=0.8 if bad else 0.45,
            )
        if reference is not None:
            ax.axhline(reference[0], color="black", linestyle="--", linewidth=1.0)
        ax.set_title(f"{run.label}\n{broke.sum()} of {len(broke)} collapsed", fontsize=9)
        ax.set_xlabel("episode")
        ax.grid(alpha=0.3)
    top[0].set_ylabel("task reward per step (each trial)")
    for column, measure in (
        (slice(0, n // 2 or 1), "task"),
        (slice(n // 2 or 1, n), "generalization"),
    ):
        ax = fig.add_subplot(grid[1, column])
        rng = np.random.default_rng(0)  # jitter only: no effect on any number
        for i, (run, result) in enumerate(results):
            values = final(getattr(result, measure))
            ax.scatter(
                i + rng.uniform(-0.15, 0.15, len(values)),
                values,
                s=14,
                color=COLORS.get(run.name, "#1f77b4"),
                alpha=0.8,
            )
            ax.hlines(values.mean(), i - 0.3, i + 0.3, color="black", linewidth=1.2)
        if reference is not None:
            value = reference[0 if measure == "task" else 1]
            ax.axhline(value, color="black", linestyle="--", linewidth=1.0)
        ax.set_xticks(
            range(n), [run.label for run, _ in results], rotation=30, ha="right", fontsize=8
        )
        ax.set_ylabel(f"final {measure} (last 10%)")
        ax.grid(alpha=0.3, axis="y")
    fig.suptitle(f"{title}: every trial (red: collapsed; dashed: MPC reference; bar: mean)")
    return _save(fig, stem)


def claims_grid(
    variants: Sequence[str],
    claims: Sequence[str],
    verdicts: dict[tuple[str, str], tuple[bool, float]],
    stem: Path,
    title: str,
) -> list[Path]:
    """Variants (rows) x claims (columns), green where supported, red where not, grey where
    the study ran no method the claim needs; each cell shows the largest p of its tests."""
    fig, ax = plt.subplots(
        figsize=(2.0 + 1.6 * len(claims), 1.0 + 0.42 * len(variants)), layout="constrained"
    )
    colours = {True: "#6dbf6d", False: "#e88a8a", None: "#dddddd"}
    for i, variant in enumerate(variants):
        for j, claim in enumerate(claims):
            held = verdicts.get((variant, claim))
            colour = colours[None if held is None else held[0]]
            ax.add_patch(
                plt.Rectangle((j, i), 1, 1, facecolor=colour, edgecolor="white", linewidth=2)
            )
            text = "n/a" if held is None else f"p = {held[1]:.2g}"
            ax.text(j + 0.5, i + 0.5, text, ha="center", va="center", fontsize=7)
    ax.set_xlim(0, len(claims))
    ax.set_ylim(len(variants), 0)
    ax.set_xticks(np.arange(len(claims)) + 0.5, claims, rotation=25, ha="right", fontsize=8)
    ax.set_yticks(np.arange(len(variants)) + 0.5, variants, fontsize=8)
    ax.set_title(title, fontsize=10)
    return _save(fig, stem)


def variant_curves(
    curves: Sequence[tuple[str, RunResult]],
    stem: Path,
    title: str,
    references: Sequence[float | None] = (),
) -> list[Path]:
    """One method's mean task curve under every variant (one line each), with each variant's
    collapsed-trial count in the legend. Writes ``stem``.png/.pdf."""
    fig, ax = plt.subplots(figsize=(9, 5), layout="constrained")
    cmap = plt.get_cmap("tab20")
    for i, (label, result) in enumerate(curves):
        broke = collapsed(result.task)
        ax.plot(
            result.eval_episodes,
            result.task.mean(axis=0),
            color=cmap(i % 20),
            linewidth=1.4,
            label=f"{label} ({broke.sum()}/{len(broke)} collapsed)",
        )
    for value in {r for r in references if r is not None}:
        ax.axhline(value, color="black", linestyle="--", linewidth=0.8)
    ax.set_xlabel("episode")
    ax.set_ylabel("task reward per step (mean over trials)")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7, ncol=2, loc="lower right")
    ax.set_title(title)
    return _save(fig, stem)


def selection_curves(
    curves: Sequence[tuple[str, RunResult, RunResult, float]],
    stem: Path,
    score_factor: dict[str, float],
    smooth: int = 20,
) -> list[Path]:
    """The FULL-against-FIFO motivation plot (JMLR 2018): per task, the training-episode score
    (mean over trials, smoothed over ``smooth`` episodes) of a FIFO memory and of one that keeps
    everything, with the near-optimal reference dashed. ``curves``: (task, FIFO result, FULL
    result, reference score). Writes ``stem``.png/.pdf."""
    fig, axes = plt.subplots(1, len(curves), figsize=(5 * len(curves), 4), layout="constrained")
    for ax, (task, fifo, full, ref) in zip(np.atleast_1d(axes), curves, strict=True):
        for result, label, colour in ((fifo, "FIFO", "#1f77b4"), (full, "FULL", "#d62728")):
            score = result.train_reward.mean(axis=0) * score_factor[task]
            width = max(1, min(smooth, score.size // 10))  # short runs: (almost) unsmoothed
            smoothed = np.convolve(score, np.ones(width) / width, mode="valid")
            episodes = np.arange(smoothed.size) + width  # the window's last episode, 1-based
            ax.plot(
                episodes, smoothed, color=colour, label=label, marker="." if width == 1 else None
            )
        ax.axhline(ref, color="black", linestyle="--", linewidth=0.8, label="near-optimal")
        ax.set_title(task)
        ax.set_xlabel("episode")
        ax.set_ylabel("training score (mean over trials)")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8, loc="best")
    return _save(fig, stem)


#: Colours of the benchmark's memories (the figures' methods keep theirs).
MEMORY_COLORS: dict[str, str] = {
    "fifo": COLORS["fifo"],
    "dual-b0.25": COLORS["dual-b0.25"],
    "dual-b0.5": COLORS["dual-b0.5"],
    "dual-b0.25-0.75": "#e377c2",
    "kde": "#d62728",
    "expl-0.5": "#2ca02c",
    "reservoir": "#9467bd",
    "full": "#7f7f7f",
}


def performance_profiles(
    curves: dict[tuple[str, str], dict[str, np.ndarray]],
    taus: np.ndarray,
    labels: dict[str, str],
    stem: Path,
    title: str,
) -> list[Path]:
    """One panel per (metric, regime) key of ``curves`` (metrics as rows, regimes as
    columns), one line per memory: the share of runs whose normalized score exceeds τ,
    ``curves[key][memory]`` of shape (len(taus),). Writes ``stem``.png/.pdf."""
    metrics = list(dict.fromkeys(m for m, _ in curves))
    regimes = list(dict.fromkeys(r for _, r in curves))
    fig, axes = plt.subplots(
        len(metrics), len(regimes), figsize=(4.2 * len(regimes), 3.4 * len(metrics)),
        squeeze=False, sharex=True, sharey=True, layout="constrained",
    )  # fmt: skip
    for i, metric in enumerate(metrics):
        for j, regime in enumerate(regimes):
            ax = axes[i, j]
            for memory, values in curves.get((metric, regime), {}).items():
                ax.plot(
                    taus, values, color=MEMORY_COLORS.get(memory), linewidth=1.4,
                    linestyle="--" if memory == "fifo" else "-", label=labels[memory],
                )  # fmt: skip
            ax.set_title(f"{metric}, {regime}", fontsize=9)
            ax.grid(alpha=0.3)
            if i == len(metrics) - 1:
                ax.set_xlabel("normalized score τ")
            if j == 0:
                ax.set_ylabel("share of runs > τ")
    # the panel with the most memories (the small-memory regime runs only some) holds the legend
    fullest = max(axes.flat, key=lambda ax: len(ax.get_lines()))
    fullest.legend(fontsize=7, loc="lower left")
    fig.suptitle(title, fontsize=10)
    return _save(fig, stem)


def interval_grid(
    intervals: dict[tuple[str, str], dict[tuple[str, str], tuple[float, float, float]]],
    labels: dict[str, str],
    stem: Path,
    title: str,
) -> list[Path]:
    """One panel per (metric, regime): every memory a row, every agent a marker at its point
    estimate with its interval, ``intervals[key][(agent, memory)] = (point, low, high)``.
    Writes ``stem``.png/.pdf."""
    metrics = list(dict.fromkeys(m for m, _ in intervals))
    regimes = list(dict.fromkeys(r for _, r in intervals))
    memories = list(labels)
    agents = list(dict.fromkeys(a for held in intervals.values() for a, _ in held))
    markers = dict(zip(agents, "osD^v<>", strict=False))
    fig, axes = plt.subplots(
        len(metrics), len(regimes),
        figsize=(4.2 * len(regimes), 0.9 + 0.32 * len(memories) * len(metrics)),
        squeeze=False, sharey=True, layout="constrained",
    )  # fmt: skip
    for i, metric in enumerate(metrics):
        for j, regime in enumerate(regimes):
            ax = axes[i, j]
            for (agent, memory), (point, low, high) in intervals[(metric, regime)].items():
                y = memories.index(memory) + 0.25 * (agents.index(agent) - (len(agents) - 1) / 2)
                ax.errorbar(
                    point, y, xerr=[[point - low], [high - point]], fmt=markers[agent],
                    color=MEMORY_COLORS.get(memory), markersize=4, linewidth=1,
                )  # fmt: skip
            ax.set_yticks(range(len(memories)), [labels[m] for m in memories], fontsize=7)
            ax.set_ylim(len(memories) - 0.5, -0.5)
            ax.set_title(f"{metric}, {regime}", fontsize=9)
            ax.grid(alpha=0.3, axis="x")
            if i == len(metrics) - 1:
                ax.set_xlabel("IQM of normalized final score")
    handles = [
        plt.Line2D([], [], color="black", marker=markers[a], linestyle="", markersize=4, label=a)
        for a in agents
    ]
    axes[0, -1].legend(
        handles=handles, fontsize=7, title="agent", title_fontsize=7, loc="lower right"
    )
    fig.suptitle(title, fontsize=10)
    return _save(fig, stem)
