"""A set of memories described as data: which memories, how batches mix them, who writes.

    layout = MemoryLayout(
        memories=(MemorySpec(FIFO(), 2000), MemorySpec(KDE(low, high), 2000)),
        mixture=Constant(0.25),            # P(an element comes from the last memory) = β
    )

The engine builds its memories from a layout; "fifo", "dual", "hypothetical", ... are named
layouts (presets) of it. A layout is frozen and hashable (a static ``jit`` argument); its
traced values, the ones a compiled program takes as inputs instead of constants (the mixture
schedule's start and end, the writer's α), are read by :meth:`MemoryLayout.knobs` and blanked
by :meth:`MemoryLayout.structural`.
"""

from __future__ import annotations

import dataclasses
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp

from retain._checks import require_int
from retain.box import Box
from retain.memory.core import MAX_CAPACITY
from retain.memory.hypothetical import Hypothetical, Simulator
from retain.memory.policy import (
    RetentionPolicy,
    SamplingPolicy,
    counts_replays,
    policy_from_dict,
    policy_to_dict,
    require_policy,
    uses_td_errors,
)
from retain.memory.sampling import Constant, Linear, Uniform

Array = jax.Array
F32 = jnp.float32

__all__ = ["Knobs", "MemoryLayout", "MemorySpec"]


@dataclasses.dataclass(frozen=True)
class MemorySpec:
    """One memory: its retention policy, its number of slots, and how batches are drawn from it."""

    retention: RetentionPolicy
    capacity: int
    sampler: SamplingPolicy = dataclasses.field(default_factory=Uniform)

    def __post_init__(self) -> None:
        require_policy(self.retention, RetentionPolicy, "MemorySpec retention")
        require_policy(self.sampler, SamplingPolicy, "MemorySpec sampler")
        require_int("MemorySpec capacity", self.capacity, 1, MAX_CAPACITY)

    @property
    def uses_td_errors(self) -> bool:
        """Whether its retention or sampling reads |TD errors| (so replays must report them)."""
        return uses_td_errors(self.retention) or uses_td_errors(self.sampler)

    @property
    def counts_replays(self) -> bool:
        """Whether its sampler reads replay counts (so replays must be counted)."""
        return counts_replays(self.sampler)

    @property
    def plans_episodes(self) -> bool:
        """Whether its sampler draws an episode's batches at once (its ``plans_episodes``)."""
        return bool(self.sampler.plans_episodes)

    def to_dict(self) -> dict[str, Any]:
        """JSON-able; the policies must be registered."""
        return {
            "retention": policy_to_dict(self.retention, "retention"),
            "capacity": self.capacity,
            "sampler": policy_to_dict(self.sampler, "sampling"),
        }

    @classmethod
    def from_dict(cls, data: Any) -> MemorySpec:
        """Inverse of :meth:`to_dict`; ValueError on unknown policies or fields."""
        if not isinstance(data, dict) or set(data) - {"retention", "capacity", "sampler"}:
            raise ValueError(
                f"a MemorySpec is a dict of retention, capacity, sampler; got {data!r}"
            )
        return cls(
            retention=policy_from_dict(data.get("retention", {"name": "fifo"}), "retention"),
            capacity=data.get("capacity", 2000),
            sampler=policy_from_dict(data.get("sampler", {"name": "uniform"}), "sampling"),
        )


class Knobs(NamedTuple):
    """A layout's traced values, float32 scalars: the writer's α, the mixture's β at the start
    and at the end of its schedule (equal for a constant one)."""

    alpha: Array
    beta: Array
    beta_final: Array


Mixture = Constant | Linear | tuple[float, ...] | None


@dataclasses.dataclass(frozen=True)
class MemoryLayout:
    """The memories an agent learns from, and how they are written and read.

    Args:
        memories: one :class:`MemorySpec` per memory; every memory is offered every experience.
        mixture: how a batch element picks its memory. ``None``: one memory. ``Constant(β)`` or
            ``Linear(β0, β1, steps)`` (over episodes): two memories, the last with probability
            β. A tuple of K probabilities (summing to 1): K memories, fixed.
        writer: a :class:`~retain.memory.hypothetical.Hypothetical` that rewrites the stream
            before any memory sees it, or None.
        observers: memories fed the same stream that are never learned from (Fig. 4's passive
            memories); their contents are reported, not sampled.
    """

    memories: tuple[MemorySpec, ...]
    mixture: Mixture = None
    writer: Hypothetical | None = None
    observers: tuple[MemorySpec, ...] = ()

    def __post_init__(self) -> None:
        memories, observers = tuple(self.memories), tuple(self.observers)
        if not memories or not all(isinstance(m, MemorySpec) for m in memories + observers):
            raise ValueError("MemoryLayout needs one or more MemorySpec memories (and observers)")
        object.__setattr__(self, "memories", memories)
        object.__setattr__(self, "observers", observers)
        k, mixture = len(memories), self.mixture
        if mixture is None:
            if k != 1:
                raise ValueError(f"{k} memories need a mixture (Constant, Linear or probabilities)")
        elif isinstance(mixture, Constant | Linear):
            if k != 2:
                raise ValueError(
                    f"a {type(mixture).__name__} mixture sets the last of exactly two "
                    f"memories; this layout has {k}"
                )
            values = (
                (mixture.value,) if isinstance(mixture, Constant) else (mixture.start, mixture.end)
            )
            if not all(0.0 <= v <= 1.0 for v in values):
                raise ValueError(f"mixture probabilities must lie in [0, 1], got {mixture!r}")
        else:
            try:
                p = tuple(float(v) for v in mixture)
            except (TypeError, ValueError) as error:
                raise ValueError(
                    f"mixture must be Constant, Linear or K numbers, got {mixture!r}"
                ) from error
            if len(p) != k or any(v < 0 for v in p) or abs(sum(p) - 1.0) > 1e-6:
                raise ValueError(f"mixture must be {k} probabilities >= 0 summing to 1, got {p}")
            object.__setattr__(self, "mixture", p)
        if self.writer is not None and not isinstance(self.writer, Hypothetical):
            raise ValueError(f"writer must be a Hypothetical or None, got {self.writer!r}")

    def to_dict(self) -> dict[str, Any]:
        """JSON-able (policies must be registered). The writer is saved as its α and boxes:
        its simulator is code, supplied again to :meth:`from_dict`."""
        mixture: Any = self.mixture
        if isinstance(mixture, Constant):
            mixture = {"constant": mixture.value}
        elif isinstance(mixture, Linear):
            mixture = {"linear": dataclasses.asdict(mixture)}
        elif mixture is not None:
            mixture = list(mixture)
        writer = None
        if self.writer is not None:
            writer = {
                "alpha": self.writer.alpha,
                "state_box": [list(self.writer.state_box.low), list(self.writer.state_box.high)],
                "action_box": [
                    list(self.writer.action_box.low),
                    list(self.writer.action_box.high),
                ],
            }
            if self.writer.synthetic != "S+A":  # the paper's kind is left implicit
                writer["synthetic"] = self.writer.synthetic
        return {
            "memories": [m.to_dict() for m in self.memories],
            "mixture": mixture,
            "writer": writer,
            "observers": [m.to_dict() for m in self.observers],
        }

    @classmethod
    def from_dict(cls, data: Any, simulate: Simulator | None = None) -> MemoryLayout:
        """Inverse of :meth:`to_dict`; ``simulate`` is the writer's simulator (needed if the
        layout has a writer). ValueError on unknown policies or bad fields."""
        known = {"memories", "mixture", "writer", "observers"}
        if not isinstance(data, dict) or set(data) - known or "memories" not in data:
            raise ValueError(f"a MemoryLayout is a dict of {sorted(known)}; got {data!r}")
        try:
            mixture = data.get("mixture")
            if isinstance(mixture, dict) and set(mixture) == {"constant"}:
                mixture = Constant(mixture["constant"])
            elif isinstance(mixture, dict) and set(mixture) == {"linear"}:
                mixture = Linear(**mixture["linear"])
            elif isinstance(mixture, list):
                mixture = tuple(mixture)
            elif mixture is not None:
                raise ValueError(f"unknown mixture {mixture!r}")
            writer = data.get("writer")
            if writer is not None:
                if simulate is None:
                    raise ValueError("this layout has a writer: pass its simulate function")
                writer = Hypothetical(
                    alpha=writer["alpha"],
                    state_box=Box.of(*writer["state_box"], "writer state_box"),
                    action_box=Box.of(*writer["action_box"], "writer action_box"),
                    simulate=simulate,
                    synthetic=writer.get("synthetic", "S+A"),
                )
            return cls(
                memories=tuple(MemorySpec.from_dict(m) for m in data["memories"]),
                mixture=mixture,
                writer=writer,
                observers=tuple(MemorySpec.from_dict(m) for m in data.get("observers", ())),
            )
        except (KeyError, TypeError) as error:
            raise ValueError(f"bad MemoryLayout fields: {error}") from error

    @property
    def uses_td_errors(self) -> bool:
        """Whether any learned-from memory reads |TD errors| (so updates must report them)."""
        return any(m.uses_td_errors for m in self.memories)

    @property
    def counts_replays(self) -> bool:
        """Whether any learned-from memory's sampler reads replay counts."""
        return any(m.counts_replays for m in self.memories)

    @property
    def plans_episodes(self) -> bool:
        """Whether any learned-from memory's sampler plans an episode's batches at once."""
        return any(m.plans_episodes for m in self.memories)

    def knobs(self) -> Knobs:
        """The traced values of this layout (unused ones are 0)."""
        alpha = 0.0 if self.writer is None else self.writer.alpha
        beta = final = 0.0
        if isinstance(self.mixture, Constant):
            beta = final = self.mixture.value
        elif isinstance(self.mixture, Linear):
            beta, final = self.mixture.start, self.mixture.end
        return Knobs(*(jnp.asarray(v, F32) for v in (alpha, beta, final)))

    def structural(self) -> MemoryLayout:
        """This layout with its traced values (see :meth:`knobs`) set to 0: the part a compiled
        program is specialized on."""
        mixture = self.mixture
        if isinstance(mixture, Constant):
            mixture = Constant(0.0)
        elif isinstance(mixture, Linear):
            mixture = dataclasses.replace(mixture, start=0.0, end=0.0)
        writer = None if self.writer is None else dataclasses.replace(self.writer, alpha=0.0)
        return dataclasses.replace(self, mixture=mixture, writer=writer)

    def probabilities(self, step: Array, knobs: Knobs) -> Array:
        """P(each memory) at ``step`` (e.g. the episode) with the traced ``knobs``: shape (K,)."""
        mixture = self.mixture
        if mixture is None:
            return jnp.ones((1,), F32)
        if isinstance(mixture, Constant):
            beta = knobs.beta
        elif isinstance(mixture, Linear):
            ramp = Linear(0.0, 1.0, mixture.steps, mixture.begin)(step)
            beta = knobs.beta + ramp * (knobs.beta_final - knobs.beta)
        else:
            return jnp.asarray(mixture, F32)
        return jnp.stack([1.0 - beta, beta]).astype(F32)
