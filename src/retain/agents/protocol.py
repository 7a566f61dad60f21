"""What the training engine needs of an agent, and nothing more.

An agent is a frozen, hashable dataclass (a static argument of ``jax.jit``) whose methods are
pure JAX functions over its state, a pytree of arrays. It sees only normalized coordinates:
observations and actions in [-1, 1] (the engine maps the task's boxes), actions ending in
tanh. Exploration noise is the engine's (:mod:`retain.engine.exploration`): a deterministic
agent (``deterministic = True``: DDPG, TD3) is given clip(policy + ε_k n_t, -1, 1); a
stochastic one (SAC) samples its own exploring actions, with ε_k as their scale.

Randomness an update needs (TD3's target smoothing, SAC's sampled actions) comes from a key
the agent keeps in its state, so that ``update`` is a function of (state, batch, weights,
index) alone and DDPG draws nothing.

The built-in agents are :class:`~retain.agents.ddpg.DDPG`, :class:`~retain.agents.td3.TD3`
and :class:`~retain.agents.sac.SAC`; :func:`~retain.agents.registry.register_agent` makes a
user's agent a name of ``retain train --agent``.
"""

from __future__ import annotations

from typing import Any, ClassVar, NamedTuple, Protocol, runtime_checkable

import jax

Array = jax.Array

__all__ = ["Agent", "Transitions"]


class Transitions(NamedTuple):
    """A batch of experiences as the networks see them. Shapes: state (B, S), action (B, A),
    reward (B,), next_state (B, S), terminated (B,) (bool or 0/1: a terminated experience does
    not bootstrap; a truncated one does)."""

    state: Array
    action: Array
    reward: Array
    next_state: Array
    terminated: Array


@runtime_checkable
class Agent(Protocol):
    """An off-policy actor-critic as the engine drives it. S = state dim, A = action dim."""

    name: ClassVar[str]
    """The agent's name (``retain train --agent``), e.g. "ddpg"."""
    deterministic: ClassVar[bool]
    """True: :meth:`policy` is the behaviour, and the engine adds its exploration noise.
    False: :meth:`explore` samples the exploring actions."""

    def init(self, key: Array, state_dim: int, action_dim: int, inputs: Any) -> Any:
        """A fresh agent state (networks, targets, optimizer states, any key it keeps).
        ``inputs`` are :meth:`init_inputs`, maybe as a compiled program's arguments."""
        ...

    def init_inputs(self, state_dim: int, action_dim: int) -> Any:
        """Values :meth:`init` reads that a compiled init may take as inputs (a pytree of
        floats), so that agents differing only in them share one program; () if none."""
        ...

    def acting(self, state: Any) -> Any:
        """The part of the agent state that :meth:`policy` and :meth:`explore` read (the
        actor's parameters): all the rollout and the evaluation are given."""
        ...

    def policy(self, params: Any, obs: Array) -> Array:
        """The noise-free action in [-1, 1], (..., S) -> (..., A)."""
        ...

    def explore(self, params: Any, obs: Array, key: Array, scale: Array, step: Array) -> Array:
        """An exploring action in [-1, 1] at exploration scale ``scale`` (ε_k; 0 gives
        :meth:`policy`), (S,) -> (A,), at ``step`` (int32 (): the step's index within the
        episode, for noise that changes every few steps). Deterministic agents return
        :meth:`policy`."""
        ...

    def update(
        self, state: Any, batch: Transitions, weights: Array, index: Array
    ) -> tuple[Any, Array, dict[str, Array]]:
        """One learning step on ``batch`` with importance ``weights`` (B,): (new state,
        |TD errors| (B,) for samplers and retention that read them, scalar diagnostics).

        ``index`` (int32, ()) is this update's place among the trial's learning updates: 0 is
        the first after the warm-up, and it counts on across episodes (the warm-up's updates,
        which the engine computes in one program and discards, have negative ones). It is the
        same in every trial of a compiled program (not batched under ``vmap``), so a schedule
        keyed on it (TD3's delayed actor) can skip work with ``jax.lax.cond``, where a
        condition on the agent's own state would compute both branches and select."""
        ...

    def td_errors(self, state: Any, batch: Transitions) -> Array:
        """Signed TD errors of ``batch`` under the current networks, (B,)."""
        ...

    def preactivation(self, params: Any, obs: Array) -> Array | None:
        """The actor's output before tanh, (..., S) -> (..., A), for the saturation
        diagnostic; None where saturation means nothing for the agent."""
        ...
