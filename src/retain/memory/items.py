"""Memories of experiences of any structure: pytrees of arrays, for loops that keep their own
transition layout (dones, log-probabilities, dict or image observations, flashbax's items).

An :class:`ItemMemory` stores each item exactly as given, a pytree whose structure, shapes and
dtypes an example fixes, beside the *view* its retention policy reads: the six-field
:class:`~retain.memory.storage.Experience` of the item (by default its flattened observation
and action, :func:`transition_view`). An item and its view share one slot, so whichever slot
retention picks, both are written there together: every built-in and user retention policy
works unchanged, and the six-field memories (:mod:`retain.memory.core`) are untouched.

    mem = init(KDE(low, high), 2000, example)            # example: one item, no batch axis
    mem, slots = add(KDE(low, high), mem, items, key)    # one item, or a batch (leading axis)
    batch = sample(mem, Uniform(), key, 64)              # batch.items: leaves (64, ...)

Pure functions over a NamedTuple, usable under jit and vmap (``retention``, ``sampler`` and
``view`` static). Structure mismatches are refused while tracing with ``ValueError`` naming the
field; values are not checked (that cannot raise inside ``jit``). As in :mod:`retain.memory.core`,
KDE keeps float64 densities only in x64 mode; in float32 code call
:func:`~retain.memory.retention.resync` on ``mem.index`` now and then.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from retain._checks import require_int
from retain._resources import require_fits, tree_bytes
from retain.memory import core, sampling
from retain.memory.policy import RetentionPolicy
from retain.memory.sampling import Sampler
from retain.memory.storage import (
    INDEX_DTYPE,
    STORAGE_DTYPE,
    Experience,
    MemoryState,
    gather,
    write_slot,
)

Array = jax.Array
#: A function from one item (no batch axis) to the :class:`Experience` retention reads.
View = Callable[[Any], Experience]

__all__ = [
    "ItemBatch",
    "ItemMemory",
    "add",
    "init",
    "item_structure",
    "load",
    "sample",
    "sample_mixture",
    "save",
    "transition_view",
    "update_td_errors",
]

#: Field names :func:`transition_view` looks for, in order.
OBSERVATION_FIELDS = ("obs", "observation", "observations", "state")
ACTION_FIELDS = ("action", "actions")
REWARD_FIELDS = ("reward", "rewards")
TERMINATION_FIELDS = ("terminated", "done", "dones")


class ItemMemory(NamedTuple):
    """One memory of items.

    Attributes:
        index: the retention's six-field memory of the items' views (its storage, counters,
            TD errors and policy state; see :class:`~retain.memory.storage.MemoryState`).
        items: the stored items, the example's structure with a leading ``capacity`` axis on
            every leaf; slots ``>= size`` hold zeros.
    """

    index: MemoryState
    items: Any

    @property
    def capacity(self) -> int:
        """Number of slots (static)."""
        return self.index.capacity

    @property
    def size(self) -> Array:
        """Number of filled slots, int32 ()."""
        return self.index.size


class ItemBatch(NamedTuple):
    """A mini-batch of items: ``items`` with leading axis B on every leaf; indices (B,) slots in
    their memory, weights (B,) importance weights (1 for uniform), source (B,) which memory of a
    mixture each came from."""

    items: Any
    indices: Array
    weights: Array
    source: Array


def _field(item: Any, names: Sequence[str], required: bool) -> Any:
    for name in names:
        if isinstance(item, Mapping) and name in item:
            return item[name]
        if not isinstance(item, Mapping) and hasattr(item, name):
            return getattr(item, name)
    if required:
        raise ValueError(
            f"transition_view: the item has no field named any of {', '.join(names)} "
            f"(it is a {type(item).__name__}); name the field so, or pass view= a function "
            "from one item to the Experience its retention reads"
        )
    return None


def _flat(tree: Any) -> Array:
    """Every leaf of ``tree`` raveled and concatenated, as float32 (dict observations too)."""
    leaves = jax.tree.leaves(tree)
    return jnp.concatenate([jnp.ravel(jnp.asarray(x, STORAGE_DTYPE)) for x in leaves])


def transition_view(item: Any) -> Experience:
    """The default view of one item: a mapping, NamedTuple or dataclass with an observation
    (``obs``/``observation``/``state``, an array or a pytree of them, flattened: shape (S,)) and
    an ``action`` (flattened, (A,)), and optionally a ``reward``, a termination flag
    (``terminated``/``done``) and an ``exploration`` effect; KDE's bounds then cover the S
    observation numbers, then the A action numbers. ``next_state`` is left empty (shape (0,)):
    no built-in retention reads it, and storing it would double the memory. ValueError if the
    observation or the action is missing."""
    reward = _field(item, REWARD_FIELDS, False)
    terminated = _field(item, TERMINATION_FIELDS, False)
    exploration = _field(item, ("exploration",), False)
    return Experience(
        state=_flat(_field(item, OBSERVATION_FIELDS, True)),
        action=_flat(_field(item, ACTION_FIELDS, True)),
        reward=jnp.asarray(0.0 if reward is None else jnp.ravel(reward)[0], STORAGE_DTYPE),
        next_state=jnp.zeros((0,), STORAGE_DTYPE),
        terminated=jnp.asarray(False if terminated is None else jnp.ravel(terminated)[0], bool),
        exploration=jnp.asarray(
            0.0 if exploration is None else jnp.ravel(exploration)[0], STORAGE_DTYPE
        ),
    )


def item_structure(example: Any) -> list[tuple[str, tuple[int, ...], str]]:
    """(field path, shape, dtype) of every leaf of one item, e.g. ``("['obs']['pos']", (3,),
    "float32")``: what a memory of ``example``'s items holds per slot (and its file records)."""
    leaves = jax.tree_util.tree_flatten_with_path(example)[0]
    return [
        (jax.tree_util.keystr(path), tuple(np.shape(x)), str(jnp.result_type(x)))
        for path, x in leaves
    ]


def _view_of(view: View, example: Any) -> Experience:
    """The view's output for one item, checked to be a six-field Experience of per-item shapes."""
    out = view(example)
    if not isinstance(out, Experience):
        raise ValueError(
            f"view must return a retain Experience, it returned a {type(out).__name__}"
        )
    for name in ("reward", "terminated", "exploration"):
        if jnp.shape(getattr(out, name)) != ():
            raise ValueError(
                f"view: {name} of one item must be a scalar, got shape "
                f"{jnp.shape(getattr(out, name))}"
            )
    for name in ("state", "action", "next_state"):
        if jnp.ndim(getattr(out, name)) != 1:
            raise ValueError(
                f"view: {name} of one item must be a vector, got shape "
                f"{jnp.shape(getattr(out, name))}"
            )
    return Experience(
        *(
            jnp.asarray(v, bool if n == "terminated" else STORAGE_DTYPE)
            for n, v in zip(Experience._fields, out, strict=True)
        )
    )


def _empty(retention: RetentionPolicy, capacity: int, example: Any, view: View) -> ItemMemory:
    zeros = lambda x: jnp.zeros((capacity, *jnp.shape(x)), jnp.result_type(x))  # noqa: E731
    index = core.empty_state(retention, jax.tree.map(zeros, _view_of(view, example)))
    return ItemMemory(index, jax.tree.map(zeros, example))


def init(
    retention: RetentionPolicy, capacity: int, example: Any, view: View = transition_view
) -> ItemMemory:
    """An empty memory of ``capacity`` items shaped as ``example`` (one item: a pytree of
    arrays, no batch axis). ValueError for a capacity < 1, an example without leaves, a view
    that cannot read it, or a retention that does not fit its view (e.g. KDE bounds of another
    dimension); MemoryError (with the estimated size) beyond the available RAM."""
    require_int("capacity", capacity, 1, core.MAX_CAPACITY)
    if not jax.tree.leaves(example):
        raise ValueError("example must be one item: a pytree with at least one array")
    shapes = jax.eval_shape(lambda: _empty(retention, capacity, example, view))
    require_fits(f"a memory of {capacity} items with {retention!r}", tree_bytes(shapes))
    return _empty(retention, capacity, example, view)


def _kind(dtype: Any) -> str:
    """A dtype's kind: items are cast to the stored dtype within a kind (float64 observations
    in x64 mode into float32 slots), never across kinds (floats into uint8 images)."""
    for kind in (jnp.bool_, jnp.floating, jnp.signedinteger, jnp.unsignedinteger):
        if jnp.issubdtype(dtype, kind):
            return kind.__name__
    return str(dtype)


def _batch_size(mem: ItemMemory, items: Any) -> int | None:
    """None if ``items`` is one item of the memory's structure, B if it is a batch of B;
    ValueError naming the first field that fits neither, or whose dtype is of another kind
    than the stored one (within a kind, :func:`add` casts)."""
    want = jax.tree.structure(mem.items)
    got = jax.tree.structure(items)
    if want != got:
        raise ValueError(f"items have the structure {got}, the memory holds {want}")
    sizes = set()
    for (path, slot), x in zip(
        jax.tree_util.tree_flatten_with_path(mem.items)[0], jax.tree.leaves(items), strict=True
    ):
        field, shape, stored = jax.tree_util.keystr(path), jnp.shape(x), slot.shape[1:]
        if _kind(jnp.result_type(x)) != _kind(slot.dtype):
            raise ValueError(
                f"items{field} has dtype {jnp.result_type(x)}, the memory stores {slot.dtype}"
            )
        if shape == stored:
            sizes.add(None)
        elif shape[1:] == stored and len(shape) == len(stored) + 1:
            sizes.add(shape[0])
        else:
            raise ValueError(
                f"items{field} has shape {shape}; one item's is {stored}, a batch's (B, *{stored})"
            )
    if len(sizes) != 1:
        raise ValueError(f"items mix one item and batches of sizes {sorted(map(str, sizes))}")
    return sizes.pop()


def add(
    retention: RetentionPolicy,
    mem: ItemMemory,
    items: Any,
    key: Array,
    view: View = transition_view,
) -> tuple[ItemMemory, Array]:
    """Offer one item or a batch (leading axis B on every leaf), in order, as
    :func:`retain.memory.core.add` does. Returns the memory and the slot each item was written
    to (-1 where retention dropped it): shape () for one item, (B,) for a batch. Item i's
    randomness is ``fold_in(key, i)``."""
    batch = _batch_size(mem, items)
    items = jax.tree.map(lambda x, slot: jnp.asarray(x, slot.dtype), items, mem.items)

    def one(state: ItemMemory, item: Any, k: Array) -> tuple[ItemMemory, Array]:
        index, slot = core.add_one(retention, state.index, _view_of(view, item), k)
        # A dropped item (slot -1) rewrites slot 0 with its own contents.
        stored = write_slot(state.items, jnp.maximum(slot, 0), item, slot >= 0)
        return ItemMemory(index, stored), slot

    if batch is None:
        return one(mem, items, key)

    def body(state: ItemMemory, inputs: tuple[Array, Any]) -> tuple[ItemMemory, Array]:
        i, item = inputs
        return one(state, item, jax.random.fold_in(key, i))

    return jax.lax.scan(body, mem, (jnp.arange(batch, dtype=INDEX_DTYPE), items))


def sample(
    mem: ItemMemory, sampler: Sampler, key: Array, batch_size: int, progress: Array | float = 0.0
) -> ItemBatch:
    """``batch_size`` items drawn by ``sampler`` (e.g. Uniform(), Prioritized(...)) from the
    filled slots; ``progress`` in [0, 1] sets annealed exponents."""
    indices, weights = sampling.draw(mem.index, sampler, key, batch_size, progress)
    return ItemBatch(
        gather(mem.items, indices), indices, weights, jnp.zeros((batch_size,), INDEX_DTYPE)
    )


def sample_mixture(
    mems: Sequence[ItemMemory],
    samplers: Sequence[Sampler],
    probabilities: Array,
    key: Array,
    batch_size: int,
    progress: Array | float = 0.0,
) -> ItemBatch:
    """A batch whose each element comes from memory k with probability ``probabilities[k]``
    (K,), as :func:`retain.memory.sampling.sample_mixture` draws it (empty memories get 0, the
    rest renormalized; a traced ``probabilities`` is one compiled program for every β). Every
    memory must hold items of one structure."""
    if len(mems) != len(samplers) or not mems:
        raise ValueError(f"need one sampler per memory, got {len(mems)} and {len(samplers)}")
    first = item_structure(jax.tree.map(lambda x: x[0], mems[0].items))
    for k, other in enumerate(mems[1:], 1):
        fields = item_structure(jax.tree.map(lambda x: x[0], other.items))
        for a, b in zip(first, fields, strict=False):
            if a != b:
                raise ValueError(
                    f"memory {k} holds items{b[0]} {b[1]} {b[2]}, "
                    f"memory 0 items{a[0]} {a[1]} {a[2]}"
                )
        if len(first) != len(fields):
            raise ValueError(f"memory {k} holds {len(fields)} fields, memory 0 {len(first)}")
    keys = jax.random.split(key, len(mems) + 1)
    source = sampling._mixture_sources(
        [m.index for m in mems], probabilities, keys[0], (batch_size,)
    )
    parts = [
        sample(m, s, k, batch_size, progress)
        for m, s, k in zip(mems, samplers, keys[1:], strict=True)
    ]
    return sampling._pick(source, parts)._replace(source=source)


def update_td_errors(mem: ItemMemory, indices: Array, td_errors: Array) -> ItemMemory:
    """Record |TD error| of replayed slots (indices (B,), td_errors (B,)), which TD-error
    retention and prioritized sampling read."""
    return mem._replace(index=core.update_td_errors(mem.index, indices, td_errors))


FILE_KIND = "items"


def save(path: Any, mem: ItemMemory) -> None:
    """Write ``mem`` to ``path`` atomically (a checksummed npz; the items' field paths, shapes
    and dtypes in its header)."""
    from retain.memory.memory_file import encode
    from retain.persist import write_atomic

    leaves = jax.tree.leaves(mem)
    arrays = {f"leaf{i:04d}": np.asarray(x) for i, x in enumerate(leaves)}
    item = jax.tree.map(lambda x: x[0], mem.items)
    header = {"kind": FILE_KIND, "capacity": mem.capacity, "fields": item_structure(item)}
    write_atomic(path, encode(header, arrays))


def load(path: Any, like: ItemMemory) -> ItemMemory:
    """The memory saved at ``path``, which must hold items of ``like``'s structure (e.g.
    ``init(...)`` of the same example and retention). ValueError naming the first field whose
    path, shape or dtype differs, or a damaged file; nothing else is read."""
    from pathlib import Path

    from retain.memory.memory_file import decode

    source = str(path)
    meta, arrays = decode(Path(path).read_bytes(), source)
    if meta.get("kind") != FILE_KIND:
        raise ValueError(f"{source} is not a memory of items (kind {meta.get('kind')!r})")
    want = item_structure(jax.tree.map(lambda x: x[0], like.items))
    got = [(path, tuple(shape), dtype) for path, shape, dtype in meta.get("fields", [])]
    for w, g in zip(want, got, strict=False):
        if w != g:
            raise ValueError(
                f"{source}: field {g[0]} is {g[1]} {g[2]}, the memory holds {w[0]} {w[1]} {w[2]}"
            )
    if len(want) != len(got):
        raise ValueError(
            f"{source} holds {len(got)} fields, the memory {len(want)}: "
            f"{[g[0] for g in got]} against {[w[0] for w in want]}"
        )
    leaves, treedef = jax.tree.flatten(like)
    if meta.get("capacity") != like.capacity or len(arrays) != len(leaves):
        raise ValueError(
            f"{source} holds a memory of {meta.get('capacity')} slots, "
            f"not {like.capacity}, or of another retention policy"
        )
    loaded = []
    for i, x in enumerate(leaves):
        array = arrays[f"leaf{i:04d}"]
        if array.shape != np.shape(x) or array.dtype != jnp.result_type(x):
            raise ValueError(
                f"{source}: its retention state differs from the memory's "
                f"(array {i}: {array.shape} {array.dtype}, want {np.shape(x)} "
                f"{jnp.result_type(x)})"
            )
        loaded.append(jnp.asarray(array))
    return jax.tree.unflatten(treedef, loaded)
