"""Hypothetical experiences (paper Sec. IV-A): replace real experiences by uniform synthetic ones.

With probability α each incoming experience is replaced, before it is written, by one whose
state and action are drawn uniformly from the state and action boxes and whose next state and
reward come from a simulator. α = 0 leaves the stream untouched (plain FIFO in the paper).
The simulator is any pure function ``simulate(state, action) -> (next_state, reward)``; for the
magnetic manipulator pass ``functools.partial(retain.envs.magman.transition, params)``.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable

import jax
import jax.numpy as jnp

from retain._checks import require_number
from retain.box import Box
from retain.memory.storage import Experience, as_experience

Array = jax.Array
Simulator = Callable[[Array, Array], tuple[Array, Array]]


@dataclasses.dataclass(frozen=True)
class Hypothetical:
    """A writer that swaps experiences for uniform synthetic ones with probability ``alpha``.

    Args:
        alpha: replacement probability in [0, 1].
        state_box: the :class:`~retain.box.Box` states are drawn from, S dimensions.
        action_box: the :class:`~retain.box.Box` actions are drawn from, A dimensions.
        simulate: pure ``(state (..., S), action (..., A)) -> (next_state (..., S), reward (...))``.
    """

    alpha: float
    state_box: Box
    action_box: Box
    simulate: Simulator

    def __post_init__(self) -> None:
        require_number("Hypothetical alpha", self.alpha, 0.0, 1.0)
        for name in ("state_box", "action_box"):
            if not isinstance(getattr(self, name), Box):
                raise ValueError(
                    f"Hypothetical {name} must be a retain.box.Box, got {getattr(self, name)!r}"
                )
        if not callable(self.simulate):
            raise ValueError("Hypothetical simulate must be a callable (state, action) -> ...")

    def __call__(
        self, key: Array, item: Experience, alpha: Array | None = None
    ) -> tuple[Experience, Array]:
        """(item with some experiences replaced, replaced mask of shape item.reward.shape).

        ``alpha`` (a traced scalar) overrides ``self.alpha``, so one compiled program serves
        several replacement probabilities.
        """
        item = as_experience(*item)
        batch = item.reward.shape
        k_replace, k_state, k_action = jax.random.split(key, 3)
        alpha = self.alpha if alpha is None else alpha
        replaced = jax.random.uniform(k_replace, batch, jnp.float32) < alpha
        state = self.state_box.uniform(k_state, batch)
        action = self.action_box.uniform(k_action, batch)
        next_state, reward = self.simulate(state, action)
        synthetic = as_experience(state, action, reward, next_state, False)

        def choose(real: Array, fake: Array) -> Array:
            mask = replaced.reshape(batch + (1,) * (real.ndim - len(batch)))
            return jnp.where(mask, fake, real)

        return jax.tree_util.tree_map(choose, item, synthetic), replaced
