"""Statistics of learning curves over trials: confidence bands, final performance, tests, and
rliable's aggregates over tasks (Agarwal et al. 2021: the IQM, the probability of improvement,
performance profiles, each with stratified-bootstrap intervals)."""

from __future__ import annotations

import dataclasses

import numpy as np
from scipy import stats


def t_band(curves: np.ndarray, level: float = 0.9) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Mean and two-sided ``level`` t-interval over trials, per point.

    Args:
        curves: shape (trials, points).
    Returns:
        (mean, low, high), each shape (points,). With one trial the band is the mean itself.
    """
    curves = np.asarray(curves, dtype=np.float64)
    n = curves.shape[0]
    mean = curves.mean(axis=0)
    if n < 2:
        return mean, mean.copy(), mean.copy()
    half = stats.t.ppf(0.5 + level / 2, n - 1) * curves.std(axis=0, ddof=1) / np.sqrt(n)
    return mean, mean - half, mean + half


def iqm(values: np.ndarray, axis: int = 0) -> np.ndarray:
    """Interquartile mean: the mean of the middle 50% along ``axis``."""
    return stats.trim_mean(np.asarray(values, dtype=np.float64), 0.25, axis=axis)


#: Values gathered at once by :func:`iqm_band`'s bootstrap (8 bytes each).
BOOTSTRAP_CHUNK = 2**22


def iqm_band(
    curves: np.ndarray, level: float = 0.9, resamples: int = 2000, seed: int = 0
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """IQM over trials and a percentile bootstrap ``level`` interval (trials resampled).

    Args:
        curves: shape (trials, points).
    Returns:
        (iqm, low, high), each shape (points,).
    """
    curves = np.asarray(curves, dtype=np.float64)
    rng = np.random.default_rng(seed)
    picks = rng.integers(0, curves.shape[0], size=(resamples, curves.shape[0]))
    # Many resamples per call (one call each took 2 minutes for a smoke report's 18 curves),
    # in chunks of about BOOTSTRAP_CHUNK values (a paper-scale curve set is 60,000 per resample).
    chunk = max(1, BOOTSTRAP_CHUNK // max(1, curves.size))
    boot = np.concatenate(
        [iqm(curves[picks[i : i + chunk]], axis=1) for i in range(0, resamples, chunk)]
    )
    tail = (1 - level) / 2
    return iqm(curves, axis=0), np.quantile(boot, tail, axis=0), np.quantile(boot, 1 - tail, axis=0)


def final(curves: np.ndarray, fraction: float = 0.1) -> np.ndarray:
    """Per-trial mean over the last ``fraction`` of the points. (trials, points) -> (trials,)."""
    curves = np.asarray(curves, dtype=np.float64)
    last = max(1, round(fraction * curves.shape[1]))
    return curves[:, -last:].mean(axis=1)


def window(curves: np.ndarray, start: float, stop: float) -> np.ndarray:
    """Per-trial mean over the points in [start, stop) of the run (fractions of its length)."""
    curves = np.asarray(curves, dtype=np.float64)
    n = curves.shape[1]
    a, b = int(start * n), max(int(start * n) + 1, int(stop * n))
    return curves[:, a:b].mean(axis=1)


@dataclasses.dataclass(frozen=True)
class Comparison:
    """A one-sided test that sample ``a`` is greater than sample ``b``."""

    a: str
    b: str
    what: str
    test: str
    statistic: float
    p_value: float
    mean_a: float
    mean_b: float

    def supported(self, alpha: float = 0.05) -> bool:
        """Whether the test rejects "a <= b" at level ``alpha``."""
        return bool(np.isfinite(self.p_value) and self.p_value < alpha)

    def describe(self) -> str:
        return (
            f"{self.what}: {self.a} ({self.mean_a:.3f}) > {self.b} ({self.mean_b:.3f}), "
            f"{self.test}, t = {self.statistic:.2f}, p = {self.p_value:.3g}"
        )


def greater(
    a: np.ndarray, b: np.ndarray, names: tuple[str, str], what: str, paired: bool = False
) -> Comparison:
    """One-sided test of mean(a) > mean(b): Welch's t-test, or a paired t-test."""
    a, b = np.asarray(a, np.float64), np.asarray(b, np.float64)
    if paired:
        result = stats.ttest_rel(a, b, alternative="greater")
        test = "paired t-test"
    else:
        result = stats.ttest_ind(a, b, equal_var=False, alternative="greater")
        test = "Welch t-test"
    return Comparison(
        a=names[0],
        b=names[1],
        what=what,
        test=test,
        statistic=float(result.statistic),
        p_value=float(result.pvalue),
        mean_a=float(a.mean()),
        mean_b=float(b.mean()),
    )


def difference(a: np.ndarray, b: np.ndarray) -> tuple[float, float]:
    """(mean(a) - mean(b), two-sided Welch p of "the means are equal") of samples (n,), (m,);
    p is nan when either sample has fewer than 2 values."""
    a, b = np.asarray(a, np.float64), np.asarray(b, np.float64)
    if len(a) < 2 or len(b) < 2:
        return float(a.mean() - b.mean()), float("nan")
    test = stats.ttest_ind(a, b, equal_var=False)
    return float(a.mean() - b.mean()), float(test.pvalue)


#: A trial collapses when its last-10% task performance is worse than its own best 10% window
#: by more than this (eq. 10 reward per step; docs/protocol.md).
COLLAPSE_MARGIN = 0.5


def collapsed(
    curves: np.ndarray, fraction: float = 0.1, margin: float = COLLAPSE_MARGIN
) -> np.ndarray:
    """Per-trial collapse: mean over the last ``fraction`` of the points is worse than the best
    mean over any window of that length by more than ``margin``. (trials, points) -> bool
    (trials,)."""
    curves = np.asarray(curves, dtype=np.float64)
    width = max(1, round(fraction * curves.shape[1]))
    kernel = np.ones(width) / width
    windows = np.stack([np.convolve(c, kernel, mode="valid") for c in curves])
    return windows.max(axis=1) - windows[:, -1] > margin


def normalized_score(score: np.ndarray | float, zero: float, reference: float) -> np.ndarray:
    """(score - zero) / (reference - zero): 1 = the near-optimal reference, 0 = no current."""
    return (np.asarray(score, dtype=np.float64) - zero) / (reference - zero)


# ------------------------------------------------------------- aggregates over tasks (rliable)

#: The stratified-bootstrap intervals' level, and their resamples.
BOOTSTRAP_LEVEL = 0.95
RESAMPLES = 2000
#: Thresholds τ of the performance profiles (normalized score).
TAUS = np.linspace(-0.25, 1.25, 61)


def _resample(per_task: list[np.ndarray], rng: np.random.Generator) -> list[np.ndarray]:
    """Index arrays (RESAMPLES, n_t): trials drawn with replacement within each task."""
    return [rng.integers(0, len(v), size=(RESAMPLES, len(v))) for v in per_task]


def iqm_interval(per_task: list[np.ndarray], seed: int = 0) -> tuple[float, float, float]:
    """(IQM, low, high): the interquartile mean of every trial's score over all tasks and its
    stratified-bootstrap :data:`BOOTSTRAP_LEVEL` interval. ``per_task``: one (trials,) array
    per task."""
    rng = np.random.default_rng(seed)
    pooled = np.concatenate(per_task)
    picks = _resample(per_task, rng)
    boot = np.concatenate([v[p] for v, p in zip(per_task, picks, strict=True)], axis=1)
    values = iqm(boot, axis=1)
    tail = (1 - BOOTSTRAP_LEVEL) / 2
    return (
        float(iqm(pooled)),
        float(np.quantile(values, tail)),
        float(np.quantile(values, 1 - tail)),
    )


def _p_greater(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """P(X > Y) + P(X = Y) / 2 over all pairs, along the last axis (batched)."""
    diff = x[..., :, None] - y[..., None, :]
    return np.mean((diff > 0) + 0.5 * (diff == 0), axis=(-2, -1))


def probability_of_improvement(
    x: list[np.ndarray], y: list[np.ndarray], seed: int = 0
) -> tuple[float, float, float]:
    """(P, low, high): P(X > Y) averaged over tasks (X, Y: one (trials,) array per task, the
    same tasks in the same order) and its stratified-bootstrap :data:`BOOTSTRAP_LEVEL` interval."""
    rng = np.random.default_rng(seed)
    point = float(np.mean([_p_greater(a, b) for a, b in zip(x, y, strict=True)]))
    picks_x, picks_y = _resample(x, rng), _resample(y, rng)
    boot = np.mean(
        [_p_greater(a[pa], b[pb]) for a, b, pa, pb in zip(x, y, picks_x, picks_y, strict=True)],
        axis=0,
    )
    tail = (1 - BOOTSTRAP_LEVEL) / 2
    return point, float(np.quantile(boot, tail)), float(np.quantile(boot, 1 - tail))


def profile(per_task: list[np.ndarray], taus: np.ndarray = TAUS) -> np.ndarray:
    """Performance profile: the share of runs (trials of every task, each task weighted
    equally) whose score exceeds each τ. Returns (len(taus),)."""
    return np.mean([np.mean(v[:, None] > taus[None, :], axis=0) for v in per_task], axis=0)
