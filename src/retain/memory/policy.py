"""What a retention or sampling policy is, and the registries that save and load them by name.

A policy is a frozen (hashable) dataclass, so it can be a static argument of ``jit``; its
fields are its whole configuration and must be JSON-able (numbers, strings, booleans, tuples of
those). Register it under its ``name`` so that memories holding it can be saved and loaded, and
engine configs holding it can be written to ``config.json``. Subclassing the protocol gives
every optional member its default (no state of its own, no refresh, no TD errors read)::

    @register_retention
    @dataclasses.dataclass(frozen=True)
    class KeepLargestReward(RetentionPolicy):
        name: ClassVar[str] = "largest-reward"
        def select(self, mem, item, key): ...          # (slot, write)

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
    "MEMBERS",
    "RetentionPolicy",
    "SamplingPolicy",
    "UnknownPolicyError",
    "counts_replays",
    "is_built_in",
    "lacking",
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
    only for the slot to overwrite once it is full. Every member but ``name`` and ``select``
    has a default: subclass this protocol to inherit them (a class that only matches it
    structurally must define every member itself; :func:`require_policy` names what it lacks).

    Attributes:
        name: the registry name (class attribute), e.g. "kde".
        uses_td_errors: True if ``select`` reads ``mem.td_error``, so the engine and the
            facade write replayed |TD errors| back (TD-error retention). Default False.
        needs_exploration: True if ``select`` reads ``mem.storage.exploration`` (the
            exploration effect of each action), so a Stable-Baselines3 buffer needs it
            recorded (:class:`~retain.integrations.sb3.RecordExploration`). Default False.
        refresh_period: offers between two :meth:`refresh` calls in
            :class:`~retain.memory.replay.ReplayMemory` (the engine refreshes after every
            episode's writes instead); None (the default): the facade never refreshes.
    """

    name: ClassVar[str]
    uses_td_errors: ClassVar[bool] = False
    needs_exploration: ClassVar[bool] = False
    refresh_period: ClassVar[int | None] = None

    def init_aux(self, capacity: int, state_dim: int, action_dim: int) -> Any:
        """The policy's own state for an empty memory: a pytree of arrays whose shapes depend
        only on the sizes. It is saved with the memory, leaf by leaf. Default ``()``: none."""
        return ()

    def select(self, mem: MemoryState, item: Experience, key: Array) -> tuple[Array, Array]:
        """(slot int32 (), write bool ()): where a full memory writes ``item`` (one
        experience, no batch axis) and whether it writes at all (False drops it)."""
        ...

    def update_aux(self, mem: MemoryState, slot: Array, write: Array, item: Experience) -> Any:
        """The auxiliary state after ``item`` is written at ``slot`` when ``write`` (``mem`` is
        the state before the write; while filling, ``slot`` is the next free one). Default:
        ``mem.aux`` unchanged."""
        return mem.aux

    def refresh(self, mem: MemoryState) -> Any:
        """The auxiliary state after periodic work kept out of the per-write path (e.g. a
        re-ranking, :mod:`retain.memory.rank`), same structure as ``mem.aux``. Default:
        ``mem.aux`` unchanged."""
        return mem.aux

    def densities(self, mem: MemoryState) -> Array | None:
        """Each slot's density, float (capacity,), for a policy that keeps one (KDE), read by
        :attr:`ReplayMemory.densities <retain.memory.replay.ReplayMemory.densities>`. Default
        None: the policy has none."""
        return None

    def kernel_constant(self, mem: MemoryState) -> Array | None:
        """The kernel constant C the :meth:`densities` are under now, float (), for a policy
        whose kernel has one (KDE: its given C, or the one an ``"auto"`` kernel chose). Default
        None: the policy has none."""
        return None

    def insert_cost(self, capacity: int) -> float:
        """The compute of one write into a full memory of ``capacity`` slots, relative to one
        mini-batch row of a network update; the sweep scheduler orders and packs jobs by it
        (:func:`retain.engine.driver.relative_cost`). Default 0: a write costs O(1)."""
        return 0.0


@runtime_checkable
class SamplingPolicy(Protocol):
    """Who is read: the slots of a mini-batch. Used by :func:`retain.memory.sampling.sample`.

    Every member but ``name`` and ``draw`` has a default: subclass this protocol to inherit
    them, as for :class:`RetentionPolicy`.

    Attributes:
        name: the registry name (class attribute), e.g. "uniform".
        uses_td_errors: True if ``draw`` reads ``mem.td_error``. Default False.
        counts_replays: True if ``draw`` reads ``mem.replays`` (how often each slot was
            replayed), so the engine and the facade count every draw. Default False.
        anneals: True if ``draw`` takes ``progress=``, the training done in [0, 1] (e.g. an
            importance exponent annealed towards 1); the engine, the mixture and the facade
            pass it. Default False: ``draw(mem, key, batch_size)``.
        plans_episodes: True if the engine should draw an episode's batches at once with
            :meth:`plan` (e.g. stratified over the episode) instead of one ``draw`` per update.
            Default False.
    """

    name: ClassVar[str]
    uses_td_errors: ClassVar[bool] = False
    counts_replays: ClassVar[bool] = False
    anneals: ClassVar[bool] = False
    plans_episodes: ClassVar[bool] = False

    def draw(self, mem: MemoryState, key: Array, batch_size: int) -> tuple[Array, Array]:
        """(indices int32 (B,), importance weights float32 (B,)) of one batch, drawn among the
        ``mem.size`` filled slots (the memory is not empty when the facade calls this)."""
        ...

    def plan(
        self, mem: MemoryState, key: Array, position: Array, count: Array, progress: Array
    ) -> tuple[Array, Array]:
        """An episode's draws from this memory at once: (slots (D,), weights (D,)) for D =
        ``position.shape[0]`` candidate draws, of which the ``count`` whose ``position`` (each
        draw's index among this memory's draws, (D,)) is below ``count`` are used. Default: D
        independent draws of :meth:`draw` with ``key``."""
        d = position.shape[0]
        if self.anneals:
            return self.draw(mem, key, d, progress=progress)  # type: ignore[call-arg]
        return self.draw(mem, key, d)


_RETENTION: dict[str, type] = {}
_SAMPLING: dict[str, type] = {}

P = TypeVar("P", bound=type)


def _register(
    registry: dict[str, type], kind: str, protocol: type, methods: tuple[str, ...], cls: P
) -> P:
    name = getattr(cls, "name", None)
    if not isinstance(name, str) or not name:
        raise ValueError(f"a {kind} policy needs a class attribute `name` (a non-empty str)")
    if not (dataclasses.is_dataclass(cls) and cls.__dataclass_params__.frozen):
        raise ValueError(f"{kind} policy {cls.__name__} must be a frozen dataclass (hashable)")
    missing = [m for m in methods if getattr(cls, m, None) is getattr(protocol, m)]
    missing += lacking(cls, protocol)
    if missing:
        raise ValueError(
            f"{kind} policy {cls.__name__} lacks {missing}: define them, or subclass "
            f"retain.memory.{protocol.__name__} for the defaults of all but {list(methods)}"
        )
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
    return _register(_RETENTION, "retention", RetentionPolicy, ("select",), cls)


def register_sampling(cls: P) -> P:
    """Register a sampling policy class under its ``name`` (usable as a decorator); as
    :func:`register_retention`."""
    return _register(_SAMPLING, "sampling", SamplingPolicy, ("draw",), cls)


def registered_retention() -> dict[str, type]:
    """The registered retention policies by name (a copy)."""
    return dict(_RETENTION)


def registered_sampling() -> dict[str, type]:
    """The registered sampling policies by name (a copy)."""
    return dict(_SAMPLING)


def _declared(protocol: type) -> tuple[str, ...]:
    """The public members ``protocol`` declares, in order: its annotated attributes, then its
    methods."""
    names = [*protocol.__annotations__, *vars(protocol)]
    return tuple(dict.fromkeys(n for n in names if not n.startswith("_")))


#: Every member of each protocol, the ones with a default included (read from the protocols).
MEMBERS: dict[type, tuple[str, ...]] = {p: _declared(p) for p in (RetentionPolicy, SamplingPolicy)}


def lacking(cls: type, protocol: type) -> list[str]:
    """The members of ``protocol`` (:data:`MEMBERS`) that class ``cls`` neither defines nor
    inherits."""
    return [m for m in MEMBERS[protocol] if not hasattr(cls, m)]


def require_policy(policy: Any, protocol: type, what: str) -> None:
    """ValueError naming ``what`` unless ``policy`` is an instance implementing ``protocol``
    (:class:`RetentionPolicy` or :class:`SamplingPolicy`, every member: subclassing it gives
    the defaults) and is hashable (a static ``jit`` argument)."""
    if isinstance(policy, type) or not isinstance(policy, protocol):
        lacks = [] if isinstance(policy, type) else lacking(type(policy), protocol)
        missing = f" (it lacks {lacks})" if lacks else ""
        raise ValueError(
            f"{what} must be a {protocol.__name__} instance{missing}: subclass "
            f"retain.memory.{protocol.__name__} for the defaults of its optional members; "
            f"got {policy!r}"
        )
    try:
        hash(policy)
    except TypeError as error:
        raise ValueError(f"{what} {policy!r} must be hashable (a frozen dataclass)") from error


def uses_td_errors(policy: RetentionPolicy | SamplingPolicy) -> bool:
    """Whether ``policy`` reads the memory's |TD errors| (its ``uses_td_errors``)."""
    return bool(policy.uses_td_errors)


def counts_replays(policy: SamplingPolicy) -> bool:
    """Whether ``policy`` (a sampler) reads each slot's replay count (its ``counts_replays``),
    so every draw must be counted."""
    return bool(policy.counts_replays)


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
        if module == "__main__":  # a script's own policy: no other process can import it
            how = (
                "it was defined in a script, which no other process can import: move the class "
                "into a module of its own and register it there, then `--import` that module"
            )
        elif module:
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
