"""What a memory holds: grid coverage and a kernel density estimate of its contents (Fig. 4)."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from retain._checks import require_int, require_positive


def _normalized(points: np.ndarray, low: Sequence[float], high: Sequence[float]) -> np.ndarray:
    points = np.asarray(points, dtype=np.float64)
    low = np.asarray(low, dtype=np.float64)
    high = np.asarray(high, dtype=np.float64)
    if points.ndim != 2 or points.shape[1] != low.shape[0] or low.shape != high.shape:
        raise ValueError(
            f"points must have shape (n, {low.shape[0]}) to match low/high, got {points.shape}"
        )
    if not np.all(low < high):
        raise ValueError(f"need low < high in every dimension, got {low} and {high}")
    if not np.all(np.isfinite(points)):
        raise ValueError("points must be finite")
    return 2.0 * (points - low) / (high - low) - 1.0


def coverage(
    points: np.ndarray, low: Sequence[float], high: Sequence[float], bins: int = 20
) -> float:
    """Fraction of the cells of a ``bins``^k grid over [low, high] that hold at least one point.

    Points outside the box count in the nearest edge cell.

    Args:
        points: shape (n, k), e.g. the (y, ẏ) of a memory's states.
        low, high: the grid's box, length k each.
    Returns:
        a number in [0, 1].
    """
    require_int("bins", bins, 1)
    unit = (_normalized(points, low, high) + 1.0) / 2.0
    cells = np.clip(np.floor(unit * bins).astype(np.int64), 0, bins - 1)
    occupied = (
        np.unique(np.ravel_multi_index(cells.T, (bins,) * cells.shape[1])) if len(cells) else []
    )
    return len(occupied) / bins ** unit.shape[1]


def density_map(
    points: np.ndarray,
    low: Sequence[float],
    high: Sequence[float],
    C: float = 10.0,
    resolution: int = 100,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Kernel density of 2-D points on a grid, with eq. 7's kernel in normalized coordinates.

    Args:
        points: shape (n, 2).
        low, high: the box, length 2 each; each axis maps to [-1, 1].
        C: kernel constant (C_d = 2 / C).
        resolution: grid points per axis.
    Returns:
        (xs (resolution,), ys (resolution,), density (resolution, resolution)) with
        density[r, c] the mean kernel value at (xs[c], ys[r]); it is 1 where every point sits.
    """
    require_int("resolution", resolution, 2)
    require_positive("C", C)
    normalized = _normalized(points, low, high)
    if normalized.shape[1] != 2:
        raise ValueError(f"density_map needs 2-D points, got {normalized.shape[1]}-D")
    grid = np.linspace(-1.0, 1.0, resolution)
    gx, gy = np.meshgrid(grid, grid)
    cells = np.stack([gx.ravel(), gy.ravel()], axis=-1)
    density = np.zeros(len(cells))
    for start in range(0, len(normalized), 512):  # bounded memory for large memories
        chunk = normalized[start : start + 512]
        squared = ((cells[:, None, :] - chunk[None, :, :]) ** 2).sum(-1)
        density += np.exp(-0.5 * C * squared).sum(-1)
    density /= max(len(normalized), 1)
    low, high = np.asarray(low, float), np.asarray(high, float)
    xs = low[0] + (grid + 1.0) / 2.0 * (high[0] - low[0])
    ys = low[1] + (grid + 1.0) / 2.0 * (high[1] - low[1])
    return xs, ys, density.reshape(resolution, resolution)
