"""Retention policies: which stored experience a new one overwrites once the memory is full.

Each policy implements :class:`~retain.memory.policy.RetentionPolicy` (``init_aux``,
``select``, ``update_aux``) and is registered by name, the way a user's own policy is
(docs/memory.md). ``Reservoir`` and ``Full`` may drop an experience (``write`` false). While the
memory is filling, every policy writes the next free slot.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any, ClassVar, Literal, NamedTuple

import jax
import jax.numpy as jnp

from retain._checks import require_positive
from retain.box import Box
from retain.memory.policy import (
    RetentionPolicy,
    policy_from_dict,
    policy_to_dict,
    register_retention,
)
from retain.memory.storage import (
    INDEX_DTYPE,
    Experience,
    MemoryState,
    first_index_of_max,
    first_index_of_min,
    set_index,
)

Array = jax.Array


@register_retention
@dataclasses.dataclass(frozen=True)
class FIFO(RetentionPolicy):
    """First in, first out: overwrite the oldest experience (the standard replay memory)."""

    name: ClassVar[str] = "fifo"

    def select(self, mem: MemoryState, item: Experience, key: Array) -> tuple[Array, Array]:
        return (mem.count % mem.capacity).astype(INDEX_DTYPE), jnp.bool_(True)


@register_retention
@dataclasses.dataclass(frozen=True)
class Full(RetentionPolicy):
    """Never overwrite: once full, new experiences are dropped (slot -1)."""

    name: ClassVar[str] = "full"

    def select(self, mem: MemoryState, item: Experience, key: Array) -> tuple[Array, Array]:
        return jnp.asarray(0, INDEX_DTYPE), jnp.bool_(False)


@register_retention
@dataclasses.dataclass(frozen=True)
class Reservoir(RetentionPolicy):
    """Reservoir sampling (Vitter's algorithm R): after t offers each is kept with prob. N/t.

    The t-th experience (t > N) is written with probability N/t into a uniformly chosen slot.
    """

    name: ClassVar[str] = "reservoir"

    def select(self, mem: MemoryState, item: Experience, key: Array) -> tuple[Array, Array]:
        offers = mem.count + 1  # this experience is the offers-th one
        draw = jax.random.randint(key, (), 0, offers, dtype=INDEX_DTYPE)
        write = draw < mem.capacity
        return jnp.where(write, draw, 0).astype(INDEX_DTYPE), write


@register_retention
@dataclasses.dataclass(frozen=True)
class TDE(RetentionPolicy):
    """TD-error retention (after Schaul et al.): overwrite the lowest |TD error|.

    A new experience has |TD error| = +inf until a replay reports one
    (:func:`retain.memory.core.update_td_errors`); ties go to the lowest slot.
    """

    name: ClassVar[str] = "tde"
    uses_td_errors: ClassVar[bool] = True

    def select(self, mem: MemoryState, item: Experience, key: Array) -> tuple[Array, Array]:
        return first_index_of_min(mem.td_error), jnp.bool_(True)


class KDEAux(NamedTuple):
    """KDE retention state.

    Attributes:
        features: normalized state-action vectors, feature-major, shape (D, capacity), in
            :data:`KERNEL_DTYPE` (float32). The feature-major layout keeps each kernel row a
            sweep over contiguous arrays.
        kernel_sums: Σ_j k(x_i, x_j) over the filled slots j (j = i included), shape
            (capacity,); eq. 7's density is this divided by the memory size.
    """

    features: Array
    kernel_sums: Array


#: Slots of KDE kernel rows that cost about one mini-batch row of a network update (the unit of
#: :meth:`RetentionPolicy.insert_cost`; docs/performance.md compares the costs with job times).
KERNEL_ROWS_PER_BATCH_ROW = 500


def density_dtype() -> jnp.dtype:
    """float64 when JAX's x64 mode is on (where the library runs memories), else float32."""
    return jax.dtypes.canonicalize_dtype(jnp.float64)


#: The dtype of KDE's stored features and of its kernel rows. float32 rows run twice as many
#: lanes per vector and a cheaper exp than float64; the running sums stay in
#: :func:`density_dtype` (numerics version 2; docs/numerics/ has the slot agreement with a
#: float64 reference).
KERNEL_DTYPE = jnp.float32


def squared_distances(features: Array, x: Array) -> Array:
    """Σ_d (x_jd - x_d)² for all stored x_j: features (D, N), x (D,); returns (N,)."""
    squared = jnp.zeros(features.shape[1:], features.dtype)
    for d in range(features.shape[0]):  # D is small and static; 1-D sweeps vectorize best
        squared = squared + (features[d] - x[d]) ** 2
    return squared


def kernel_row(features: Array, x: Array, C: float) -> Array:
    """k(x_j, x) = exp(-Σ_d (x_jd - x_d)² / C_d) with C_d = 2 / C, for all stored x_j.

    Args:
        features: normalized vectors, feature-major, shape (D, N).
        x: one normalized vector, shape (D,).
    Returns:
        shape (N,).
    """
    return jnp.exp(-0.5 * C * squared_distances(features, x))


def incremental_kernel_sums(
    features: Array, x_new: Array, slot: Array, size: Array, sums: Array, C: float
) -> Array:
    """Σ_j k(x_i, x_j) after ``x_new`` is written at ``slot``, from the sums before, O(N·D):
    every sum loses k(·, x_old) (if ``slot`` held one) and gains k(·, x_new); the slot's own sum
    is its new kernel row's. ``features`` (D, N) are the normalized contents before the write,
    ``size`` the filled slots before it. Returns (N,)."""
    slots = jnp.arange(features.shape[1])
    valid = slots < size
    overwrites = slot < size  # false while filling: slot is the next free one
    dtype = sums.dtype
    k_old = kernel_row(features, features[:, slot], C).astype(dtype)
    k_old = jnp.where(valid & overwrites, k_old, 0.0)
    valid_after = valid | (slots == slot)
    # k(x_j, x_new) over the contents after the write: only column `slot` changes, to 1.
    k_new = jnp.where(slots == slot, 1.0, kernel_row(features, x_new, C).astype(dtype))
    k_new = jnp.where(valid_after, k_new, 0.0)
    # A scatter into the freshly computed sums: XLA's CPU backend runs the element-wise pass
    # vectorized and writes one value (a dynamic-update-slice fused with its operand runs as a
    # scalar loop; a select against the broadcast total writes N more values). Same bits as
    # either; 1.7x faster inserts at N = 1e5 and 30 x 2,000 than the select.
    return (sums - k_old + k_new).at[slot].set(jnp.sum(k_new), mode="promise_in_bounds")


def exact_kernel_sums(features: Array, valid: Array, C: float) -> Array:
    """Σ_j k(x_i, x_j) over the ``valid`` (N,) slots, from scratch, O(N²·D); 0 where not
    valid. ``features``: normalized, (D, N). Returns (N,)."""

    dtype = density_dtype()

    def one(i: Array) -> Array:
        row = kernel_row(features, features[:, i], C).astype(dtype)
        return jnp.sum(jnp.where(valid, row, 0.0))

    return jnp.where(valid, jax.lax.map(one, jnp.arange(features.shape[1])), 0.0)


#: The spelling of a kernel constant chosen from the memory's contents
#: (:func:`neighbours_mass_constant`).
AUTO = "auto"

#: The neighbours' kernel mass Σ_{j≠i} k(x_i, x_j) an ``"auto"`` kernel gives the median
#: stored experience: its neighbours weigh as much as its own self-term (1). Narrower, and the
#: densities approach a tie among self-terms (degenerate below
#: :data:`~retain.memory.diagnostics.DEGENERATE_MASS`); wider, and eq. 7 smooths over the
#: structure it should spread out (on Magman coverage fell as the kernel widened: docs/guide.md).
AUTO_NEIGHBOURS_MASS = 1.0
#: Stored experiences whose neighbours' mass the rule measures, evenly spaced over the filled
#: slots (each against every stored one): the median of this many is enough to set C, at a
#: fraction of the exact recomputation's N² kernel values.
AUTO_PROBE_ROWS = 64
#: The range of C the rule searches, and its bisection steps over log C: C to about 0.5%,
#: finer than the median's own sampling error over the probed rows.
AUTO_C_RANGE = (1e-3, 1e6)
AUTO_BISECTION_STEPS = 12

#: Offers between two re-estimates of an ``"auto"`` kernel in
#: :class:`~retain.memory.replay.ReplayMemory` and the flashbax buffers: one episode of the
#: paper's tasks (the engine re-estimates after each episode's writes).
AUTO_REFRESH_OFFERS = 200


def probe_rows(size: Array, capacity: int) -> Array:
    """The slots :func:`neighbours_mass_constant` measures: :data:`AUTO_PROBE_ROWS` evenly
    spaced over the first ``size`` (repeated when fewer are filled), int32 (AUTO_PROBE_ROWS,)."""
    filled = jnp.maximum(size, 1).astype(jnp.int32)
    rows = (jnp.arange(AUTO_PROBE_ROWS, dtype=jnp.int32) * filled) // AUTO_PROBE_ROWS
    return jnp.minimum(rows, capacity - 1)


def neighbours_mass_constant(features: Array, size: Array) -> Array:
    """The kernel constant C of the neighbours'-mass rule for the first ``size`` of ``features``.

    C is where the median over the probed experiences (:func:`probe_rows`) of the neighbours'
    kernel mass Σ_{j≠i, j < size} k(x_i, x_j) equals :data:`AUTO_NEIGHBOURS_MASS`, found by
    bisection over log C in :data:`AUTO_C_RANGE` (the mass falls as C grows). So in any
    dimension D the kernel is as narrow as it can be while the densities still rank
    neighbourhoods rather than self-terms; a fixed C is not (docs/memory.md). A memory too
    sparse to reach the mass at any C in the range (a few experiences) gets its smallest C.

    Args:
        features: normalized vectors, feature-major, shape (D, N).
        size: the filled slots (the first ``size`` of N), int ().
    Returns:
        C, float32 ().
    """
    dtype = density_dtype()
    capacity = features.shape[1]
    rows = probe_rows(size, capacity)
    squared = jax.vmap(lambda x: squared_distances(features, x), in_axes=1)(features[:, rows])
    slots = jnp.arange(capacity)
    counted = (slots[None, :] < size) & (slots[None, :] != rows[:, None])  # (probes, N)

    def median_mass(log_c: Array) -> Array:
        C = jnp.exp(log_c).astype(features.dtype)
        kernel = jnp.exp(-0.5 * C * squared).astype(dtype)
        return jnp.median(jnp.sum(jnp.where(counted, kernel, 0.0), axis=1))

    def halve(_: int, bounds: tuple[Array, Array]) -> tuple[Array, Array]:
        low, high = bounds
        middle = 0.5 * (low + high)
        wide = median_mass(middle) > AUTO_NEIGHBOURS_MASS  # too much mass: narrow the kernel
        return jnp.where(wide, middle, low), jnp.where(wide, high, middle)

    start = tuple(jnp.asarray(math.log(c), dtype) for c in AUTO_C_RANGE)
    low, high = jax.lax.fori_loop(0, AUTO_BISECTION_STEPS, halve, start)
    return jnp.exp(0.5 * (low + high)).astype(KERNEL_DTYPE)


class AdaptiveKDEAux(NamedTuple):
    """KDE retention state with the kernel constant chosen from the contents (``C="auto"``).

    Attributes:
        features, kernel_sums: as :class:`KDEAux`'s, the sums under ``C``.
        C: the kernel constant in use, float32 (); re-estimated by each refresh.
    """

    features: Array
    kernel_sums: Array
    C: Array


def _require_constant(owner: str, C: Any) -> float | str:
    """A positive number as a float, or :data:`AUTO`; ValueError naming ``owner`` otherwise."""
    if C == AUTO:
        return AUTO
    if isinstance(C, str):
        raise ValueError(f"{owner} C must be a positive number or {AUTO!r}, got {C!r}")
    require_positive(f"{owner} C", C)
    return float(C)


class _KernelConstant:
    """What KDE and RunningKDE say about their kernel constant ``C``: a number, or
    :data:`AUTO` (chosen from the contents at each refresh, held in ``mem.aux.C``)."""

    C: float | str

    @property
    def adaptive(self) -> bool:
        """Whether the kernel constant is chosen from the contents (``C="auto"``)."""
        return self.C == AUTO

    @property
    def refresh_period(self) -> int | None:
        """Offers between re-estimates of an ``"auto"`` kernel; None for a given C."""
        return AUTO_REFRESH_OFFERS if self.adaptive else None

    def kernel_constant(self, mem: MemoryState) -> Array:
        """The C the densities are under now, float32 ()."""
        return mem.aux.C if self.adaptive else jnp.asarray(self.C, KERNEL_DTYPE)


@register_retention
@dataclasses.dataclass(frozen=True)
class KDE(_KernelConstant, RetentionPolicy):
    """Distribution-based retention (paper eq. 7): overwrite the most densely surrounded one.

    i* = argmax_i (1/|D|) Σ_j exp(-Σ_d (x_id - x_jd)² / C_d), over the state-action vectors x,
    each dimension's range [low_d, high_d] mapped to [-1, 1], so |d| = 2 and C_d = 2 / C.

    The densities are maintained incrementally, O(N·D) per insert: when x_new replaces x_old,
    every stored density loses k(·, x_old) and gains k(·, x_new). The features and kernel rows
    are float32 (:data:`KERNEL_DTYPE`) and the sums float64 (x64 mode, which
    :class:`~retain.memory.replay.ReplayMemory` and the engine use): a pair's kernel value is
    the same float32 number when it is added and when it is removed, so the sums do not drift,
    and they stay within ~2e-7 relative of float64 eq. 7. The chosen slot is eq. 7's except on
    near-ties, within a relative density gap of 1e-6 (docs/protocol.md; the rate per N, as
    :func:`retain.memory.precision.slot_agreement` measures it: docs/performance.md).
    In float32 code (no x64), call :func:`resync` now and then (e.g. once per episode) to
    recompute them.

    Args:
        C: kernel constant; the kernel's standard deviation is 1/sqrt(C) in normalized units.
            Default 10 (σ ≈ 0.32, about a sixth of each range): near the nearest-neighbour
            spacing of a few thousand points in 5 dimensions. ``"auto"``: chosen from the
            memory's contents by the neighbours'-mass rule (:func:`neighbours_mass_constant`)
            at each refresh (after each episode in the engine, every
            :data:`AUTO_REFRESH_OFFERS` offers in the facades), every density then recomputed
            under it, O(N²·D).
        low: lower bound of each dimension, state dimensions first, then action dimensions.
        high: upper bound of each dimension, same order.
    """

    low: tuple[float, ...]
    high: tuple[float, ...]
    C: float | Literal["auto"] = 10.0

    name: ClassVar[str] = "kde"

    def __post_init__(self) -> None:
        box = Box.of(self.low, self.high, "KDE")
        C = _require_constant("KDE", self.C)
        object.__setattr__(self, "low", box.low)
        object.__setattr__(self, "high", box.high)
        object.__setattr__(self, "C", C)

    @classmethod
    def from_box(cls, box: Box, C: float | Literal["auto"] = 10.0) -> KDE:
        """KDE retention over the state-action :class:`~retain.box.Box` ``box``."""
        return cls(low=box.low, high=box.high, C=C)

    @property
    def box(self) -> Box:
        """The state-action box that is mapped to [-1, 1]."""
        return Box(self.low, self.high)

    @property
    def dim(self) -> int:
        """Dimension D of the state-action space."""
        return len(self.low)

    def features(self, state: Array, action: Array) -> Array:
        """Normalized state-action vectors in [-1, 1]: shapes (..., S), (..., A) -> (..., D).

        Computed by :meth:`Box.normalize_exact`, so every compiled path gives the same bits.
        """
        dtype = density_dtype()
        x = jnp.concatenate([jnp.asarray(state, dtype), jnp.asarray(action, dtype)], axis=-1)
        return self.box.normalize_exact(x, dtype)

    def init_aux(self, capacity: int, state_dim: int, action_dim: int) -> KDEAux | AdaptiveKDEAux:
        if state_dim + action_dim != self.dim:
            raise ValueError(
                f"KDE has {self.dim} bounds but the memory has state_dim + action_dim = "
                f"{state_dim} + {action_dim} = {state_dim + action_dim}"
            )
        features = jnp.zeros((self.dim, capacity), KERNEL_DTYPE)
        sums = jnp.zeros((capacity,), density_dtype())
        if self.adaptive:
            # Until the first refresh the memory is filling, so no choice reads the sums; the
            # paper's constant keeps them finite and meaningful meanwhile.
            return AdaptiveKDEAux(features, sums, jnp.asarray(10.0, KERNEL_DTYPE))
        return KDEAux(features, sums)

    def select(self, mem: MemoryState, item: Experience, key: Array) -> tuple[Array, Array]:
        # Only a full memory's choice is used (see core.add_one): every slot is filled, so
        # no mask over the slots is needed (it cost a pass writing N values per insert).
        return first_index_of_max(mem.aux.kernel_sums), jnp.bool_(True)

    def update_aux(
        self, mem: MemoryState, slot: Array, write: Array, item: Experience
    ) -> KDEAux | AdaptiveKDEAux:
        features, sums = mem.aux.features, mem.aux.kernel_sums
        C = mem.aux.C if self.adaptive else self.C
        x_new = self.features(item.state, item.action).astype(features.dtype)
        sums = incremental_kernel_sums(features, x_new, slot, mem.size, sums, C)
        # The column write must follow every read of the old features. Making the written value
        # depend on the new sums (x + 0 * s, exact for finite s) tells XLA so; otherwise it
        # copies the whole (D, N) feature array each insert to be safe.
        x_new = x_new + (0.0 * sums[0]).astype(x_new.dtype)
        # KDE always writes (``write`` is always true), so no O(N) select on it is needed.
        features = set_index(features, slot, x_new, axis=1)
        return mem.aux._replace(features=features, kernel_sums=sums)

    def refresh(self, mem: MemoryState) -> KDEAux | AdaptiveKDEAux:
        """An ``"auto"`` kernel's C re-estimated from the contents and every density
        recomputed under it (O(N²·D)); a given C's state unchanged."""
        if not self.adaptive:
            return mem.aux
        C = neighbours_mass_constant(mem.aux.features, mem.size)
        valid = jnp.arange(mem.capacity) < mem.size
        return AdaptiveKDEAux(mem.aux.features, exact_kernel_sums(mem.aux.features, valid, C), C)

    def exact_kernel_sums(self, mem: MemoryState) -> Array:
        """Σ_j k(x_i, x_j) recomputed from scratch, O(N²·D), shape (capacity,)."""
        valid = jnp.arange(mem.capacity) < mem.size
        return exact_kernel_sums(mem.aux.features, valid, self.kernel_constant(mem))

    def densities(self, mem: MemoryState) -> Array:
        """Eq. 7's density of each slot, (1/|D|) Σ_j k(x_i, x_j); 0 for empty slots. (capacity,)."""
        return mem.aux.kernel_sums / jnp.maximum(mem.size, 1)

    def insert_cost(self, capacity: int) -> float:
        """Two kernel rows over the ``capacity`` slots per insert: O(capacity); an ``"auto"``
        kernel adds its refresh's ``capacity`` rows, spread over a refresh period."""
        rows = 2 + (capacity / AUTO_REFRESH_OFFERS if self.adaptive else 0)
        return rows / 2 * capacity / KERNEL_ROWS_PER_BATCH_ROW


class RunningKDEAux(NamedTuple):
    """Running-range KDE state.

    Attributes:
        raw: the stored state-action vectors in their own units, feature-major, (D, capacity).
        kernel_sums: Σ_j k(x_i, x_j) under the current normalization, (capacity,).
        low, high: the smallest and largest value of each dimension seen so far, (D,).
    """

    raw: Array
    kernel_sums: Array
    low: Array
    high: Array


class AdaptiveRunningKDEAux(NamedTuple):
    """Running-range KDE state with the kernel constant chosen from the contents
    (``C="auto"``): :class:`RunningKDEAux`'s fields and ``C``, float32 (), re-estimated by
    each refresh."""

    raw: Array
    kernel_sums: Array
    low: Array
    high: Array
    C: Array


@register_retention
@dataclasses.dataclass(frozen=True)
class RunningKDE(_KernelConstant, RetentionPolicy):
    """Eq. 7 without bounds: each dimension is normalized by the range of the data seen so far.

    For spaces with no usable bounds (unbounded observations, e.g. velocities or MuJoCo-style
    tasks). Each dimension's running range [min, max] over every experience offered is mapped to
    [-1, 1] as :class:`KDE` maps its fixed box, and the densities are those of eq. 7 under that
    normalization. A new experience is placed by the densities under the range *before* it
    arrived; when it widens the range, every stored density is recomputed exactly under the new
    one, an O(N²·D) step instead of the O(N·D) incremental update. For a stationary stream the
    range grows O(D log t) times over t inserts (records of each dimension), so the total cost
    stays near the incremental one; a drifting stream pays O(N²·D) at every new record. Under
    ``vmap`` both branches run, so every insert costs O(N²·D): prefer :class:`KDE` with bounds
    in the vmapped engine.

    Args:
        C: kernel constant, as in :class:`KDE`; ``"auto"``: chosen by the neighbours'-mass
            rule under the current range at each refresh (a widening range keeps the C in use
            until the next one).
    """

    C: float | Literal["auto"] = 10.0

    name: ClassVar[str] = "running-kde"

    def __post_init__(self) -> None:
        object.__setattr__(self, "C", _require_constant("RunningKDE", self.C))

    def init_aux(
        self, capacity: int, state_dim: int, action_dim: int
    ) -> RunningKDEAux | AdaptiveRunningKDEAux:
        dtype, dim = density_dtype(), state_dim + action_dim
        held = (
            jnp.zeros((dim, capacity), dtype),
            jnp.zeros((capacity,), dtype),
            jnp.full((dim,), jnp.inf, dtype),
            jnp.full((dim,), -jnp.inf, dtype),
        )
        if self.adaptive:  # as KDE's: the paper's constant until the first refresh
            return AdaptiveRunningKDEAux(*held, jnp.asarray(10.0, KERNEL_DTYPE))
        return RunningKDEAux(*held)

    @staticmethod
    def _normalize(raw: Array, low: Array, high: Array) -> Array:
        """Feature-major (D, ...) values mapped from [low, high] to [-1, 1] per dimension (a
        dimension of zero width maps to 0: it separates no points)."""
        width = high - low
        ok = jnp.isfinite(width) & (width > 0)
        centre = jnp.where(ok, (low + high) / 2, 0.0)
        scale = jnp.where(ok, 2.0 / jnp.where(ok, width, 1.0), 0.0)
        shape = (-1,) + (1,) * (raw.ndim - 1)
        return (raw - centre.reshape(shape)) * scale.reshape(shape)

    def select(self, mem: MemoryState, item: Experience, key: Array) -> tuple[Array, Array]:
        # as KDE.select: only a full memory's choice is used, so no mask over the slots
        return first_index_of_max(mem.aux.kernel_sums), jnp.bool_(True)

    def update_aux(
        self, mem: MemoryState, slot: Array, write: Array, item: Experience
    ) -> RunningKDEAux | AdaptiveRunningKDEAux:
        raw, sums, low, high = mem.aux.raw, mem.aux.kernel_sums, mem.aux.low, mem.aux.high
        C = mem.aux.C if self.adaptive else self.C
        x = jnp.concatenate([item.state, item.action], axis=-1).astype(raw.dtype)
        new_low, new_high = jnp.minimum(low, x), jnp.maximum(high, x)
        raw_after = set_index(raw, slot, x, axis=1)
        slots = jnp.arange(mem.capacity)
        valid_after = (slots < mem.size) | (slots == slot)

        def renormalized(_: None) -> Array:
            features = self._normalize(raw_after, new_low, new_high)
            return exact_kernel_sums(features, valid_after, C)

        def incremental(_: None) -> Array:
            features, x_new = self._normalize(raw, low, high), self._normalize(x, low, high)
            return incremental_kernel_sums(features, x_new, slot, mem.size, sums, C)

        grew = jnp.any(new_low < low) | jnp.any(new_high > high)
        sums = jax.lax.cond(grew, renormalized, incremental, None)
        return mem.aux._replace(raw=raw_after, kernel_sums=sums, low=new_low, high=new_high)

    def refresh(self, mem: MemoryState) -> RunningKDEAux | AdaptiveRunningKDEAux:
        """An ``"auto"`` kernel's C re-estimated under the current range and every density
        recomputed under it (O(N²·D)); a given C's state unchanged."""
        if not self.adaptive:
            return mem.aux
        features = self._normalize(mem.aux.raw, mem.aux.low, mem.aux.high)
        C = neighbours_mass_constant(features, mem.size)
        valid = jnp.arange(mem.capacity) < mem.size
        return mem.aux._replace(kernel_sums=exact_kernel_sums(features, valid, C), C=C)

    def densities(self, mem: MemoryState) -> Array:
        """Eq. 7's density of each slot under the current range; 0 for empty slots. (capacity,)."""
        return mem.aux.kernel_sums / jnp.maximum(mem.size, 1)

    def insert_cost(self, capacity: int) -> float:
        """As :class:`KDE`'s (a widening range's exact recomputation, O(capacity²), is rare)."""
        rows = 2 + (capacity / AUTO_REFRESH_OFFERS if self.adaptive else 0)
        return rows / 2 * capacity / KERNEL_ROWS_PER_BATCH_ROW


def resync(retention: KDE, mem: MemoryState) -> MemoryState:
    """The memory with its KDE densities recomputed exactly (O(N²·D)); for float32 code."""
    sums = retention.exact_kernel_sums(mem)
    return mem._replace(aux=mem.aux._replace(kernel_sums=sums))


def retention_to_dict(retention: RetentionPolicy) -> dict[str, Any]:
    """A JSON-able description: ``{"name": ..., **fields}`` (the policy must be registered)."""
    return policy_to_dict(retention, "retention")


def retention_from_dict(spec: dict[str, Any]) -> RetentionPolicy:
    """Inverse of :func:`retention_to_dict`; raises ValueError on an unknown name or field."""
    return policy_from_dict(spec, "retention")
