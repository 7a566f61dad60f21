"""``DIR/study.md``: for every variant of a study, final performance of every method, collapsed
trials, and the paper's claims decided by the same tests as ``retain report``; two figures."""

from __future__ import annotations

import os
import time
from pathlib import Path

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
    reference_lines,
)
from retain.experiments.study import Study, runs, stored_study
from retain.experiments.sweep import collect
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


def render_study(out: str | os.PathLike) -> Path:
    """Write ``out/study.md``, ``out/study-claims.{png,pdf}`` and ``out/study-curves.{png,pdf}``."""
    out = Path(out)
    study, scale, seed = stored_study(out)
    results, found, references = _decide(out, study, scale, seed)
    variants = {v.name: v for v in study.variants}
    methods = {m.name: m for m in study.methods}
    any_result = next(iter(next(iter(results.values())).values()))
    total = sum(r.seconds for cells in results.values() for r in cells.values())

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
        f"{any_result.task.shape[0]} trials × {any_result.config.episodes} episodes per cell; "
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
    for v in results:
        cells = []
        for key in present:
            held = verdicts.get((v, key))
            cells.append(
                "n/a" if held is None else f"{'**yes**' if held[0] else 'no'} (p = {held[1]:.2g})"
            )
        lines.append(f"| {v} | " + " | ".join(cells) + " |")
    lines += [
        "",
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
