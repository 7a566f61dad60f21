"""What a memory holds: grid coverage and a kernel density estimate of its contents (Fig. 4),
and whether a KDE memory's kernel still tells its experiences apart (:func:`kernel_health`)."""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import NamedTuple

import numpy as np

from retain._checks import require_int, require_positive
from retain.box import Box


def _box(box: Box | tuple[Sequence[float], Sequence[float]]) -> Box:
    """A :class:`Box`, or (low, high) made into one (ValueError naming bad bounds)."""
    if isinstance(box, Box):
        return box
    try:
        low, high = box
    except (TypeError, ValueError) as error:
        raise ValueError(f"box must be a Box or a (low, high) pair, got {box!r}") from error
    return Box.of(low, high, "diagnostics box")


def coverage(
    points: np.ndarray, box: Box | tuple[Sequence[float], Sequence[float]], bins: int = 20
) -> float:
    """Fraction of the cells of a ``bins``^k grid over [low, high] that hold at least one point.

    Points outside the box count in the nearest edge cell.

    Args:
        points: shape (n, k), e.g. the (y, ẏ) of a memory's states.
        box: the grid's :class:`~retain.box.Box` (or a (low, high) pair), k dimensions.
    Returns:
        a number in [0, 1].
    """
    require_int("bins", bins, 1)
    box = _box(box)
    unit = (box.normalize(box.require_points(points)) + 1.0) / 2.0
    cells = np.clip(np.floor(unit * bins).astype(np.int64), 0, bins - 1)
    occupied = (
        np.unique(np.ravel_multi_index(cells.T, (bins,) * cells.shape[1])) if len(cells) else []
    )
    return len(occupied) / bins ** unit.shape[1]


def coverage_gap(
    points: np.ndarray,
    box: Box | tuple[Sequence[float], Sequence[float]],
    samples: int = 4096,
    seed: int = 0,
) -> float:
    """How far the box's points lie from the memory, in any dimension: the mean, over
    ``samples`` points drawn uniformly in the box, of the distance to the nearest stored point,
    in normalized units (each dimension's [low, high] mapped to [-1, 1]). Smaller is better
    covered; :func:`coverage`'s grid needs bins^D cells, this works at D = 13 too.

    Args:
        points: shape (n, D), n ≥ 1, e.g. a memory's states and actions side by side.
        box: the :class:`~retain.box.Box` (or a (low, high) pair), D dimensions.
        samples: uniform reference points.
        seed: the reference points' seed (the same seed, the same points).
    Returns:
        a distance ≥ 0 (at most 2√D).
    """
    require_int("samples", samples, 1)
    require_int("seed", seed, 0)
    box = _box(box)
    normalized = box.normalize(box.require_points(points)).astype(np.float64)
    if len(normalized) == 0:
        raise ValueError("coverage_gap needs at least one point")
    reference = np.random.default_rng(seed).uniform(-1.0, 1.0, (samples, box.dim))
    nearest = np.full(samples, np.inf)
    for start in range(0, len(normalized), 1024):  # bounded memory for large memories
        chunk = normalized[start : start + 1024]
        squared = ((reference[:, None, :] - chunk[None, :, :]) ** 2).sum(-1)
        nearest = np.minimum(nearest, squared.min(axis=1))
    return float(np.sqrt(nearest).mean())


def density_map(
    points: np.ndarray,
    box: Box | tuple[Sequence[float], Sequence[float]],
    C: float = 10.0,
    resolution: int = 100,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Kernel density of 2-D points on a grid, with eq. 7's kernel in normalized coordinates.

    Args:
        points: shape (n, 2).
        box: the :class:`~retain.box.Box` (or a (low, high) pair), 2 dimensions; each axis
            maps to [-1, 1].
        C: kernel constant (C_d = 2 / C).
        resolution: grid points per axis.
    Returns:
        (xs (resolution,), ys (resolution,), density (resolution, resolution)) with
        density[r, c] the mean kernel value at (xs[c], ys[r]); it is 1 where every point sits.
    """
    require_int("resolution", resolution, 2)
    require_positive("C", C)
    box = _box(box)
    if box.dim != 2:
        raise ValueError(f"density_map needs a 2-D box and points, got {box.dim}-D")
    normalized = box.normalize(box.require_points(points))
    grid = np.linspace(-1.0, 1.0, resolution)
    gx, gy = np.meshgrid(grid, grid)
    cells = np.stack([gx.ravel(), gy.ravel()], axis=-1)
    density = np.zeros(len(cells))
    for start in range(0, len(normalized), 512):  # bounded memory for large memories
        chunk = normalized[start : start + 512]
        squared = ((cells[:, None, :] - chunk[None, :, :]) ** 2).sum(-1)
        density += np.exp(-0.5 * C * squared).sum(-1)
    density /= max(len(normalized), 1)
    low, high = np.asarray(box.low), np.asarray(box.high)
    xs = low[0] + (grid + 1.0) / 2.0 * (high[0] - low[0])
    ys = low[1] + (grid + 1.0) / 2.0 * (high[1] - low[1])
    return xs, ys, density.reshape(resolution, resolution)


#: Neighbours' kernel mass below which a stored experience counts as isolated: its density is
#: its own self-term (1) to within 1%, so eq. 7 cannot tell it from any other isolated one.
ISOLATED_MASS = 0.01
#: Median neighbours' mass below which a kernel has degenerated: most densities are near-ties
#: of their self-term, and "overwrite the densest" is an arbitrary choice among them.
DEGENERATE_MASS = 0.1


class KernelHealth(NamedTuple):
    """How much a KDE memory's kernel sees of each stored experience's neighbours.

    Attributes:
        neighbours: the median, over the stored experiences, of the kernel mass each gets from
            all the others, Σ_{j≠i} k(x_i, x_j) (its density without its self-term of 1).
        isolated: the share of stored experiences whose neighbours' mass is below
            :data:`ISOLATED_MASS`.
        C: the kernel constant the densities are under (an ``"auto"`` kernel's choice); NaN
            where it is not known.
    """

    neighbours: float
    isolated: float
    C: float = math.nan

    @property
    def degenerate(self) -> bool:
        """Whether the median neighbours' mass is below :data:`DEGENERATE_MASS`."""
        return self.neighbours < DEGENERATE_MASS

    def describe(self) -> str:
        """One phrase for summaries, with a hint when the kernel has degenerated."""
        text = (
            ("" if math.isnan(self.C) else f"C {self.C:.3g}, ")
            + f"median neighbours' kernel mass {self.neighbours:.3g}, "
            f"{self.isolated:.0%} of experiences isolated"
        )
        if self.degenerate:
            text += (
                " (degenerate: densities are near-ties; a wider kernel, a smaller C, "
                "separates them)"
            )
        return text


def kernel_health(densities: np.ndarray, C: float = math.nan) -> KernelHealth:
    """The :class:`KernelHealth` of a memory from eq. 7's densities of its n stored
    experiences, d_i = (1/n) Σ_j k(x_i, x_j) with k(x, x) = 1 (KDE's and RunningKDE's
    ``densities``; :meth:`retain.memory.ReplayMemory.densities`).

    Args:
        densities: shape (n,), the filled slots only; n ≥ 1.
        C: the kernel constant they are under, recorded as given (NaN: not known).
    Returns:
        neighbours' mass n d_i - 1: its median, and the share below :data:`ISOLATED_MASS`.
    """
    values = np.asarray(densities, np.float64)
    if values.ndim != 1 or values.size == 0 or not np.all(np.isfinite(values)):
        raise ValueError(
            f"kernel_health needs the finite densities of a non-empty memory, shape (n,); got "
            f"shape {values.shape}"
        )
    mass = np.maximum(values.size * values - 1.0, 0.0)  # rounding can leave -1e-16
    return KernelHealth(float(np.median(mass)), float(np.mean(mass < ISOLATED_MASS)), float(C))
