"""How far a claim's verdict can be trusted: a Holm correction over the family of claims a table
decides, and each verdict's stability when one job's trials are left out.

A verdict at p = 0.03 from 30 trials in three jobs of ten may rest on one job: re-running that
job on another CPU (another float32 rounding, so other trials) can move it across 0.05 while
every job agrees with the stored ones as a distribution (``retain verify``). Leaving each job
out in turn and deciding again says which verdicts one job can flip (*fragile*).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Hashable, Mapping, Sequence

import numpy as np

from retain.engine.results import RunResult
from retain.experiments.report import Claim

__all__ = ["Stability", "holm", "holm_distinct", "leave_one_job_out", "without_trials"]


def holm(p_values: Sequence[float]) -> np.ndarray:
    """Holm's step-down adjusted p-values, in the order given: the i-th smallest p becomes
    max over j ≤ i of min(1, (m - j + 1) p_(j)). A hypothesis is rejected at level α over the
    whole family of m iff its adjusted p < α (the family-wise error rate stays at most α).

    Args:
        p_values: shape (m,), each in [0, 1] (NaN: never rejected, adjusted to 1).
    Returns:
        shape (m,).
    """
    p = np.asarray(p_values, np.float64)
    if p.ndim != 1:
        raise ValueError(f"holm needs a flat sequence of p-values, got shape {p.shape}")
    p = np.where(np.isfinite(p), p, 1.0)
    m = p.size
    order = np.argsort(p, kind="stable")
    stepped = np.minimum(1.0, (m - np.arange(m)) * p[order])
    adjusted = np.empty(m)
    adjusted[order] = np.maximum.accumulate(stepped) if m else stepped
    return adjusted


def holm_distinct(keys: Sequence[Hashable], p_values: Sequence[float]) -> np.ndarray:
    """:func:`holm` over the distinct ``keys``: entries with one key are one test (the same
    claim on the same runs, e.g. FIFO's claim under variants that leave FIFO as it is), counted
    once in the family and given the same adjusted p.

    Args:
        keys: shape (m,), hashable; entries with equal keys must have equal p-values.
        p_values: shape (m,).
    Returns:
        shape (m,).
    """
    if len(keys) != len(p_values):
        raise ValueError(f"{len(keys)} keys for {len(p_values)} p-values")
    first = {key: p for key, p in zip(keys, p_values, strict=True)} if keys else {}
    adjusted = dict(zip(first, holm(list(first.values())), strict=True))
    return np.array([adjusted[key] for key in keys], np.float64)


def without_trials(result: RunResult, first: int, last: int) -> RunResult:
    """``result`` with trials [first, last) left out of every per-trial array (its config
    unchanged: the statistics read only the arrays). ``result`` holds trials from 0 on."""
    if not 0 <= first < last <= result.task.shape[0]:
        raise ValueError(f"trials {first}..{last - 1} are not within the {result.task.shape[0]}")
    keep = np.r_[0:first, last : result.task.shape[0]]
    rows = lambda named: {k: v[keep] for k, v in named.items()}  # noqa: E731
    return dataclasses.replace(
        result,
        task=result.task[keep],
        generalization=result.generalization[keep],
        train_reward=result.train_reward[keep],
        saturation=None if result.saturation is None else result.saturation[keep],
        passive=rows(result.passive),
        kernel=rows(result.kernel),
        filled=rows(result.filled),
    )


@dataclasses.dataclass(frozen=True)
class Stability:
    """How a claim's verdict fares when each job of the runs it reads is left out in turn."""

    resamples: int
    """Leave-one-job-out resamples that touch the claim (jobs of the runs it reads)."""
    kept: int
    """Of those, the resamples that reach the same verdict."""

    @property
    def share(self) -> float:
        """The share of resamples that keep the verdict (1 when there are none)."""
        return self.kept / self.resamples if self.resamples else 1.0

    @property
    def fragile(self) -> bool:
        """Whether leaving out one job flips the verdict."""
        return self.kept < self.resamples

    def describe(self) -> str:
        """E.g. "fragile (7 of 9 resamples keep it)" or "stable (9 of 9)"."""
        if not self.resamples:
            return "untested (each run it reads is one job)"
        word = "fragile" if self.fragile else "stable"
        return f"{word} ({self.kept} of {self.resamples} resamples keep it)"


def leave_one_job_out(
    results: Mapping[str, RunResult],
    jobs: Mapping[str, Sequence[tuple[int, int]]],
    decide: Callable[[dict[str, RunResult]], list[Claim]],
) -> dict[str, Stability]:
    """Each claim's :class:`Stability`, by claim key.

    Args:
        results: the runs by name, as ``decide`` reads them (each holding trials from 0 on).
        jobs: per run name, the trial ranges [first, last) of its jobs; a run of one job is
            never left out (nothing would remain).
        decide: the claims from a dict of runs (:func:`retain.experiments.report.claims`),
            each decided at its own level (``Claim.supported``).
    """
    base = {claim.key: claim for claim in decide(dict(results))}
    resamples = {key: 0 for key in base}
    kept = {key: 0 for key in base}
    for name, ranges in jobs.items():
        if name not in results or len(ranges) < 2:
            continue
        touched = [key for key, claim in base.items() if name in claim.reads]
        if not touched:
            continue
        for first, last in ranges:
            held = dict(results)
            held[name] = without_trials(results[name], first, last)
            again = {claim.key: claim for claim in decide(held)}
            for key in touched:
                resamples[key] += 1
                verdict = again[key].supported if key in again else False
                kept[key] += int(verdict == base[key].supported)
    return {key: Stability(resamples[key], kept[key]) for key in base}
