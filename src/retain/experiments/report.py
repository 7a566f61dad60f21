"""``DIR/report.md``: figures, final-performance and coverage tables, and the paper's claims
(SPEC §4) each decided by a stated one-sided test at level 0.05, computed from stored results."""

from __future__ import annotations

import dataclasses
import os
import time
from pathlib import Path

import numpy as np

from retain.engine.run import RunResult
from retain.experiments import plots, stats
from retain.experiments.figures import Run, runs
from retain.experiments.sweep import collect, read_sweep_file

ALPHA = 0.05


@dataclasses.dataclass(frozen=True)
class Claim:
    """One of the paper's qualitative results and the tests that decide it (all must pass)."""

    statement: str
    tests: tuple[stats.Comparison, ...]

    @property
    def supported(self) -> bool:
        return all(t.supported(ALPHA) for t in self.tests)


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
        out.append(Claim("α = 0.5 is best on both measures (final performance)", tests))
        out.append(
            Claim(
                "α = 1 generalizes better than α = 0 but is worse on the task than α = 0",
                (
                    _beats(r["α = 1"], r["α = 0"], ("α = 1", "α = 0"), "generalization"),
                    _beats(r["α = 0"], r["α = 1"], ("α = 0", "α = 1"), "task"),
                ),
            )
        )
    if has("fig4-passive"):
        cover = {k: plots.coverages(v) for k, v in results["fig4-passive"].passive.items()}
        out.append(
            Claim(
                "KDE retention covers more of the state space than FIFO or TDE "
                "(20x20 grid, same stream, equal capacity)",
                tuple(
                    stats.greater(
                        cover["kde"], cover[o], ("KDE", o.upper()), "coverage", paired=True
                    )
                    for o in ("fifo", "tde")
                ),
            )
        )
    if has("fifo", "dual-b0.25"):
        out.append(
            Claim(
                "the two-memory method with β = 0.25 beats FIFO on both measures",
                tuple(
                    _beats(results["dual-b0.25"], results["fifo"], ("β = 0.25", "FIFO"), m)
                    for m in ("task", "generalization")
                ),
            )
        )
    if has("fifo", "tde"):
        out.append(
            Claim(
                "TDE retention with a small memory is worse than FIFO (task)",
                (_beats(results["fifo"], results["tde"], ("FIFO", "TDE"), "task"),),
            )
        )
    return out


def _duration(seconds: float) -> str:
    return f"{seconds:.0f} s" if seconds < 120 else f"{seconds / 60:.1f} min"


def _pm(values: np.ndarray) -> str:
    mean, half = stats.mean_ci(values)
    return f"{mean:.3f} ± {half:.3f}"


def render(
    out: str | os.PathLike, band: str = "t"
) -> tuple[Path, list[Claim], list[tuple[str, str, str]]]:
    """Figures and report.md for the sweep stored in ``out``.

    Returns (report path, claims, [(configuration, final task, final generalization)]).
    """
    out = Path(out)
    sweep = read_sweep_file(out)
    scale, seed = sweep["scale"], sweep["seed"]
    figure_runs: dict[str, tuple[Run, ...]] = {f: runs(f, scale, seed) for f in sweep["figures"]}
    results: dict[str, RunResult] = {}
    labels: dict[str, str] = {}
    for figure_run in figure_runs.values():
        for r in figure_run:
            if r.name not in results:
                results[r.name] = collect(r, out)
                labels[r.name] = r.label
    images: list[tuple[str, str]] = []
    if "fig3" in figure_runs:
        plots.learning_curves(
            [(r, results[r.name]) for r in figure_runs["fig3"]],
            "Fig. 3: influence of the memory's distribution (FIFO, α)",
            out / "fig3",
            band=band,
        )
        images.append(("Fig. 3: FIFO with hypothetical experiences (α)", "fig3.png"))
    if "fig4" in figure_runs:
        plots.density_maps(results["fig4-passive"], out / "fig4")
        images.append(("Fig. 4: state-space density of FIFO, TDE and KDE memories", "fig4.png"))
    if "fig5" in figure_runs:
        plots.learning_curves(
            [(r, results[r.name]) for r in figure_runs["fig5"]],
            "Fig. 5: FIFO, TDE and the two-memory method",
            out / "fig5",
            band=band,
        )
        images.append(("Fig. 5: FIFO, TDE and FIFO + KDE (β)", "fig5.png"))

    found = claims(results)
    any_result = next(iter(results.values()))
    lines = [
        "# retain: reproduction of de Bruin et al. (IROS 2016)",
        "",
        f"Scale **{scale}**, seed {seed}: {any_result.task.shape[0]} trials × "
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
        "Mean reward per step over the last 10% of evaluations, mean ± 90% t-interval over trials.",
        "",
        "| configuration | task | generalization | wall time |",
        "| --- | --- | --- | --- |",
    ]
    table = [
        (labels[name], _pm(_final(result, "task")), _pm(_final(result, "generalization")))
        for name, result in results.items()
    ]
    for (label, task, general), result in zip(table, results.values(), strict=True):
        lines.append(f"| {label} | {task} | {general} | {_duration(result.seconds)} |")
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
        for name, states in results["fig4-passive"].passive.items():
            lines.append(f"| {name.upper()} | {_pm(plots.coverages(states))} |")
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
    temporary = path.with_name(f".report.md.tmp-{os.getpid()}")
    temporary.write_text("\n".join(lines) + "\n")
    temporary.replace(path)
    return path, found, table
