"""TD3 (Fujimoto, van Hoof, Meger 2018): DDPG with twin critics, target policy smoothing and
a delayed actor, as pure JAX functions over plain pytrees.

:class:`TD3Config` holds its networks, optimizers, γ, τ, batches, update ratio and warm-up
(:class:`~retain.agents.learner.LearnerConfig`) and what TD3 adds, with SB3's defaults (the
TD3 paper's). One update (:func:`update`), following SB3's ``TD3.train``:

    ã' = clip(π⁻(s') + clip(N(0, σ̃²), -c, c), -1, 1)
    y  = r + γ (1 - terminated) min(Q₁⁻(s', ã'), Q₂⁻(s', ã'))
    both critics step on Σᵢ mean(w (y - Qᵢ(s, a))²)
    if (i + 1) mod d = 0: the actor steps along ∇ mean Q₁(s, π(s)), then every target tracks by τ

where i is the update's index among the trial's learning updates, 0 first after the warm-up
(the engine's ``index``; SB3's ``_n_updates`` is i + 1). The index is the same in every trial,
so the other updates skip the actor's step (``jax.lax.cond``) instead of computing it under
``vmap`` and throwing it away.

The |TD error| it reports (for prioritized sampling and TD-error retention) is the larger of the
two critics', as in LAP (Fujimoto et al. 2020). Actions are normalized: [-1, 1].
"""

from __future__ import annotations

import dataclasses
from typing import Any, ClassVar, NamedTuple

import jax
import jax.numpy as jnp
import optax

from retain._checks import require_int, require_number
from retain.agents import ddpg
from retain.agents.ddpg import InitBounds, Params
from retain.agents.learner import SB3LearnerConfig
from retain.agents.protocol import Transitions

Array = jax.Array
F32 = jnp.float32

__all__ = ["TD3", "TD3Config", "TD3State", "init", "target", "td_errors", "update"]


@dataclasses.dataclass(frozen=True)
class TD3Config(SB3LearnerConfig):
    """TD3's settings. Defaults: Stable-Baselines3 2.x's ``TD3`` (the TD3 paper's): [400, 300]
    networks with the action at the critic's input, Adam 1e-3, γ 0.99, τ 0.005, batch 256, one
    gradient step per environment step after 100 warm-up steps, Torch's fan-in init."""

    actor_hidden: tuple[int, ...] = (400, 300)
    critic_hidden: tuple[int, ...] = (400, 300)
    actor_lr: float = 1e-3
    critic_lr: float = 1e-3
    policy_delay: int = 2
    """The actor and the targets step once every this many critic steps (d)."""
    target_noise: float = 0.2
    """Standard deviation σ̃ of the target policy smoothing noise, normalized action units."""
    target_noise_clip: float = 0.5
    """The smoothing noise is clipped to ±c."""

    def __post_init__(self) -> None:
        super().__post_init__()
        require_int("td3 policy_delay", self.policy_delay, 1)
        require_number("td3 target_noise", self.target_noise, 0.0)
        require_number("td3 target_noise_clip", self.target_noise_clip, 0.0)


class TD3State(NamedTuple):
    """Networks (two critics), their targets, optimizer states, updates done, and the key of
    the smoothing noise."""

    actor: Params
    critics: tuple[Params, Params]
    actor_target: Params
    critic_targets: tuple[Params, Params]
    actor_opt: Any
    critic_opt: Any
    updates: Array  # int32 (), critic steps done
    key: Array


def init(
    key: Array, config: TD3Config, state_dim: int, action_dim: int, bounds: InitBounds
) -> TD3State:
    """Fresh networks (targets equal to them), optimizer states, a zero update count. The
    layers' ``bounds`` are :func:`~retain.agents.ddpg.init_bounds`."""
    k_actor, k_q1, k_q2, k_noise = jax.random.split(key, 4)
    actor = ddpg.init_actor(k_actor, config, state_dim, action_dim, bounds.actor)
    critics = tuple(
        ddpg.init_critic(k, config, state_dim, action_dim, bounds.critic) for k in (k_q1, k_q2)
    )
    actor_opt, critic_opt = ddpg.optimizers(config)
    return TD3State(
        actor=actor,
        critics=critics,
        actor_target=actor,
        critic_targets=critics,
        actor_opt=actor_opt.init(actor),
        critic_opt=critic_opt.init(critics),
        updates=jnp.asarray(0, jnp.int32),
        key=k_noise,
    )


def target(state: TD3State, config: TD3Config, batch: Transitions, next_action: Array) -> Array:
    """y = r + γ (1 - terminated) min_i Qᵢ⁻(s', ``next_action``), (B,)."""
    q1, q2 = (ddpg.critic_apply(c, batch.next_state, next_action) for c in state.critic_targets)
    bootstrap = config.gamma * (1.0 - batch.terminated.astype(F32)) * jnp.minimum(q1, q2)
    return jax.lax.stop_gradient(batch.reward.astype(F32) + bootstrap)


def td_errors(state: TD3State, config: TD3Config, batch: Transitions) -> Array:
    """Signed TD errors of critic 1 against the noise-free target y (ã' = π⁻(s')), (B,): what a
    passive memory's |TD| is refreshed with (no smoothing noise, so it is a function of the
    networks alone)."""
    y = target(state, config, batch, ddpg.actor_apply(state.actor_target, batch.next_state))
    return y - ddpg.critic_apply(state.critics[0], batch.state, batch.action)


def update(
    state: TD3State, config: TD3Config, batch: Transitions, weights: Array, index: Array | int
) -> tuple[TD3State, Array, dict[str, Array]]:
    """One TD3 step on a normalized batch, the trial's ``index``-th (int32 ()) learning update
    (see the module docstring). Returns (state, max_i |y - Qᵢ(s, a)| (B,), {critic_loss,
    actor_objective}); actor_objective is NaN on the updates that skip the actor."""
    actor_optimizer, critic_optimizer = ddpg.optimizers(config)
    weights = weights.astype(F32)
    key, k_smooth = jax.random.split(state.key)

    noise = config.target_noise * jax.random.normal(k_smooth, batch.action.shape, F32)
    noise = jnp.clip(noise, -config.target_noise_clip, config.target_noise_clip)
    next_action = jnp.clip(ddpg.actor_apply(state.actor_target, batch.next_state) + noise, -1, 1)
    y = target(state, config, batch, next_action)

    def critic_loss(critics: tuple[Params, Params]) -> tuple[Array, Array]:
        errors = jnp.stack([y - ddpg.critic_apply(c, batch.state, batch.action) for c in critics])
        return jnp.sum(jnp.mean(weights * errors**2, axis=-1)), errors

    (loss, errors), grads = jax.value_and_grad(critic_loss, has_aux=True)(state.critics)
    steps, critic_opt = critic_optimizer.update(grads, state.critic_opt, state.critics)
    critics = optax.apply_updates(state.critics, steps)

    def actor_step(_: None) -> tuple:
        def actor_objective(actor: Params) -> Array:
            return jnp.mean(
                ddpg.critic_apply(critics[0], batch.state, ddpg.actor_apply(actor, batch.state))
            )

        objective, grads = jax.value_and_grad(actor_objective)(state.actor)
        grads = jax.tree_util.tree_map(jnp.negative, grads)  # ascend Q₁
        steps, actor_opt = actor_optimizer.update(grads, state.actor_opt, state.actor)
        actor = optax.apply_updates(state.actor, steps)
        actor_target = ddpg.soft_update(config.tau, actor, state.actor_target)
        critic_targets = ddpg.soft_update(config.tau, critics, state.critic_targets)
        return actor, actor_opt, actor_target, critic_targets, objective.astype(F32)

    def no_actor_step(_: None) -> tuple:
        held = (state.actor, state.actor_opt, state.actor_target, state.critic_targets)
        return (*held, jnp.asarray(jnp.nan, F32))

    if config.policy_delay == 1:
        delayed = actor_step(None)
    else:  # index is not batched over trials, so the cond stays a branch under vmap
        due = (jnp.asarray(index, jnp.int32) + 1) % config.policy_delay == 0
        delayed = jax.lax.cond(due, actor_step, no_actor_step, None)
    actor, actor_opt, actor_target, critic_targets, objective = delayed
    new = TD3State(
        actor=actor,
        critics=critics,
        actor_target=actor_target,
        critic_targets=critic_targets,
        actor_opt=actor_opt,
        critic_opt=critic_opt,
        updates=state.updates + 1,
        key=key,
    )
    metrics = {"critic_loss": loss, "actor_objective": objective}
    return new, jnp.max(jnp.abs(errors), axis=0), metrics


@dataclasses.dataclass(frozen=True)
class TD3:
    """TD3 as an :class:`~retain.agents.protocol.Agent`: deterministic, so the engine's
    exploration noise (e.g. ``process="gaussian"``) drives it."""

    config: TD3Config = dataclasses.field(default_factory=TD3Config)

    name: ClassVar[str] = "td3"
    deterministic: ClassVar[bool] = True

    def init(self, key: Array, state_dim: int, action_dim: int, inputs: InitBounds) -> TD3State:
        """:func:`init`."""
        return init(key, self.config, state_dim, action_dim, inputs)

    def init_inputs(self, state_dim: int, action_dim: int) -> InitBounds:
        """DDPG's layer bounds (:func:`~retain.agents.ddpg.init_bounds`)."""
        return ddpg.init_bounds(self.config, state_dim, action_dim)

    def acting(self, state: TD3State) -> Params:
        """The actor's parameters."""
        return state.actor

    def policy(self, params: Params, obs: Array) -> Array:
        """π(s) in [-1, 1]. (..., S) -> (..., A)."""
        return ddpg.actor_apply(params, obs)

    def explore(self, params: Params, obs: Array, key: Array, scale: Array, step: Array) -> Array:
        """The policy's action: the engine adds the exploration noise. (S,) -> (A,)."""
        return ddpg.actor_apply(params, obs)

    def update(
        self, state: TD3State, batch: Transitions, weights: Array, index: Array
    ) -> tuple[TD3State, Array, dict[str, Array]]:
        """:func:`update`."""
        return update(state, self.config, batch, weights, index)

    def td_errors(self, state: TD3State, batch: Transitions) -> Array:
        """:func:`td_errors`, (B,)."""
        return td_errors(state, self.config, batch)

    def preactivation(self, params: Params, obs: Array) -> Array:
        """The actor's output before tanh. (..., S) -> (..., A)."""
        return ddpg.actor_preactivation(params, obs)
