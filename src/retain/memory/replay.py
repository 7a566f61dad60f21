"""The imperative facade over the functional memory core, for numpy users and integrations.

    from retain import ReplayMemory, KDE
    mem = ReplayMemory(capacity=2000, state_dim=2, action_dim=3,
                       retention=KDE(low=..., high=...), seed=0)
    slot = mem.add(state, action, reward, next_state)     # int: slot written (-1: dropped)
    batch = mem.sample(16)                                 # numpy arrays, batch.indices, .weights
    mem.update_td_errors(batch.indices, td_errors)
    mem.save("memory.npz"); mem = ReplayMemory.load("memory.npz")

Everything is validated before anything changes: a rejected call raises ``ValueError`` naming
the problem and leaves the memory exactly as it was. Computation runs in JAX's x64 mode, so KDE
densities are float64 and exact; stored experiences are float32.
"""

from __future__ import annotations

import functools
import math
import os
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from retain._checks import require_flags, require_int, require_real_array
from retain.memory import core, memory_file
from retain.memory.diagnostics import KernelHealth, kernel_health
from retain.memory.policy import (
    RetentionPolicy,
    SamplingPolicy,
    counts_replays,
    is_built_in,
    require_policy,
)
from retain.memory.retention import (
    FIFO,
    KDE,
    retention_from_dict,
    retention_to_dict,
)
from retain.memory.sampling import (
    Batch,
    Uniform,
    sample,
    sampler_from_dict,
    sampler_to_dict,
)
from retain.memory.storage import Experience, MemoryState
from retain.persist import write_atomic

__all__ = [
    "ADD_DOMAIN",
    "SAMPLE_DOMAIN",
    "SOURCE_DOMAIN",
    "ReplayMemory",
    "derived_key",
    "int_at_least",
    "numpy_batch",
    "one_experience",
    "training_progress",
]

#: Domains of the per-call keys derived from the seed: fold_in(fold_in(seed_key, domain), n).
ADD_DOMAIN, SAMPLE_DOMAIN = 0, 1
#: The key domain of a facade's mixture draws over storage of its own
#: (:func:`retain.memory.mixture.draw_sources`).
SOURCE_DOMAIN = 2


# ----------------------------------------------------------------------------- validation


def one_experience(
    state_dim: int,
    action_dim: int,
    state: Any,
    action: Any,
    reward: Any,
    next_state: Any,
    terminated: Any,
    exploration: Any,
) -> Experience:
    """One experience, validated: state (S,), action (A,), reward (), next_state (S,),
    terminated (), exploration (); ValueError naming the first bad field."""
    return Experience(
        require_real_array(state, "state", (state_dim,)),
        require_real_array(action, "action", (action_dim,)),
        require_real_array(reward, "reward", ()),
        require_real_array(next_state, "next_state", (state_dim,)),
        require_flags(terminated, "terminated", ()),
        require_real_array(exploration, "exploration", ()),
    )


def int_at_least(value: Any, name: str, least: int = 1, most: int | None = None) -> int:
    """Like :func:`require_int`, also accepting numpy integers (e.g. from np.arange)."""
    return require_int(name, int(value) if isinstance(value, np.integer) else value, least, most)


# ------------------------------------------------------------------------ jitted kernels


def training_progress(value: Any) -> np.float32:
    """``value`` as a float32 in [0, 1]; ValueError naming it otherwise."""
    if isinstance(value, bool) or not isinstance(value, int | float | np.integer | np.floating):
        raise ValueError(f"progress must be a number in [0, 1], got {value!r}")
    if not 0.0 <= float(value) <= 1.0:
        raise ValueError(f"progress must lie in [0, 1], got {value!r}")
    return np.float32(value)


def derived_key(seed: int | jax.Array, domain: int, counter: int | jax.Array) -> jax.Array:
    """The key of a facade's ``counter``-th call of one kind (``domain``: :data:`ADD_DOMAIN`,
    :data:`SAMPLE_DOMAIN`, :data:`SOURCE_DOMAIN`): fold_in(fold_in(key(seed), domain), counter)."""
    return jax.random.fold_in(jax.random.fold_in(jax.random.key(seed), domain), counter)


# Keys are derived inside the compiled calls, so one add or sample is one dispatch.
@functools.partial(
    jax.jit, static_argnums=0, donate_argnums=1, compiler_options=core.WRITE_COMPILER_OPTIONS
)
def _add(retention: RetentionPolicy, mem: MemoryState, item: Experience, seed, counter):
    return core.add(retention, mem, item, derived_key(seed, ADD_DOMAIN, counter))


# A policy from outside retain writes through this copy-keeping twin: its slots are checked
# before the new state replaces the old, so a bad slot changes nothing.
_add_kept = jax.jit(
    _add.__wrapped__, static_argnums=0, compiler_options=core.WRITE_COMPILER_OPTIONS
)


@functools.partial(jax.jit, static_argnums=0, donate_argnums=1)
def _refresh(retention: RetentionPolicy, mem: MemoryState) -> MemoryState:
    return core.refresh(retention, mem)


@functools.partial(jax.jit, static_argnums=(1, 4))
def _sample(
    mem: MemoryState, sampler: SamplingPolicy, seed, counter, batch_size: int, progress
) -> tuple[Batch, MemoryState]:
    batch = sample(mem, sampler, derived_key(seed, SAMPLE_DOMAIN, counter), batch_size, progress)
    if counts_replays(sampler):
        mem = core.count_replays((mem,), batch.source, batch.indices)[0]
    return batch, mem


@functools.partial(jax.jit, donate_argnums=0)
def _update(mem: MemoryState, indices: jax.Array, td_errors: jax.Array) -> MemoryState:
    return core.update_td_errors(mem, indices, td_errors)


def numpy_batch(batch: Batch) -> Batch:
    """``batch`` with every field a numpy array (what the facades return)."""
    return Batch(*(np.asarray(field) for field in batch))


# ------------------------------------------------------------------------------- facade


class ReplayMemory:
    """A fixed-capacity replay memory with a retention policy and a sampling policy.

    Args:
        capacity: number of slots (>= 1).
        state_dim: S, length of a state vector.
        action_dim: A, length of an action vector.
        retention: who gets overwritten when full: ``FIFO()`` (default), ``KDE(low, high, C)``,
            ``TDE()``, ``Reservoir()``, ``Full()``, or any
            :class:`~retain.memory.policy.RetentionPolicy` (register it to save the memory).
        sampling: who gets read: ``Uniform()`` (default), ``Prioritized(alpha, beta)``, or any
            :class:`~retain.memory.policy.SamplingPolicy`.
        seed: the one seed all of this memory's randomness derives from.
    """

    def __init__(
        self,
        capacity: int,
        state_dim: int,
        action_dim: int,
        retention: RetentionPolicy | None = None,
        sampling: SamplingPolicy | None = None,
        seed: int = 0,
    ) -> None:
        self._capacity = int_at_least(capacity, "capacity", most=core.MAX_CAPACITY)
        self._state_dim = int_at_least(state_dim, "state_dim")
        self._action_dim = int_at_least(action_dim, "action_dim", least=0)
        self._retention = FIFO() if retention is None else retention
        self._sampling = Uniform() if sampling is None else sampling
        require_policy(self._retention, RetentionPolicy, "retention")
        require_policy(self._sampling, SamplingPolicy, "sampling")
        self._seed = int_at_least(seed, "seed", least=0)
        with jax.enable_x64(True):
            self._mem = core.init(
                self._retention, self._capacity, self._state_dim, self._action_dim
            )
            # every write keeps it (core checks policies' states), so it is computed once
            self._structure = core.structure(self._mem)
        self._size = 0
        self._count = 0
        self._samples_drawn = 0

    # -- description ---------------------------------------------------------------------
    capacity = property(lambda self: self._capacity, doc="Number of slots.")
    state_dim = property(lambda self: self._state_dim, doc="Length S of a state vector.")
    action_dim = property(lambda self: self._action_dim, doc="Length A of an action vector.")
    retention = property(lambda self: self._retention, doc="The retention policy.")
    sampling = property(lambda self: self._sampling, doc="The sampling policy.")
    seed = property(lambda self: self._seed, doc="The seed all randomness derives from.")
    offered = property(lambda self: self._count, doc="Experiences offered so far (kept or not).")

    def __len__(self) -> int:
        return self._size

    def __repr__(self) -> str:
        return (
            f"ReplayMemory(capacity={self._capacity}, state_dim={self._state_dim}, "
            f"action_dim={self._action_dim}, retention={self._retention!r}, "
            f"sampling={self._sampling!r}, seed={self._seed}, size={self._size})"
        )

    @property
    def memory_state(self) -> MemoryState:
        """A copy of the functional state, for use with :mod:`retain.memory.core`."""
        return jax.tree_util.tree_map(jnp.copy, self._mem)

    @property
    def state(self) -> MemoryState:
        """The functional state itself, not a copy: for a call that reads it now and hands
        its result to :meth:`replace_state` (as :class:`~retain.memory.mixture.MixtureMemory`
        does). The memory's next write may reuse its arrays' buffers (donation): keep
        :attr:`memory_state` instead."""
        return self._mem

    def replace_state(self, mem: MemoryState) -> None:
        """Make ``mem`` this memory's functional state: one returned by a functional call
        (:mod:`retain.memory.core`, :mod:`retain.memory.sampling`) on :attr:`state` or
        :attr:`memory_state`, with the same structure, shapes and dtypes. ValueError otherwise,
        and nothing changes. (How :class:`~retain.memory.mixture.MixtureMemory` runs several
        memories in one call.)
        """
        with jax.enable_x64(True):  # float64 KDE state stays float64 when read
            same = isinstance(mem, MemoryState) and core.structure(mem) == self._structure
        if not same:
            raise ValueError(
                "replace_state needs a MemoryState of this memory's structure, shapes and dtypes "
                f"(capacity {self._capacity}, S = {self._state_dim}, A = {self._action_dim}, "
                f"retention {self._retention!r})"
            )
        size, count = int(mem.size), int(mem.count)
        if not 0 <= size <= min(count, self._capacity):
            raise ValueError(f"replace_state: size {size} with {count} offers does not fit")
        self._mem, self._size, self._count = mem, size, count

    # -- contents ------------------------------------------------------------------------
    def _filled(self, array: jax.Array) -> np.ndarray:
        return np.array(array[: self._size])

    @property
    def states(self) -> np.ndarray:
        """Stored states in slot order, float32 (len, S)."""
        return self._filled(self._mem.storage.state)

    @property
    def actions(self) -> np.ndarray:
        """Stored actions in slot order, float32 (len, A)."""
        return self._filled(self._mem.storage.action)

    @property
    def rewards(self) -> np.ndarray:
        """Stored rewards in slot order, float32 (len,)."""
        return self._filled(self._mem.storage.reward)

    @property
    def next_states(self) -> np.ndarray:
        """Stored next states in slot order, float32 (len, S)."""
        return self._filled(self._mem.storage.next_state)

    @property
    def terminated(self) -> np.ndarray:
        """Stored terminal flags in slot order, bool (len,)."""
        return self._filled(self._mem.storage.terminated)

    @property
    def td_errors(self) -> np.ndarray:
        """Last |TD error| per slot (``inf``: never replayed), float32 (len,)."""
        return self._filled(self._mem.td_error)

    @property
    def densities(self) -> np.ndarray:
        """Each stored experience's density (eq. 7's for KDE retention), float64 (len,), for a
        policy that keeps one (its ``densities``); ValueError for any other."""
        with jax.enable_x64(True):
            values = self._retention.densities(self._mem)
        if values is None:
            raise ValueError(
                f"densities exist only for a retention policy that keeps them (KDE, "
                f"RunningKDE), not {self._retention!r}"
            )
        return self._filled(values)

    @property
    def kernel_health(self) -> KernelHealth:
        """Whether this memory's kernel still tells its experiences apart
        (:func:`~retain.memory.diagnostics.kernel_health` of :attr:`densities`); ValueError for
        a retention policy without densities or an empty memory."""
        if len(self) == 0:
            raise ValueError("kernel_health needs a memory that holds an experience")
        with jax.enable_x64(True):
            C = self._retention.kernel_constant(self._mem)
        return kernel_health(self.densities, math.nan if C is None else float(C))

    # -- writing -------------------------------------------------------------------------
    def add(
        self,
        state: Any,
        action: Any,
        reward: Any,
        next_state: Any,
        terminated: Any = False,
        exploration: Any = 0.0,
    ) -> int:
        """Offer one experience. Returns the slot written, or -1 if the policy dropped it.

        Shapes: state (S,), action (A,), reward (), next_state (S,), terminated (),
        exploration () (the action's exploration effect, see :class:`Experience`; 0 unknown).
        """
        item = one_experience(
            self._state_dim, self._action_dim, state, action, reward, next_state, terminated,
            exploration,
        )  # fmt: skip
        return int(self._write(item))

    def add_batch(
        self,
        states: Any,
        actions: Any,
        rewards: Any,
        next_states: Any,
        terminated: Any = None,
        exploration: Any = None,
        *,
        wait: bool = True,
    ) -> np.ndarray | jax.Array:
        """Offer B experiences in order. Returns the slot of each (-1: dropped), int32 (B,).

        Shapes: states (B, S), actions (B, A), rewards (B,), next_states (B, S),
        terminated (B,) or None (all False), exploration (B,) or None (all 0). With
        ``wait=False`` the inputs are validated, the insert is dispatched and the call returns
        at once: the insert runs in the background (JAX's asynchronous dispatch) while the
        caller goes on, whatever reads the memory next waits for it, and the slots come as a
        ``jax.Array`` that ``np.asarray`` waits for. Results are the same either way.
        """
        rewards_array = np.asarray(rewards)
        if rewards_array.ndim != 1 or rewards_array.shape[0] < 1:
            raise ValueError(f"rewards must have shape (B,) with B >= 1, got {rewards_array.shape}")
        b = rewards_array.shape[0]
        flags = (
            np.zeros(b, bool)
            if terminated is None
            else require_flags(terminated, "terminated", (b,))
        )
        item = Experience(
            require_real_array(states, "states", (b, self._state_dim)),
            require_real_array(actions, "actions", (b, self._action_dim)),
            require_real_array(rewards, "rewards", (b,)),
            require_real_array(next_states, "next_states", (b, self._state_dim)),
            flags,
            np.zeros(b, np.float32)
            if exploration is None
            else require_real_array(exploration, "exploration", (b,)),
        )
        slots = self._write(item)
        return np.asarray(slots) if wait else slots

    def _write(self, item: Experience) -> jax.Array:
        """Dispatch the insert; returns the slots as a (possibly not yet computed) JAX array.

        A policy with a ``refresh_period`` (e.g. :class:`~retain.memory.rank.Expl`) is
        refreshed each time the offers reach a multiple of it, in the middle of a batch too.
        """
        period = self._retention.refresh_period
        if period is None or item.reward.ndim == 0:
            slots = self._write_chunk(item)
            if period is not None and self._count % period == 0:
                self._refresh()
            return slots
        b, parts, start = item.reward.shape[0], [], 0
        while start < b:
            stop = min(b, start + period - self._count % period)
            chunk = Experience(*(field[start:stop] for field in item))
            parts.append(self._write_chunk(chunk))
            if self._count % period == 0:
                self._refresh()
            start = stop
        return jnp.concatenate(parts)

    def _write_chunk(self, item: Experience) -> jax.Array:
        with jax.enable_x64(True):
            if is_built_in(self._retention):
                self._mem, slots = _add(self._retention, self._mem, item, self._seed, self._count)
            else:  # a user's policy: checked before the memory changes
                mem, slots = _add_kept(self._retention, self._mem, item, self._seed, self._count)
                found = np.asarray(slots)
                bad = (found < -1) | (found >= self._capacity)
                core.refuse_slot(self._retention, self._capacity, bad, found)
                self._mem = mem
        count = int(np.prod(item.reward.shape, dtype=np.int64))
        self._count += count
        # While filling, every policy writes the next free slot; once full, size stays.
        self._size = min(self._capacity, self._size + count)
        return slots

    def _refresh(self) -> None:
        with jax.enable_x64(True):
            self._mem = _refresh(self._retention, self._mem)

    # -- reading -------------------------------------------------------------------------
    def sample(self, batch_size: int, progress: float = 0.0) -> Batch:
        """A mini-batch drawn by the sampling policy, as numpy arrays (see :class:`Batch`).

        ``progress`` in [0, 1] (the fraction of training done) sets the exponent of samplers
        that anneal it (:class:`RankPrioritized`, :class:`ReplayCorrected`); others ignore it.
        The replays are counted for samplers that read the counts (FIS)."""
        batch_size = int_at_least(batch_size, "batch_size")
        progress = training_progress(progress)
        if self._size == 0:
            raise ValueError("cannot sample from an empty memory; add experiences first")
        with jax.enable_x64(True):
            batch, mem = _sample(
                self._mem, self._sampling, self._seed, self._samples_drawn, batch_size, progress
            )
            batch = numpy_batch(batch)
        self._mem = mem
        self._samples_drawn += 1
        return batch

    def update_td_errors(self, indices: Any, td_errors: Any) -> None:
        """Record the |TD error| of replayed slots. Shapes: indices (B,), td_errors (B,)."""
        indices_array = np.asarray(indices)
        if indices_array.dtype.kind not in "iu" or indices_array.ndim != 1:
            raise ValueError(
                f"indices must be a 1-D integer array, got dtype {indices_array.dtype} "
                f"and shape {indices_array.shape}"
            )
        if indices_array.size and (indices_array.min() < 0 or indices_array.max() >= self._size):
            raise ValueError(f"indices must lie in [0, {self._size}), got {indices_array.tolist()}")
        errors = require_real_array(td_errors, "td_errors", indices_array.shape)
        with jax.enable_x64(True):
            self._mem = _update(self._mem, indices_array.astype(np.int32), errors)

    # -- persistence ---------------------------------------------------------------------
    def _arrays(self) -> dict[str, np.ndarray]:
        mem = self._mem
        arrays = {f"storage.{name}": np.asarray(v) for name, v in mem.storage._asdict().items()}
        arrays["size"] = np.asarray(mem.size)
        arrays["count"] = np.asarray(mem.count)
        arrays["td_error"] = np.asarray(mem.td_error)
        arrays["replays"] = np.asarray(mem.replays)
        for i, leaf in enumerate(jax.tree_util.tree_leaves(mem.aux)):
            arrays[f"aux.{i}"] = np.asarray(leaf)
        return arrays

    def to_bytes(self) -> bytes:
        """The whole memory as the bytes of a checksummed, versioned npz file."""
        header = {
            "capacity": self._capacity,
            "state_dim": self._state_dim,
            "action_dim": self._action_dim,
            "retention": retention_to_dict(self._retention),
            "sampling": sampler_to_dict(self._sampling),
            "seed": self._seed,
            "samples_drawn": self._samples_drawn,
        }
        return memory_file.encode(header, self._arrays())

    def save(self, path: str | os.PathLike) -> Path:
        """Write the whole memory to ``path`` (npz) atomically; returns the path."""
        path = Path(path)
        write_atomic(path, self.to_bytes())
        return path

    @classmethod
    def load(cls, path: str | os.PathLike) -> ReplayMemory:
        """Read a memory written by :meth:`save`; ValueError if the file is not one or corrupt."""
        path = Path(path)
        try:
            payload = path.read_bytes()
        except OSError as error:
            raise ValueError(f"{path} is not a readable retain memory file: {error}") from error
        return cls.from_bytes(payload, source=str(path))

    @classmethod
    def from_bytes(cls, payload: bytes, source: str = "the data") -> ReplayMemory:
        """Rebuild a memory from :meth:`to_bytes` output; ValueError if damaged or foreign."""
        meta, arrays = memory_file.decode(payload, source)
        memory = cls(
            meta["capacity"],
            meta["state_dim"],
            meta["action_dim"],
            retention=retention_from_dict(meta["retention"]),
            sampling=sampler_from_dict(meta["sampling"]),
            seed=meta["seed"],
        )
        template = memory._arrays()
        if "storage.exploration" not in arrays and "storage.state" in arrays:
            # written before experiences recorded their exploration effect: unknown, 0
            arrays["storage.exploration"] = np.zeros_like(template["storage.exploration"])
        if "replays" not in arrays and "td_error" in arrays:
            # written before memories counted replays: none counted
            arrays["replays"] = np.zeros_like(template["replays"])
        features = arrays.get("aux.0")
        if (
            isinstance(memory.retention, KDE)
            and features is not None
            and features.dtype == np.float64
            and template["aux.0"].dtype == np.float32
        ):
            # written before numerics version 2 (float64 features): the float32 features are
            # the float64 ones rounded, as fresh inserts compute them; the float64 sums are
            # kept (their float64 kernel terms leave a ~1e-7 relative residual as they go)
            arrays["aux.0"] = features.astype(template["aux.0"].dtype)
        if set(template) != set(arrays) or any(
            template[k].shape != arrays[k].shape or template[k].dtype != arrays[k].dtype
            for k in template
        ):
            raise ValueError(f"{source} does not match the memory its header describes")
        memory._restore(arrays, int(meta["samples_drawn"]))
        return memory

    def _restore(self, arrays: dict[str, np.ndarray], samples_drawn: int) -> None:
        with jax.enable_x64(True):
            aux_leaves, aux_tree = jax.tree_util.tree_flatten(self._mem.aux)
            self._mem = MemoryState(
                storage=Experience(
                    **{name: jnp.asarray(arrays[f"storage.{name}"]) for name in Experience._fields}
                ),
                size=jnp.asarray(arrays["size"]),
                count=jnp.asarray(arrays["count"]),
                td_error=jnp.asarray(arrays["td_error"]),
                replays=jnp.asarray(arrays["replays"]),
                aux=jax.tree_util.tree_unflatten(
                    aux_tree, [jnp.asarray(arrays[f"aux.{i}"]) for i in range(len(aux_leaves))]
                ),
            )
        self._size = int(arrays["size"])
        self._count = int(arrays["count"])
        self._samples_drawn = samples_drawn

    # Pickling goes through the checksummed file format (SB3 pickles replay buffers).
    def __getstate__(self) -> dict[str, bytes]:
        return {"retain.ReplayMemory": self.to_bytes()}

    def __setstate__(self, state: dict[str, bytes]) -> None:
        self.__dict__.update(ReplayMemory.from_bytes(state["retain.ReplayMemory"]).__dict__)
