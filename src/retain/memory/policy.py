"""What a retention or sampling policy is, and the registries that save and load them by name.

A policy is a frozen (hashable) dataclass, so it can be a static argument of ``jit``; its
fields are its whole configuration and must be JSON-able (numbers, strings, booleans, tuples of
those). Register it under its ``name`` so that memories holding it can be saved and loaded, and
engine configs holding it can be written to ``config.json``::

    @register_retention
    @dataclasses.dataclass(frozen=True)
    class KeepLargestReward:
        name: ClassVar[str] = "largest-reward"
        def init_aux(self, capacity, state_dim, action_dim): return ()
        def select(self, mem, item, key): ...          # (slot, write)
        def update_aux(self, mem, slot, write, item): return mem.aux

The same object then works in :class:`~retain.memory.replay.ReplayMemory`, in save/load, in
:func:`retain.memory.core.add` and in the engine (``MemorySpec(KeepLargestReward(), 2000)``).
docs/memory.md walks through a complete one.
"""

from __future__ import annotations

import dataclasses
from typing import Any, ClassVar, Protocol, TypeVar, runtime_checkable

import jax

from retain.memory.storage import Experience, MemoryState

Array = jax.Array

__all__ = [
    "ENTRY_POINTS",
    "RetentionPolicy",
    "SamplingPolicy",
    "UnknownPolicyError",
    "counts_replays",
    "is_built_in",
    "load_declared_policies",
    "policy_from_dict",
    "policy_to_dict",
    "register_retention",
    "register_sampling",
    "registered_retention",
    "registered_sampling",
    "require_policy",
    "uses_td_errors",
]


@runtime_checkable
class RetentionPolicy(Protocol):
    """Who is overwritten once a memory is full. Used by :func:`retain.memory.core.add`.

    While the memory is filling, every policy writes the next free slot; ``select`` is asked
    only for the slot to overwrite once it is full.

    Attributes:
        name: the registry name (class attribute), e.g. "kde".
        uses_td_errors: optional class attribute; True if ``select`` reads ``mem.td_error``, so
            the engine must write replayed |TD errors| back (e.g. TD-error retention).

    Optional: ``refresh(mem) -> aux``, periodic work kept out of the per-write path (e.g. a
    re-ranking): the engine calls it after each episode's writes, ``ReplayMemory`` whenever its
    offers reach a multiple of the policy's ``refresh_period`` (:mod:`retain.memory.rank`).
    """

    name: ClassVar[str]

    def init_aux(self, capacity: int, state_dim: int, action_dim: int) -> Any:
        """The policy's own state for an empty memory: a pytree of arrays whose shapes depend
        only on the sizes (``()`` if none). It is saved with the memory, leaf by leaf."""
        ...

    def select(self, mem: MemoryState, item: Experience, key: Array) -> tuple[Array, Array]:
        """(slot int32 (), write bool ()): where a full memory writes ``item`` (one
        experience, no batch axis) and whether it writes at all (False drops it)."""
        ...

    def update_aux(self, mem: MemoryState, slot: Array, write: Array, item: Experience) -> Any:
        """The auxiliary state after ``item`` is written at ``slot`` when ``write`` (``mem`` is
        the state before the write; while filling, ``slot`` is the next free one)."""
        ...


@runtime_checkable
class SamplingPolicy(Protocol):
    """Who is read: the slots of a mini-batch. Used by :func:`retain.memory.sampling.sample`.

    Attributes:
        name: the registry name (class attribute), e.g. "uniform".
        uses_td_errors: optional class attribute; True if ``draw`` reads ``mem.td_error``.
        counts_replays: optional class attribute; True if ``draw`` reads ``mem.replays`` (how
            often each slot was replayed), so the engine and the facade count every draw.
    """

    name: ClassVar[str]

    def draw(self, mem: MemoryState, key: Array, batch_size: int) -> tuple[Array, Array]:
        """(indices int32 (B,), importance weights float32 (B,)) of one batch, drawn among the
        ``mem.size`` filled slots (the memory is not empty when the facade calls this)."""
        ...


_RETENTION: dict[str, type] = {}
_SAMPLING: dict[str, type] = {}

P = TypeVar("P", bound=type)


def _register(registry: dict[str, type], kind: str, methods: tuple[str, ...], cls: P) -> P:
    name = getattr(cls, "name", None)
    if not isinstance(name, str) or not name:
        raise ValueError(f"a {kind} policy needs a class attribute `name` (a non-empty str)")
    if not (dataclasses.is_dataclass(cls) and cls.__dataclass_params__.frozen):
        raise ValueError(f"{kind} policy {cls.__name__} must be a frozen dataclass (hashable)")
    missing = [m for m in methods if not callable(getattr(cls, m, None))]
    if missing:
        raise ValueError(f"{kind} policy {cls.__name__} lacks method(s) {missing}")
    held = registry.get(name)
    if held is not None and held is not cls and held.__qualname__ != cls.__qualname__:
        raise ValueError(f"{kind} policy name {name!r} is taken by {held.__qualname__}")
    registry[name] = cls
    return cls


def register_retention(cls: P) -> P:
    """Register a retention policy class under its ``name`` (usable as a decorator).

    ValueError if it is not a frozen dataclass with a name and the protocol's methods, or if
    another class holds the name. Re-registering the same class (e.g. on reload) is allowed.
    """
    return _register(_RETENTION, "retention", ("init_aux", "select", "update_aux"), cls)


def register_sampling(cls: P) -> P:
    """Register a sampling policy class under its ``name`` (usable as a decorator); as
    :func:`register_retention`."""
    return _register(_SAMPLING, "sampling", ("draw",), cls)


def registered_retention() -> dict[str, type]:
    """The registered retention policies by name (a copy)."""
    return dict(_RETENTION)


def registered_sampling() -> dict[str, type]:
    """The registered sampling policies by name (a copy)."""
    return dict(_SAMPLING)


def require_policy(policy: Any, protocol: type, what: str) -> None:
    """ValueError naming ``what`` unless ``policy`` is an instance implementing ``protocol``
    (:class:`RetentionPolicy` or :class:`SamplingPolicy`) and is hashable (a static ``jit``
    argument)."""
    if isinstance(policy, type) or not isinstance(policy, protocol):
        raise ValueError(
            f"{what} must be a {protocol.__name__} instance (see retain.memory.policy), "
            f"got {policy!r}"
        )
    try:
        hash(policy)
    except TypeError as error:
        raise ValueError(f"{what} {policy!r} must be hashable (a frozen dataclass)") from error


def uses_td_errors(policy: Any) -> bool:
    """Whether ``policy`` reads the memory's |TD errors| (its ``uses_td_errors`` attribute)."""
    return bool(getattr(policy, "uses_td_errors", False))


def counts_replays(policy: Any) -> bool:
    """Whether ``policy`` (a sampler) reads each slot's replay count (its ``counts_replays``
    attribute), so every draw must be counted."""
    return bool(getattr(policy, "counts_replays", False))


#: The entry-point group in which a package declares the modules that register its policies
#: (``[project.entry-points."retain.policies"]  oldest-half = "own.oldest_half"``): results
#: holding them are then read without an import.
ENTRY_POINTS = "retain.policies"
_LOADED_ENTRY_POINTS: set[str] = set()


def load_declared_policies() -> list[str]:
    """Import every module declared in the ``retain.policies`` entry-point group (each once),
    so that the policies they register are known. Returns the modules loaded now. A declared
    module that fails to import raises ImportError naming its package."""
    from importlib.metadata import entry_points

    loaded = []
    for point in entry_points(group=ENTRY_POINTS):
        if point.value in _LOADED_ENTRY_POINTS:
            continue
        try:
            point.load()
        except Exception as error:
            package = point.dist.name if point.dist is not None else "an installed package"
            raise ImportError(
                f"{package} declares retain policies in {point.value!r} ({ENTRY_POINTS} entry "
                f"point {point.name!r}), which failed to import: {error}"
            ) from error
        _LOADED_ENTRY_POINTS.add(point.value)
        loaded.append(point.value)
    return loaded


class UnknownPolicyError(ValueError):
    """A saved policy's name is not registered in this process: its module was not imported.
    Not damage: the file is fine, and importing the module (``--import MODULE`` on the
    command line) or installing the package that declares it reads it."""

    def __init__(
        self, policy_kind: str, name: Any, module: str | None, known: list[str], source: str = ""
    ):
        self.policy_kind, self.name, self.module, self.known = policy_kind, name, module, known
        where = f" (registered by module `{module}`)" if module else ""
        if module:
            how = f"pass `--import {module}` or install the package that declares it"
            how += f" ({ENTRY_POINTS} entry point); in Python, `import {module}` first"
        else:
            how = "import the module that registers it first (`--import MODULE`)"
        prefix = f"{source} is fine, but holds an " if source else ""
        super().__init__(
            f"{prefix}unknown {policy_kind} policy {name!r}{where}: {how}. Known: "
            f"{', '.join(known)}"
        )


def is_built_in(policy: Any) -> bool:
    """Whether ``policy`` is one of retain's own (its class is defined in the package): saved
    without its module, and trusted to choose valid slots (a user's policy is checked)."""
    return type(policy).__module__.startswith("retain.")


def _registry(policy_kind: str) -> dict[str, type]:
    if policy_kind not in ("retention", "sampling"):
        raise ValueError(f"policy kind must be 'retention' or 'sampling', got {policy_kind!r}")
    return _RETENTION if policy_kind == "retention" else _SAMPLING


def policy_to_dict(policy: Any, policy_kind: str) -> dict[str, Any]:
    """``{"name": ..., **fields}``, JSON-able; ValueError if the policy is not registered."""
    registry = _registry(policy_kind)
    name = getattr(policy, "name", None)
    if registry.get(name) is not type(policy):
        raise ValueError(
            f"{policy_kind} policy {policy!r} is not registered, so it cannot be saved; "
            f"decorate its class with retain.memory.register_{policy_kind}"
        )
    spec = {"name": name, **dataclasses.asdict(policy)}
    if not is_built_in(policy):  # a user's: say where it comes from
        spec["module"] = type(policy).__module__
    return spec


def policy_from_dict(spec: Any, policy_kind: str) -> Any:
    """Inverse of :func:`policy_to_dict`; ValueError on an unknown name or bad fields."""
    registry = _registry(policy_kind)
    if not isinstance(spec, dict):
        raise ValueError(f"a {policy_kind} policy must be described by a dict, got {spec!r}")
    fields = dict(spec)
    name = fields.pop("name", None)
    module = fields.pop("module", None)
    if name not in registry:
        load_declared_policies()
    if name not in registry:
        raise UnknownPolicyError(policy_kind, name, module, sorted(registry))
    # JSON has no tuples: a list field comes back as the tuple it was
    fields = {k: tuple(v) if isinstance(v, list) else v for k, v in fields.items()}
    try:
        return registry[name](**fields)
    except TypeError as error:
        raise ValueError(f"bad fields for {policy_kind} policy {name!r}: {error}") from error
