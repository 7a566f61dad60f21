"""The one interval convention of every summary and report: mean ± the half-width of the
two-sided 90% t-interval over trials."""

from __future__ import annotations

import numpy as np
from scipy import stats

__all__ = ["LEVEL", "mean_ci"]

#: The level of every interval retain prints.
LEVEL = 0.9


def mean_ci(values: np.ndarray, level: float = LEVEL) -> tuple[float, float]:
    """(mean, half-width of the two-sided ``level`` t-interval) of a sample (n,); the
    half-width is NaN for fewer than two values."""
    values = np.asarray(values, dtype=np.float64)
    if len(values) < 2:
        return float(values.mean()), float("nan")
    half = stats.t.ppf(0.5 + level / 2, len(values) - 1) * values.std(ddof=1) / np.sqrt(len(values))
    return float(values.mean()), float(half)
