"""``DIR/study.md``: for every variant of a study, final performance of every method, collapsed
trials, and the paper's claims decided by the same tests as ``retain report``; two figures."""

from __future__ import annotations

import dataclasses
import os
import time
from pathlib import Path
from typing import Any

import numpy as np

from retain.engine.results import RunResult
from retain.envs.planner import ReferenceResult
from retain.experiments import plots, stats
from retain.experiments.optimal import cached_reference
from retain.experiments.report import (
    ALPHA,
    CLAIM_KEYS,
    FINAL_HEADER,
    Claim,
    claims,
    final_row,
    kernel_cells,
    reference_lines,
)
from retain.experiments.robustness import Stability, holm_distinct, leave_one_job_out
from retain.experiments.study import STUDY_SCALES, Study, plan, runs, stored_study
from retain.experiments.sweep import collect
from retain.memory.diagnostics import DEGENERATE_MASS
from retain.persist import write_atomic


def _fmt_overrides(overrides: dict) -> str:
    return ", ".join(f"`{k} = {v!r}`" for k, v in overrides.items()) or "none (the defaults)"


def decide(
    out: str | os.PathLike,
) -> tuple[dict[str, dict[str, RunResult]], dict[str, list[Claim]], dict[str, ReferenceResult]]:
    """Results by variant and method, the claims per variant, and each variant's reference.

    A cell that is not finished raises ValueError naming it (rerun the same ``retain study``).
    """
    return _decide(out, *stored_study(out))


def _decide(
    out: str | os.PathLike, study: Study, scale: str, seed: int
) -> tuple[dict[str, dict[str, RunResult]], dict[str, list[Claim]], dict[str, ReferenceResult]]:
    results: dict[str, dict[str, RunResult]] = {}
    for variant, method, run in runs(study, scale, seed):
        results.setdefault(variant.name, {})[method.name] = collect(run, out)
    found = {variant: claims(cells) for variant, cells in results.items()}
    references = {
        variant: cached_reference(next(iter(cells.values())).config, out, seed)
        for variant, cells in results.items()
    }
    return results, found, references


def stabilities(
    results: dict[str, dict[str, RunResult]], study: Study, scale: str, seed: int
) -> dict[tuple[str, str], Stability]:
    """Each (variant, claim key)'s :class:`~retain.experiments.robustness.Stability`: its
    verdict decided again with each job of the runs it reads left out in turn."""
    jobs_of: dict[str, list[tuple[int, int]]] = {}
    for job in plan(study, scale, seed):
        jobs_of.setdefault(job.run.name, []).append((job.first, job.last))
    ranges: dict[str, dict[str, list[tuple[int, int]]]] = {}
    for variant, method, run in runs(study, scale, seed):  # a shared run: every cell reading it
        ranges.setdefault(variant.name, {})[method.name] = jobs_of[run.name]
    return {
        (variant, key): held
        for variant, cells in results.items()
        for key, held in leave_one_job_out(cells, ranges.get(variant, {}), claims).items()
    }


@dataclasses.dataclass(frozen=True)
class Verdict:
    """One claim decided under one variant of one study, within a family of such verdicts."""

    study: Path
    variant: str
    claim: Claim
    holm_p: float
    """Its p after a Holm correction over the whole family."""
    stability: Stability
    trials: int = 0
    """The most trials any run it reads holds (more than the scale's where a cell was
    extended, :func:`retain.experiments.study.extend`)."""

    @property
    def holds_after_holm(self) -> bool:
        """Whether it is supported and its Holm-adjusted p is below the level."""
        return self.claim.supported and self.holm_p < ALPHA


def verdict_family(directories: list[str | os.PathLike]) -> list[Verdict]:
    """Every claim verdict of the studies in ``directories`` (in their order, then variant and
    claim order) as one family: each with its Holm-adjusted p over all of them and its
    leave-one-job-out stability. ValueError names a study that is not finished."""
    held = []
    for directory in directories:
        study, scale, seed = stored_study(directory)
        results, found, _ = _decide(directory, study, scale, seed)
        stable = stabilities(results, study, scale, seed)
        same = tests_read(study, scale, seed, found)
        held += [
            (
                Path(directory),
                v,
                c,
                stable[(v, c.key)],
                (Path(directory), same[(v, c.key)]),
                max((results[v][r].task.shape[0] for r in c.reads), default=0),
            )
            for v, cs in found.items()
            for c in cs
        ]
    adjusted = holm_distinct([h[4] for h in held], [h[2].p_value for h in held])
    return [
        Verdict(study, variant, claim, float(p), stability, trials)
        for (study, variant, claim, stability, _, trials), p in zip(held, adjusted, strict=True)
    ]


def tests_read(
    study: Study, scale: str, seed: int, found: dict[str, list[Claim]]
) -> dict[tuple[str, str], tuple[str, tuple[str, ...]]]:
    """Each (variant, claim key)'s test: the claim and the runs it reads. Verdicts of one test
    (a claim on runs shared by variants) count once in a Holm family."""
    run_of = {(v.name, m.name): run.name for v, m, run in runs(study, scale, seed)}
    return {
        (variant, claim.key): (claim.key, tuple(run_of[(variant, r)] for r in claim.reads))
        for variant, claims_ in found.items()
        for claim in claims_
    }


def robustness_lines(
    found: dict[str, list[Claim]],
    stable: dict[tuple[str, str], Stability],
    same: dict[tuple[str, str], tuple[str, tuple[str, ...]]],
) -> list[str]:
    """The claims table again with each verdict after a Holm correction over all of them (each
    distinct test of ``same``, :func:`tests_read`, once), and each verdict's stability
    (Markdown lines)."""
    decided = [(v, c) for v, claims_ in found.items() for c in claims_]
    keys = [same[(v, c.key)] for v, c in decided]
    adjusted = holm_distinct(keys, [c.p_value for _, c in decided])  # this study's family
    distinct = len(set(keys))
    family = (
        f"the {len(decided)} verdicts above are one family of tests"
        if distinct == len(decided)
        else f"the {len(decided)} verdicts above, {distinct} distinct tests (a claim on runs "
        "shared by variants counts once), are one family"
    )
    lines = [
        "## How robust each verdict is",
        "",
        f"Holm: {family}; a verdict holds "
        f"after the correction iff its adjusted p < {ALPHA} (family-wise error at most "
        f"{ALPHA}). Stability: the verdict decided again with each job (a batch of trials) "
        "of the runs it reads left out in turn; **fragile** where one job flips it, so a "
        "re-run of that job on another CPU may too (`retain verify`).",
        "",
        "| variant | claim | verdict (p) | Holm-adjusted p | after Holm | stability |",
        "| --- | --- | --- | --- | --- | --- |",
    ]
    for (variant, claim), p_holm in zip(decided, adjusted, strict=True):
        held = stable[(variant, claim.key)]
        verdict = f"{'**yes**' if claim.supported else 'no'} (p = {claim.p_value:.2g})"
        after = "**yes**" if claim.supported and p_holm < ALPHA else "no"
        stability = f"**{held.describe()}**" if held.fragile else held.describe()
        lines.append(
            f"| {variant} | {claim.key} | {verdict} | {p_holm:.2g} | {after} | {stability} |"
        )
    return [*lines, ""]


def kernel_lines(results: dict[str, dict[str, RunResult]], methods: dict[str, Any]) -> list[str]:
    """Per variant and cell: each KDE memory's kernel (the C in use, median neighbours' mass,
    isolated share; :func:`retain.memory.diagnostics.kernel_health`) and each passive memory's
    grid coverage (Fig. 4's measure). No lines when no cell recorded either."""
    rows = []
    for v, cells in results.items():
        for m, r in cells.items():
            for name in r.kernel:
                health = r.kernel_health(name)
                rows.append(f"| {v} | {methods[m].label} | {name} | {kernel_cells(health)} | – |")
            box = r.config.params.state_box
            for name, states in r.passive.items():
                rows.append(
                    f"| {v} | {methods[m].label} | passive {name.upper()} | – | – | – | "
                    f"{np.mean(plots.coverages(states, box)):.3f} |"
                )
    if not rows:
        return []
    return [
        "",
        "## Kernels and coverage per variant",
        "",
        "Each KDE memory's kernel after training (median over trials of the C in use and of "
        "the neighbours' kernel mass, mean isolated share; degenerate when the mass is below "
        f"{DEGENERATE_MASS:g}, docs/memory.md), and each passive memory's coverage of the state "
        "space (share of a 20×20 grid's cells holding a stored state, mean over trials). Cells "
        "trained before kernel health was recorded have no kernel rows.",
        "",
        "| variant | configuration | memory | C | neighbours' mass | isolated | coverage |",
        "| --- | --- | --- | --- | --- | --- | --- |",
        *rows,
    ]


def render_study(out: str | os.PathLike) -> Path:
    """Write ``out/study.md``, ``out/study-claims.{png,pdf}`` and ``out/study-curves.{png,pdf}``."""
    out = Path(out)
    study, scale, seed = stored_study(out)
    results, found, references = _decide(out, study, scale, seed)
    variants = {v.name: v for v in study.variants}
    methods = {m.name: m for m in study.methods}
    any_result = next(iter(next(iter(results.values())).values()))
    held = {run.name: (run, results[v.name][m.name]) for v, m, run in runs(study, scale, seed)}
    total = sum(r.seconds for _, r in held.values())  # a shared run once
    scale_trials = STUDY_SCALES[scale].trials
    more = [
        f"{run.config.trials} in {name}"
        for name, (run, _) in held.items()
        if run.config.trials != scale_trials
    ]
    trials = f"{scale_trials} trials" + (f" ({', '.join(more)}: new seeds)" if more else "")

    verdicts = {
        (v, c.key): (c.supported, c.p_value) for v, claims_ in found.items() for c in claims_
    }
    present = [k for k in CLAIM_KEYS if any(k == key for _, key in verdicts)]
    plots.claims_grid(
        list(results),
        present,
        verdicts,
        out / "study-claims",
        f"{study.name} ({scale}): the paper's claims per variant\n"
        f"(green: supported at p < {ALPHA}; cell: largest p of the claim's tests)",
    )
    first_method = next(iter(methods))
    plots.variant_curves(
        [(v, cells[first_method]) for v, cells in results.items() if first_method in cells],
        out / "study-curves",
        f"{methods[first_method].label}: task performance under every variant "
        f"({any_result.task.shape[0]} trials each)",
        [references[v].task for v in results],
    )

    lines = [
        f"# retain study: {study.name}",
        "",
        f"Scale **{scale}**, seed {seed}, profile `{study.profile}`: "
        f"{trials} × {any_result.config.episodes} episodes per cell; "
        f"{len(results)} variants × {len(methods)} methods; training time "
        f"{total / 60:.1f} min in total. Generated {time.strftime('%Y-%m-%d %H:%M')} by "
        "`retain study`.",
        "",
        "## Claims per variant",
        "",
        f"Each claim is decided by the same one-sided tests as `retain report` (all must reject "
        f"at p < {ALPHA}); n/a: the study ran no method the claim needs.",
        "",
        "![claims per variant](study-claims.png)",
        "",
        "| variant | " + " | ".join(present) + " |",
        "| --- |" + " --- |" * len(present),
    ]
    stable = stabilities(results, study, scale, seed)
    for v in results:
        cells = []
        for key in present:
            held = verdicts.get((v, key))
            fragile = ", fragile" if held is not None and stable[(v, key)].fragile else ""
            cells.append(
                "n/a"
                if held is None
                else f"{'**yes**' if held[0] else 'no'} (p = {held[1]:.2g}{fragile})"
            )
        lines.append(f"| {v} | " + " | ".join(cells) + " |")
    lines += ["", *robustness_lines(found, stable, tests_read(study, scale, seed, found))]
    lines += [
        f"## {methods[first_method].label} under every variant",
        "",
        "![task curves per variant](study-curves.png)",
        "",
        "| variant | collapsed trials | task before (60-75%) | task final (last 10%) | "
        "final saturation |",
        "| --- | --- | --- | --- | --- |",
    ]
    for v, cells in results.items():
        if first_method not in cells:
            continue
        r = cells[first_method]
        broke = stats.collapsed(r.task)
        saturation = "–" if r.saturation is None else f"{stats.final(r.saturation).mean():.2f}"
        lines.append(
            f"| {v} | {broke.sum()}/{len(broke)} | "
            f"{np.mean(stats.window(r.task, 0.6, 0.75)):.3f} | {np.mean(stats.final(r.task)):.3f} "
            f"| {saturation} |"
        )
    lines += kernel_lines(results, methods)
    lines += [
        "",
        "## Final performance per variant",
        "",
        "Columns as in `retain report`: eq. 10 reward per step over the last 10% of "
        "evaluations (mean ± 90% t-interval over trials), normalized by each variant's own MPC "
        "reference (1 = reference, 0 = zero current), collapsed trials, final saturation.",
        "",
    ]
    for v, cells in results.items():
        ref = references[v]
        lines += [
            f"### {v}: {variants[v].label}",
            "",
            f"Overrides: {_fmt_overrides(variants[v].as_dict())}.",
            "",
            *reference_lines(ref, list(cells.values())),
            *FINAL_HEADER,
        ]
        lines += [final_row(methods[m].label, r, ref) for m, r in cells.items()]
        lines.append("")
    lines += ["## Tests", ""]
    for v, claims_ in found.items():
        for claim in claims_:
            verdict = "supported" if claim.supported else "not supported"
            tests = "; ".join(t.describe() for t in claim.tests)
            lines.append(f"- **{v}**, {claim.statement}: {verdict}. {tests}")
    path = out / "study.md"
    write_atomic(path, ("\n".join(lines) + "\n").encode())
    return path
