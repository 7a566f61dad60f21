"""``retain verify DIR``: re-run a sample of a stored reproduction's, study's or selection
table's jobs here, and say whether this machine agrees with it.

* Where this machine's numerics fingerprint (:mod:`retain.numerics`) is the one that made a job,
  the re-run must be **bit-identical**.
* Elsewhere results agree only as distributions: each re-run job's final task and
  generalization performance (last 10% of evaluations, per trial) is compared with all stored
  trials of its configuration (their mean and 90% interval are shown) by a two-sided Welch
  test; a p-value under ``alpha`` / (number of tests) (Bonferroni) is a disagreement.
* Either way the paper's claims are decided again with the re-run jobs in place of the stored
  ones, and their p-values before and after are printed.

The outcome (:attr:`Verification.outcome`) tells two failures apart: ``"differs"``, a job
disagrees (this machine's trials differ from the stored ones), and ``"verdict moved"``, every
job agrees but a verdict near its threshold crossed it (trials that agree as a distribution can
still move a p of 0.03 past 0.05; the study report's stability column says which verdicts
leaving one job out flips, and a swapped job can move others). ``retain verify`` exits 1 and 2
for them.

The stored directory is never written: the re-run happens in a copy (a temporary directory,
or ``keep``).
"""

from __future__ import annotations

import dataclasses
import json
import os
import shutil
import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any, Literal

import numpy as np
from scipy import stats as scipy_stats

from retain.engine.results import RunResult, estimate_result_bytes, read_result
from retain.experiments import stats
from retain.experiments.report import Claim
from retain.experiments.sweep import Job, collect, execute_jobs, is_done
from retain.intervals import mean_ci
from retain.numerics import fingerprint, fingerprint_id, same_numerics
from retain.persist import read_checked, require_room

__all__ = ["JobCheck", "Verification", "load_directory", "sample_jobs", "verify"]

#: A directory's own record of the fingerprint that produced it, for results written before
#: manifests carried one (studies).
NUMERICS_FILE = "numerics.json"
MEASURES = ("task", "generalization")


@dataclasses.dataclass(frozen=True)
class JobCheck:
    """One re-run job against the stored results."""

    job: Job
    mode: Literal["bit-exact", "statistical"]
    identical: bool
    """Whether every array of the re-run equals the stored job's."""
    stored: dict[str, tuple[float, float]]
    """Per measure: the stored configuration's final mean and 90% interval half-width."""
    rerun: dict[str, float]
    """Per measure: the re-run job's final mean."""
    p_values: dict[str, float]
    """Per measure: two-sided Welch p of re-run trials against all stored trials (1 where the
    re-run is bit-identical to the stored job)."""
    agrees: bool


@dataclasses.dataclass(frozen=True)
class Verification:
    """What ``retain verify`` found."""

    directory: Path
    jobs_total: int
    checks: list[JobCheck]
    claims: list[tuple[str, Claim, Claim]]
    """(where: "" or a study variant, stored claim, claim with the re-run jobs)."""
    stored_numerics: str
    """The stored fingerprint's id, or a note where the directory records none."""
    seconds: float
    alpha: float

    @property
    def agrees(self) -> bool:
        """No job disagrees and no claim's verdict changed."""
        return self.outcome == "agrees"

    @property
    def outcome(self) -> Literal["agrees", "differs", "verdict moved"]:
        """``"differs"`` if a job disagrees; else ``"verdict moved"`` if a claim's verdict
        changed; else ``"agrees"``."""
        if not all(check.agrees for check in self.checks):
            return "differs"
        if any(a.supported != b.supported for _, a, b in self.claims):
            return "verdict moved"
        return "agrees"

    def table(self) -> str:
        """A short report: one row per job, one per claim, and the verdict."""
        lines = [
            f"{self.directory}: {len(self.checks)} of {self.jobs_total} jobs re-run on numerics "
            f"{fingerprint_id()} (stored: {self.stored_numerics})",
            "",
            f"{'job (configuration, trials)':<38}{'mode':<13}{'task: stored, re-run (Welch p)':<38}"
            f"{'generalization: stored, re-run':<38}result",
        ]
        for check in self.checks:
            cells = []
            for measure in MEASURES:
                mean, half = check.stored[measure]
                p = "same" if check.identical else f"p {check.p_values[measure]:.2g}"
                cells.append(f"{mean:7.3f} ± {half:.3f}  {check.rerun[measure]:7.3f} ({p})")
            if check.mode == "bit-exact":
                result = "identical" if check.identical else "DIFFERS (same numerics)"
            else:
                result = "agrees" if check.agrees else "DISAGREES"
                result += " (bit-identical)" if check.identical else ""
            name = f"{check.job.run.name} {check.job.first}-{check.job.last - 1}"
            lines.append(f"{name:<38}{check.mode:<13}{cells[0]:<38}{cells[1]:<38}{result}")
        changed = sum(a.supported != b.supported for _, a, b in self.claims)
        lines += [
            "",
            f"claims with the re-run jobs in place of the stored ones: "
            f"{len(self.claims) - changed} of {len(self.claims)} verdicts unchanged"
            if self.claims
            else "claims: none (a selection table or a benchmark decides no claims)",
        ]
        for where, before, after in self.claims:
            verdict = lambda c: f"{'yes' if c.supported else 'no'} (p = {c.p_value:.2g})"  # noqa: E731
            mark = "" if before.supported == after.supported else "   <- CHANGED"
            label = f"{where}: {before.key}" if where else before.key
            lines.append(f"  {label:<40}{verdict(before):>16} -> {verdict(after)}{mark}")
        said = {
            "agrees": "agrees",
            "differs": "DISAGREES: this machine's trials differ from the stored ones",
            "verdict moved": (
                "DISAGREES: every job agrees with the stored ones, but a verdict near its "
                "threshold moved with the re-run trials in place of the stored ones"
            ),
        }[self.outcome]
        lines += [
            "",
            f"{said} ({self.seconds / 60:.1f} min; "
            f"statistical tests at {self.alpha} / {2 * len(self.checks)} each)",
        ]
        return "\n".join(lines)


@dataclasses.dataclass(frozen=True)
class _Directory:
    """A stored reproduction or study: its jobs, runs and how its claims are decided."""

    jobs: list[Job]
    decide: Callable[[Path], list[tuple[str, Claim]]]


def load_directory(directory: str | os.PathLike) -> _Directory:
    """The jobs and the claims of a reproduction (``sweep.json``), study (``study.json``),
    selection table (``selection.json``, no claims) or benchmark (``benchmark.json``, no
    claims) directory; ValueError for anything else."""
    directory = Path(directory)
    if (directory / "study.json").exists():
        from retain.experiments import study as studies
        from retain.experiments.study_report import decide

        study, scale, seed = studies.stored_study(directory)
        jobs = studies.plan(study, scale, seed)

        def decide_study(out: Path) -> list[tuple[str, Claim]]:
            return [(v, claim) for v, claims in decide(out)[1].items() for claim in claims]

        return _Directory(jobs, decide_study)
    if (directory / "sweep.json").exists():
        from retain.experiments import sweep
        from retain.experiments.figures import runs
        from retain.experiments.report import claims

        held = sweep.read_sweep_file(directory)
        scale, seed, profile = held["scale"], held["seed"], held["profile"]
        figure_runs = {r.name: r for f in held["figures"] for r in runs(f, scale, seed, profile)}
        jobs = {
            job.path(directory): job
            for f in held["figures"]
            for job in sweep.plan(f, scale, seed, profile)
        }

        def decide_reproduction(out: Path) -> list[tuple[str, Claim]]:
            return [("", c) for c in claims({n: collect(r, out) for n, r in figure_runs.items()})]

        return _Directory(list(jobs.values()), decide_reproduction)
    if (directory / "selection.json").exists():  # the JMLR table: its cells, no claims
        from retain.experiments import selection

        held = read_checked(
            directory / "selection.json",
            selection.SELECTION_FORMAT,
            selection.SELECTION_VERSION,
            "selection study",
        )
        present = tuple(
            r
            for r in selection.selection_runs(held["scale"], held["seed"])
            if (directory / "runs" / r.name).is_dir()
        )
        return _Directory(selection.jobs_of(present, held["scale"]), lambda out: [])
    if (directory / "benchmark.json").exists():  # its directions are decided per cell
        from retain.experiments import benchmark

        spec, _, seed = benchmark.stored_benchmark(directory)
        return _Directory(benchmark.jobs_of(benchmark.cells(spec, seed), spec), lambda out: [])
    raise ValueError(
        f"{directory} is neither a reproduction (sweep.json), a study (study.json), a "
        "selection table (selection.json) nor a benchmark (benchmark.json): retain verify "
        "checks the directories `retain reproduce`, `retain study` and `retain benchmark` write"
    )


def sample_jobs(jobs: list[Job], count: int, seed: int = 0) -> list[Job]:
    """``count`` jobs drawn with ``seed``, from as many different configurations as possible
    (one job of each of ``count`` configurations, while there are enough)."""
    if count < 1:
        raise ValueError(f"jobs must be >= 1, got {count}")
    rng = np.random.default_rng(seed)
    by_run: dict[str, list[Job]] = {}
    for job in jobs:
        by_run.setdefault(job.run.name, []).append(job)
    pools = [list(rng.permutation(len(group))) for group in by_run.values()]
    groups = list(by_run.values())
    order = list(rng.permutation(len(groups)))
    chosen: list[Job] = []
    while len(chosen) < min(count, len(jobs)):
        for g in order:
            if pools[g] and len(chosen) < count:
                chosen.append(groups[g][pools[g].pop(0)])
    return chosen


def _stored_fingerprint(directory: Path, result: RunResult) -> dict[str, Any] | None:
    """The fingerprint that made a stored job: its manifest's, else the directory's record."""
    if result.numerics is not None:
        return result.numerics
    record = directory / NUMERICS_FILE
    if record.exists():
        try:
            return json.loads(record.read_text())["fingerprint"]
        except (OSError, ValueError, KeyError, TypeError) as error:
            raise ValueError(f"{record} is damaged: {error}") from error
    return None


def _arrays(result: RunResult) -> dict[str, np.ndarray]:
    named = {m: getattr(result, m) for m in ("task", "generalization", "train_reward")}
    if result.saturation is not None:
        named["saturation"] = result.saturation
    return named | {f"passive_{k}": v for k, v in result.passive.items()}


def _check(
    job: Job,
    stored_job: RunResult,
    rerun: RunResult,
    stored_config: RunResult,
    same: bool,
    alpha: float,
) -> JobCheck:
    stored_arrays, rerun_arrays = _arrays(stored_job), _arrays(rerun)
    identical = stored_arrays.keys() == rerun_arrays.keys() and all(
        np.array_equal(stored_arrays[k], rerun_arrays[k]) for k in stored_arrays
    )
    summary, means, p_values = {}, {}, {}
    for measure in MEASURES:
        everything = stats.final(getattr(stored_config, measure))
        again = stats.final(getattr(rerun, measure))
        summary[measure] = mean_ci(everything)
        means[measure] = float(again.mean())
        if identical:
            p_values[measure] = 1.0
        else:
            test = scipy_stats.ttest_ind(again, everything, equal_var=False)
            p_values[measure] = float(test.pvalue) if np.isfinite(test.pvalue) else 0.0
    # the same numerics promise the same bits; others only the same distribution
    agrees = identical if same else all(p >= alpha for p in p_values.values())
    return JobCheck(
        job=job,
        mode="bit-exact" if same else "statistical",
        identical=identical,
        stored=summary,
        rerun=means,
        p_values=p_values,
        agrees=agrees,
    )


def _tree_bytes(folder: Path) -> int:
    return sum(path.stat().st_size for path in folder.rglob("*") if path.is_file())


def verify(
    directory: str | os.PathLike,
    jobs: int = 3,
    seed: int = 0,
    workers: int | Literal["auto"] = 1,
    progress: bool = True,
    keep: str | os.PathLike | None = None,
    alpha: float = 0.05,
) -> Verification:
    """Re-run ``jobs`` sampled jobs of the reproduction or study in ``directory`` (see the
    module), in a copy of it (``keep``: where to keep that copy; default a temporary directory,
    removed afterwards). ValueError if ``directory`` is not a complete reproduction or study."""
    began = time.perf_counter()
    directory = Path(directory)
    held = load_directory(directory)
    missing = [job for job in held.jobs if not is_done(job, directory)]
    if missing:
        raise ValueError(
            f"{directory} lacks {len(missing)} of its {len(held.jobs)} jobs (e.g. "
            f"{missing[0].path(directory)}); finish it first with the command that made it"
        )
    chosen = sample_jobs(held.jobs, jobs, seed)
    copy = Path(keep) if keep is not None else Path(tempfile.mkdtemp(prefix="retain-verify-"))
    if keep is not None and copy.exists() and any(copy.iterdir()):
        raise ValueError(f"{copy} exists and is not empty; give --keep a new directory")
    need = _tree_bytes(directory) + sum(
        estimate_result_bytes(job.run.config, job.last - job.first) for job in chosen
    )
    require_room(copy, need, "the re-run copy")
    try:
        shutil.copytree(directory, copy, dirs_exist_ok=True)
        before = held.decide(copy)  # in the copy: deciding may write a missing reference
        for job in chosen:
            shutil.rmtree(job.path(copy))
        execute_jobs(chosen, copy, progress=progress, workers=workers)
        tests = alpha / (len(MEASURES) * len(chosen))
        current = fingerprint()
        stored_prints, checks = set(), []
        for job in chosen:
            stored_job = read_result(job.path(directory))
            print_ = _stored_fingerprint(directory, stored_job)
            stored_prints.add(fingerprint_id(print_) if print_ else "not recorded")
            checks.append(
                _check(
                    job,
                    stored_job,
                    read_result(job.path(copy)),
                    collect(job.run, directory),
                    same_numerics(print_, current),
                    tests,
                )
            )
        after = held.decide(copy)
        paired = [
            (where, claim, again) for (where, claim), (_, again) in zip(before, after, strict=True)
        ]
    finally:
        if keep is None:
            shutil.rmtree(copy, ignore_errors=True)
    return Verification(
        directory=directory,
        jobs_total=len(held.jobs),
        checks=checks,
        claims=paired,
        stored_numerics=", ".join(sorted(stored_prints)),
        seconds=time.perf_counter() - began,
        alpha=alpha,
    )
