"""``DIR/report.md``: figures, final-performance and coverage tables, and the paper's claims
(docs/protocol.md, "Memories and experiments") each decided by a stated one-sided test at level
0.05, computed from stored results."""

from __future__ import annotations

import dataclasses
import os
import time
from pathlib import Path

import numpy as np

from retain.engine.results import RunResult, read_result
from retain.envs.planner import ReferenceResult
from retain.envs.task import evaluation_sets, score_unit
from retain.experiments import plots, stats
from retain.experiments.figures import Run, runs
from retain.experiments.optimal import cached_reference
from retain.experiments.sweep import collect, read_sweep_file
from retain.intervals import mean_ci
from retain.memory.diagnostics import KernelHealth
from retain.persist import write_atomic

ALPHA = 0.05


@dataclasses.dataclass(frozen=True)
class Claim:
    """One of the paper's qualitative results and the tests that decide it (all must pass)."""

    key: str
    """A short name (the study report's column)."""
    statement: str
    tests: tuple[stats.Comparison, ...]
    reads: tuple[str, ...] = ()
    """The names of the runs its tests read."""

    @property
    def supported(self) -> bool:
        return all(t.supported(ALPHA) for t in self.tests)

    @property
    def p_value(self) -> float:
        """The largest p of its tests (the claim holds at level α iff this is < α)."""
        return max(t.p_value for t in self.tests)


#: Every claim's key, in the order of the paper (docs/protocol.md, the paper's claims).
CLAIM_KEYS: tuple[str, ...] = (
    "FIFO degrades",
    "α=0.5 best",
    "α=1 trade-off",
    "KDE covers more",
    "β=0.25 beats FIFO",
    "TDE worse",
)


def _final(result: RunResult, measure: str) -> np.ndarray:
    return stats.final(getattr(result, measure))


def _beats(a: RunResult, b: RunResult, names: tuple[str, str], measure: str) -> stats.Comparison:
    """Welch test that ``a``'s final ``measure`` is greater than ``b``'s."""
    return stats.greater(_final(a, measure), _final(b, measure), names, measure)


def claims(results: dict[str, RunResult]) -> list[Claim]:
    """The claims whose runs are present in ``results`` (by run name)."""
    out: list[Claim] = []
    has = lambda *names: all(n in results for n in names)  # noqa: E731
    if has("fifo"):
        fifo = results["fifo"]
        before = stats.window(fifo.task, 0.6, 0.75)  # ~episodes 1200-1500 at paper scale
        out.append(
            Claim(
                "FIFO degrades",
                "FIFO's task performance degrades once exploration has decayed "
                "(episodes 60-75% of training vs the last 10%)",
                (
                    stats.greater(
                        before,
                        _final(fifo, "task"),
                        ("60-75%", "last 10%"),
                        "FIFO task",
                        paired=True,
                    ),
                ),
                ("fifo",),
            )
        )
    if has("fifo", "hypothetical-a0.5", "hypothetical-a1"):
        r = {
            "α = 0": results["fifo"],
            "α = 0.5": results["hypothetical-a0.5"],
            "α = 1": results["hypothetical-a1"],
        }
        tests = tuple(
            _beats(r["α = 0.5"], r[other], ("α = 0.5", other), m)
            for m in ("task", "generalization")
            for other in ("α = 0", "α = 1")
        )
        out.append(
            Claim(
                "α=0.5 best",
                "α = 0.5 is best on both measures (final performance)",
                tests,
                ("fifo", "hypothetical-a0.5", "hypothetical-a1"),
            )
        )
        out.append(
            Claim(
                "α=1 trade-off",
                "α = 1 generalizes better than α = 0 but is worse on the task than α = 0",
                (
                    _beats(r["α = 1"], r["α = 0"], ("α = 1", "α = 0"), "generalization"),
                    _beats(r["α = 0"], r["α = 1"], ("α = 0", "α = 1"), "task"),
                ),
                ("fifo", "hypothetical-a1"),
            )
        )
    if has("fig4-passive"):
        passive = results["fig4-passive"]
        box = passive.config.params.state_box
        cover = {k: plots.coverages(v, box) for k, v in passive.passive.items()}
        out.append(
            Claim(
                "KDE covers more",
                "KDE retention covers more of the state space than FIFO or TDE "
                "(20x20 grid, same stream, equal capacity)",
                tuple(
                    stats.greater(
                        cover["kde"], cover[o], ("KDE", o.upper()), "coverage", paired=True
                    )
                    for o in ("fifo", "tde")
                ),
                ("fig4-passive",),
            )
        )
    if has("fifo", "dual-b0.25"):
        out.append(
            Claim(
                "β=0.25 beats FIFO",
                "the two-memory method with β = 0.25 beats FIFO on both measures",
                tuple(
                    _beats(results["dual-b0.25"], results["fifo"], ("β = 0.25", "FIFO"), m)
                    for m in ("task", "generalization")
                ),
                ("dual-b0.25", "fifo"),
            )
        )
    if has("fifo", "tde"):
        out.append(
            Claim(
                "TDE worse",
                "TDE retention with a small memory is worse than FIFO (task)",
                (_beats(results["fifo"], results["tde"], ("FIFO", "TDE"), "task"),),
                ("fifo", "tde"),
            )
        )
    return out


def _duration(seconds: float) -> str:
    return f"{seconds:.0f} s" if seconds < 120 else f"{seconds / 60:.1f} min"


def _pm(values: np.ndarray) -> str:
    mean, half = mean_ci(values)
    return f"{mean:.3f} ± {half:.3f}"


FINAL_HEADER = (
    "| configuration | task | generalization | task (normalized) | generalization (normalized) "
    "| collapsed | saturated | wall time |",
    "| --- | --- | --- | --- | --- | --- | --- | --- |",
)


def kernel_cells(health: KernelHealth) -> str:
    """A KDE memory's kernel as markdown table cells: "C | neighbours' mass | isolated share"
    (the study's and the benchmark's kernel tables)."""
    return f"{health.C:.3g} | {health.neighbours:.3g} | {health.isolated:.0%}"


def final_row(label: str, result: RunResult, ref: ReferenceResult | None) -> str:
    """One row of a final-performance table (see :data:`FINAL_HEADER`).

    Final = mean over the last 10% of evaluations per trial; mean ± 90% t-interval over trials;
    normalized = (score - zero current) / (reference - zero current); collapsed = trials that
    collapsed (docs/protocol.md); saturated = mean final fraction of saturated actor outputs.
    """
    task, general = _final(result, "task"), _final(result, "generalization")
    cells = [label, _pm(task), _pm(general)]
    if ref is None:
        cells += ["–", "–"]
    else:
        cells += [
            _pm(stats.normalized_score(task, ref.zero_task, ref.task)),
            _pm(stats.normalized_score(general, ref.zero_generalization, ref.generalization)),
        ]
    broke = stats.collapsed(result.task)
    cells.append(f"{broke.sum()}/{len(broke)}")
    cells.append(
        "–" if result.saturation is None else f"{stats.final(result.saturation).mean():.2f}"
    )
    cells.append(_duration(result.seconds))
    return "| " + " | ".join(cells) + " |"


def reference_lines(ref: ReferenceResult, results: list[RunResult]) -> list[str]:
    """The reference's figures as Markdown, beside the best task evaluation any trial of
    ``results`` reached (the reference should be at least as good)."""
    starts = ", ".join(f"{v:.3f}" for v in ref.per_start[1:])
    best = max(float(np.max(r.task)) for r in results)
    verdict = "beats" if ref.task >= best else "does **not** beat"
    return [
        f"Near-optimal reference (dynamic programming + MPC on the true model, `retain "
        f"optimal`): task {ref.task:.4f}, generalization {ref.generalization:.3f} (per start "
        f"{starts}); zero current: task {ref.zero_task:.3f}, generalization "
        f"{ref.zero_generalization:.3f}; computed in {_duration(ref.seconds)}. The best task "
        f"evaluation of any trial here is {best:.4f}: the reference {verdict} it.",
        "",
    ]


def render(
    out: str | os.PathLike, band: str = "t"
) -> tuple[Path, list[Claim], list[tuple[str, str, str]]]:
    """Figures and report.md for the sweep stored in ``out``.

    Returns (report path, claims, [(configuration, final task, final generalization)]).
    """
    out = Path(out)
    sweep = read_sweep_file(out)
    scale, seed, profile = sweep["scale"], sweep["seed"], sweep["profile"]
    figure_runs: dict[str, tuple[Run, ...]] = {
        f: runs(f, scale, seed, profile) for f in sweep["figures"]
    }
    results: dict[str, RunResult] = {}
    labels: dict[str, str] = {}
    for figure_run in figure_runs.values():
        for r in figure_run:
            if r.name not in results:
                results[r.name] = collect(r, out)
                labels[r.name] = r.label
    ref = cached_reference(next(iter(results.values())).config, out, seed)
    curve_ref = (ref.task, ref.generalization)
    images: list[tuple[str, str]] = []
    curves = {
        "fig3": (
            "Fig. 3: influence of the memory's distribution (FIFO, α)",
            "Fig. 3: FIFO with hypothetical experiences (α)",
        ),
        "fig5": (
            "Fig. 5: FIFO, TDE and the two-memory method",
            "Fig. 5: FIFO, TDE and FIFO + KDE (β)",
        ),
    }
    for figure in (f for f in ("fig3", "fig4", "fig5") if f in figure_runs):
        if figure == "fig4":
            plots.density_maps(results["fig4-passive"], out / "fig4")
            images.append(("Fig. 4: state-space density of FIFO, TDE and KDE memories", "fig4.png"))
            continue
        title, caption = curves[figure]
        pairs = [(r, results[r.name]) for r in figure_runs[figure]]
        plots.learning_curves(pairs, title, out / figure, band=band, reference=curve_ref)
        plots.trial_outcomes(pairs, caption, out / f"{figure}-trials", reference=curve_ref)
        images.append((caption, f"{figure}.png"))
        images.append((f"{caption}, every trial", f"{figure}-trials.png"))

    found = claims(results)
    any_result = next(iter(results.values()))
    lines = [
        "# retain: reproduction of de Bruin et al. (IROS 2016)",
        "",
        f"Scale **{scale}**, seed {seed}, profile `{profile}`: "
        f"{any_result.task.shape[0]} trials × "
        f"{any_result.config.episodes} episodes per configuration; "
        f"training time {_duration(sum(r.seconds for r in results.values()))} in total. "
        f"Generated {time.strftime('%Y-%m-%d %H:%M')} by `retain report`.",
        "",
    ]
    for caption, image in images:
        lines += [f"## {caption}", "", f"![{caption}]({image})", ""]
    lines += [
        "## Final performance",
        "",
        "Mean eq. 10 reward per step over the last 10% of evaluations, mean ± 90% t-interval over "
        "trials; normalized: 1 = the reference below, 0 = zero current; collapsed: trials whose "
        "last 10% is worse than their own best 10% window by more than 0.5; saturated: fraction "
        "of the actor's outputs with |pre-tanh| > 3 over a 20×20 state grid at the end.",
        "",
        *reference_lines(ref, list(results.values())),
        *FINAL_HEADER,
    ]
    table = [
        (labels[name], _pm(_final(result, "task")), _pm(_final(result, "generalization")))
        for name, result in results.items()
    ]
    for name, result in results.items():
        lines.append(final_row(labels[name], result, ref))
    if "fig4-passive" in results:
        lines += [
            "",
            "## Coverage (Fig. 4)",
            "",
            "Fraction of a 20×20 grid over (y, ẏ) ∈ [-0.035, 0.105] × [-0.4, 0.4] holding "
            "experiences, after training; mean ± 90% t-interval over trials.",
            "",
            "| memory | coverage |",
            "| --- | --- |",
        ]
        passive = results["fig4-passive"]
        box = passive.config.params.state_box
        for name, states in passive.passive.items():
            lines.append(f"| {name.upper()} | {_pm(plots.coverages(states, box))} |")
    lines += [
        "",
        "## The paper's claims",
        "",
        f"Each claim is decided by the one-sided tests listed (all must reject at "
        f"p < {ALPHA}). Final performance is per trial; coverage is paired by trial.",
        "",
        "| claim | verdict | tests |",
        "| --- | --- | --- |",
    ]
    for claim in found:
        verdict = "**supported**" if claim.supported else "not supported"
        tests = "<br>".join(t.describe() for t in claim.tests)
        lines.append(f"| {claim.statement} | {verdict} | {tests} |")
    path = out / "report.md"
    write_atomic(path, ("\n".join(lines) + "\n").encode())
    return path, found, table


def is_result_directory(path: str | os.PathLike) -> bool:
    """Whether ``path`` is one run's results directory (``retain train --out``), not a
    reproduction."""
    path = Path(path)
    return (path / "manifest.json").is_file() and (path / "config.json").is_file()


def render_result(
    path: str | os.PathLike, band: str = "t"
) -> tuple[Path, list[tuple[str, str, str]]]:
    """Learning curves (every trial, and the mean with its band) and a summary table for one
    run's results directory: writes ``path``/learning_curves.png (and .pdf) and
    ``path``/report.md beside the result (its manifest does not list them).

    Returns (report path, [(what, task, generalization)]): untrained (the evaluation before
    training) and final (the last 10% of evaluations), each mean ± 90% t-interval over trials.
    """
    path = Path(path)
    result = read_result(path)
    config = result.config
    name = config.memory if config.memory != "custom" else "custom layout"
    title = (
        f"{config.task}, memory {name}, {result.task.shape[0]} trials × {config.episodes} episodes"
    )
    unit, factor = score_unit(config.params, config.steps)
    plots.learning_curves(
        [(Run(config.memory, name, config), result)],
        title,
        path / "learning_curves",
        band=band,
        every_trial=True,
        unit=(unit, factor),
    )
    on_task, on_general = evaluation_sets(config.params)
    table = [
        ("untrained", _pm(factor * result.task[:, 0]), _pm(factor * result.generalization[:, 0])),
        (
            "final (last 10%)",
            _pm(factor * _final(result, "task")),
            _pm(factor * _final(result, "generalization")),
        ),
    ]
    lines = [
        f"# retain: {title}",
        "",
        f"Seed {config.seed}; training time {_duration(result.seconds)}. Generated "
        f"{time.strftime('%Y-%m-%d %H:%M')} by `retain report`.",
        "",
        "![learning curves](learning_curves.png)",
        "",
        f"Noise-free evaluations, {unit}: the task {on_task}, the generalization "
        f"{on_general}; mean ± 90% t-interval over trials.",
        "",
        "| | task | generalization |",
        "| --- | --- | --- |",
        *(f"| {what} | {task} | {general} |" for what, task, general in table),
    ]
    report = path / "report.md"
    write_atomic(report, ("\n".join(lines) + "\n").encode())
    return report, table


@dataclasses.dataclass(frozen=True)
class Compared:
    """One run of a comparison: its name, trials, final task and generalization scores (mean ±
    90% t-interval, in the task's unit), and each measure's difference from the first run with
    its two-sided Welch p (nan for the first run itself)."""

    name: str
    trials: int
    task: str
    generalization: str
    task_difference: tuple[float, float]
    generalization_difference: tuple[float, float]


def verdict(difference: float, p_value: float, alpha: float = ALPHA) -> str:
    """How a difference of final scores reads: higher or lower at level ``alpha`` (two-sided
    Welch), else noise-sized."""
    if not np.isfinite(p_value):
        return "untested (fewer than 2 trials)"
    if p_value < alpha:
        return f"{'higher' if difference > 0 else 'lower'} (p = {p_value:.3g})"
    return f"noise-sized (p = {p_value:.2g})"


def run_names(paths: list[Path]) -> list[str]:
    """A name per results directory: its own name, or its path where names repeat."""
    names = [p.name for p in paths]
    if len(set(names)) == len(names):
        return names
    return [str(p) for p in paths]


def render_comparison(
    paths: list[str | os.PathLike], out: str | os.PathLike, band: str = "t"
) -> tuple[Path, list[Compared]]:
    """Several ``retain train --out`` runs of one task in one figure, and their final scores
    each tested against the first run's: writes ``out``/comparison.png (and .pdf) and
    ``out``/comparison.md. ValueError if a directory is not one run's results, or the runs
    are of different tasks or episode lengths (their scores would not compare).

    Returns (report path, [Compared], the first run first)."""
    paths = [Path(p) for p in paths]
    if len(paths) < 2:
        raise ValueError("a comparison needs at least two results directories")
    for path in paths:
        if not is_result_directory(path):
            raise ValueError(f"{path} is not a `retain train --out` results directory")
    results = [read_result(p) for p in paths]
    kinds = {(r.config.task, r.config.steps) for r in results}
    if len(kinds) > 1:
        given = ", ".join(
            f"{p}: {r.config.task}, {r.config.steps} steps"
            for p, r in zip(paths, results, strict=True)
        )
        raise ValueError(f"the runs must share a task and episode length to compare ({given})")
    config = results[0].config
    unit, factor = score_unit(config.params, config.steps)
    names = run_names(paths)
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    plots.learning_curves(
        [(Run(n, n, r.config), r) for n, r in zip(names, results, strict=True)],
        f"{config.task}: {', '.join(names)}",
        out / "comparison",
        band=band,
        unit=(unit, factor),
        colors=[f"C{i % 10}" for i in range(len(results))],
    )
    measures = ("task", "generalization")
    finals = [{m: factor * _final(r, m) for m in measures} for r in results]
    rows = [
        Compared(
            name,
            len(final["task"]),
            _pm(final["task"]),
            _pm(final["generalization"]),
            # the first run against itself: no test
            *(
                stats.difference(final[m], finals[0][m]) if i else (0.0, float("nan"))
                for m in measures
            ),
        )
        for i, (name, final) in enumerate(zip(names, finals, strict=True))
    ]
    on_task, on_general = evaluation_sets(config.params)
    lines = [
        f"# retain: {', '.join(names)} on {config.task}",
        "",
        f"Generated {time.strftime('%Y-%m-%d %H:%M')} by `retain report` from "
        + ", ".join(f"`{p}`" for p in paths)
        + ".",
        "",
        "![learning curves](comparison.png)",
        "",
        f"Final scores (the last 10% of evaluations per trial), {unit}: the task {on_task}, the "
        f"generalization {on_general}; mean ± 90% t-interval over trials. Each run is tested "
        f"against {names[0]} by a two-sided Welch t-test at {ALPHA}: a difference it does not "
        "call is noise-sized at these numbers of trials.",
        "",
        "| run | trials | task | generalization | task against the first | generalization "
        "against the first |",
        "| --- | --- | --- | --- | --- | --- |",
    ]
    for i, row in enumerate(rows):
        if i == 0:
            against = ("(the baseline)", "(the baseline)")
        else:
            against = tuple(
                f"{d:+.3f}, {verdict(d, p)}"
                for d, p in (row.task_difference, row.generalization_difference)
            )
        lines.append(
            f"| {row.name} | {row.trials} | {row.task} | {row.generalization} | "
            f"{against[0]} | {against[1]} |"
        )
    report = out / "comparison.md"
    write_atomic(report, ("\n".join(lines) + "\n").encode())
    return report, rows
