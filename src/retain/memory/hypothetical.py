"""Hypothetical experiences (paper Sec. IV-A): replace real experiences by synthetic ones.

With probability α each incoming experience is replaced, before it is written, by a synthetic
one whose next state and reward come from a simulator. Which parts are drawn uniformly
(``synthetic``, after the authors' 2018 study): "S+A" (the paper's) the state and the action
from their boxes; "A" the action only, the state being the visited one; "S" the state only, the
action being the current policy's at that state (the engine passes its actor). α = 0 leaves the
stream untouched (plain FIFO in the paper).
The simulator is any pure function ``simulate(state, action) -> (next_state, reward)``; for the
magnetic manipulator pass ``functools.partial(retain.envs.magman.transition, params)``.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from typing import Literal

import jax
import jax.numpy as jnp

from retain._checks import require_number
from retain.box import Box
from retain.memory.storage import Experience, as_experience

Array = jax.Array
Simulator = Callable[[Array, Array], tuple[Array, Array]]
SyntheticKind = Literal["S+A", "S", "A"]
SYNTHETIC_KINDS: tuple[str, ...] = SyntheticKind.__args__


@dataclasses.dataclass(frozen=True)
class Hypothetical:
    """A writer that swaps experiences for synthetic ones with probability ``alpha``.

    Args:
        alpha: replacement probability in [0, 1].
        state_box: the :class:`~retain.box.Box` states are drawn from, S dimensions.
        action_box: the :class:`~retain.box.Box` actions are drawn from, A dimensions.
        simulate: pure ``(state (..., S), action (..., A)) -> (next_state (..., S), reward (...))``.
        synthetic: what is drawn uniformly: "S+A" (default, the paper's), "S" (the action is
            the policy's) or "A" (the state is the visited one).
    """

    alpha: float
    state_box: Box
    action_box: Box
    simulate: Simulator
    synthetic: SyntheticKind = "S+A"

    def __post_init__(self) -> None:
        require_number("Hypothetical alpha", self.alpha, 0.0, 1.0)
        for name in ("state_box", "action_box"):
            if not isinstance(getattr(self, name), Box):
                raise ValueError(
                    f"Hypothetical {name} must be a retain.box.Box, got {getattr(self, name)!r}"
                )
        if not callable(self.simulate):
            raise ValueError("Hypothetical simulate must be a callable (state, action) -> ...")
        if self.synthetic not in SYNTHETIC_KINDS:
            raise ValueError(
                f"Hypothetical synthetic must be one of {SYNTHETIC_KINDS}, got {self.synthetic!r}"
            )

    def __call__(
        self,
        key: Array,
        item: Experience,
        alpha: Array | None = None,
        policy: Callable[[Array], Array] | None = None,
    ) -> tuple[Experience, Array]:
        """(item with some experiences replaced, replaced mask of shape item.reward.shape).

        ``alpha`` (a traced scalar) overrides ``self.alpha``, so one compiled program serves
        several replacement probabilities. ``policy`` (state (..., S) -> physical action
        (..., A)) is the current policy, needed by ``synthetic="S"``.
        """
        item = as_experience(*item)
        batch = item.reward.shape
        k_replace, k_state, k_action = jax.random.split(key, 3)
        alpha = self.alpha if alpha is None else alpha
        replaced = jax.random.uniform(k_replace, batch, jnp.float32) < alpha
        state = self.state_box.uniform(k_state, batch)
        action = self.action_box.uniform(k_action, batch)
        if self.synthetic == "A":
            state = item.state
        elif self.synthetic == "S":
            if policy is None:
                raise ValueError('Hypothetical(synthetic="S") needs the policy (policy=...)')
            action = jnp.asarray(policy(state), action.dtype)
        next_state, reward = self.simulate(state, action)
        synthetic = as_experience(state, action, reward, next_state, False)

        def choose(real: Array, fake: Array) -> Array:
            mask = replaced.reshape(batch + (1,) * (real.ndim - len(batch)))
            return jnp.where(mask, fake, real)

        return jax.tree_util.tree_map(choose, item, synthetic), replaced
