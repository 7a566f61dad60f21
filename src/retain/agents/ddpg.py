"""DDPG (Lillicrap et al.; paper Sec. II-A) as pure JAX functions over plain pytrees.

Every constant and its source: docs/protocol.md, "The learner".

Networks work on normalized inputs: states and actions in [-1, 1]. The actor ends in tanh, so
its output is a normalized action; the environment's action is its affine image.

    actor:  s -> 50 ReLU -> 50 ReLU -> A tanh
    critic: s -> 50 ReLU, concat a -> 50 ReLU -> 20 ReLU -> 1

One update (:func:`update`) is a critic step on the squared TD error (eq. 2), an actor step along
∇_a Q(s, a)|_{a=π(s)} ∇_ζ π(s) (eq. 5), and a soft target update ξ⁻ ← τ ξ + (1 - τ) ξ⁻ (eq. 3-4).
All arrays are float32, also when the caller runs in JAX's x64 mode.
"""

from __future__ import annotations

import dataclasses
import itertools
import math
from typing import Any, ClassVar, NamedTuple

import jax
import jax.numpy as jnp
import optax

from retain.agents.learner import LearnerConfig
from retain.agents.protocol import Transitions

Array = jax.Array
Params = list[tuple[Array, Array]]  # [(weights (in, out), bias (out,)), ...]
F32 = jnp.float32

__all__ = [
    "DDPG",
    "AgentState",
    "DDPGConfig",
    "UpdateInfo",
    "actor_apply",
    "actor_preactivation",
    "critic_apply",
    "init",
    "init_actor",
    "init_critic",
    "optimizers",
    "soft_update",
    "td_errors",
    "update",
]


@dataclasses.dataclass(frozen=True)
class DDPGConfig(LearnerConfig):
    """DDPG's hyper-parameters: the 2016 paper's learner (the paper gives none; these follow the
    authors' code, see docs/protocol.md, "The learner"), :class:`LearnerConfig`'s defaults."""


class AgentState(NamedTuple):
    """Networks, their targets and their optimizer states."""

    actor: Params
    critic: Params
    actor_target: Params
    critic_target: Params
    actor_opt: Any
    critic_opt: Any


class UpdateInfo(NamedTuple):
    """Per-update diagnostics: critic loss (), actor objective (), |TD error| (B,)."""

    critic_loss: Array
    actor_objective: Array
    td_error: Array


class InitBounds(NamedTuple):
    """U(±bound) of each layer's weights and biases, input layer first: actor (L_a,), critic
    (L_c,). Python floats, or float32 arrays when the init is compiled with them as inputs
    (configs that differ only in ``last_layer_init`` then share one program; same bits)."""

    actor: tuple
    critic: tuple


def init_bounds(config: DDPGConfig, state_dim: int, action_dim: int) -> InitBounds:
    """Fan-in bounds 1/√n_in on every layer, U(±3e-3) on the output layers if
    ``config.last_layer_init == "small"``."""
    small = config.last_layer_init == "small"

    def bounds(fan_ins: tuple[int, ...]) -> tuple[float, ...]:
        fan_in = tuple(1.0 / math.sqrt(n) for n in fan_ins)
        return (*fan_in[:-1], 3e-3) if small else fan_in

    actor_in = (state_dim, *config.actor_hidden)
    if config.critic_state_hidden is None:  # the action joins at the input
        critic_in = (state_dim + action_dim, *config.critic_hidden)
    else:
        critic_in = (state_dim, config.critic_state_hidden + action_dim, *config.critic_hidden)
    return InitBounds(bounds(actor_in), bounds(critic_in))


def _dense(key: Array, n_in: int, n_out: int, bound: float | Array) -> tuple[Array, Array]:
    """Weights (n_in, n_out) and biases (n_out,) drawn from U(±bound)."""
    bound = jnp.asarray(bound, F32)
    k_w, k_b = jax.random.split(key)
    w = jax.random.uniform(k_w, (n_in, n_out), F32, -bound, bound)
    b = jax.random.uniform(k_b, (n_out,), F32, -bound, bound)
    return w, b


def init_actor(
    key: Array, config: DDPGConfig, state_dim: int, action_dim: int, bounds: tuple | None = None
) -> Params:
    """Actor parameters for states (S,) -> normalized actions (A,); ``bounds`` default to
    :func:`init_bounds`' actor bounds."""
    sizes = (state_dim, *config.actor_hidden, action_dim)
    bounds = init_bounds(config, state_dim, action_dim).actor if bounds is None else bounds
    keys = jax.random.split(key, len(sizes) - 1)
    return [
        _dense(k, n_in, n_out, bound)
        for k, n_in, n_out, bound in zip(keys, sizes[:-1], sizes[1:], bounds, strict=True)
    ]


def init_critic(
    key: Array, config: DDPGConfig, state_dim: int, action_dim: int, bounds: tuple | None = None
) -> Params:
    """Critic parameters for (state (S,), action (A,)) -> Q (); ``bounds`` default to
    :func:`init_bounds`' critic bounds."""
    bounds = init_bounds(config, state_dim, action_dim).critic if bounds is None else bounds
    if config.critic_state_hidden is None:  # (s, a) -> critic_hidden -> 1
        sizes = (state_dim + action_dim, *config.critic_hidden, 1)
        keys = jax.random.split(key, len(sizes) - 1)
        return [
            _dense(k, n_in, n_out, bound)
            for k, (n_in, n_out), bound in zip(keys, itertools.pairwise(sizes), bounds, strict=True)
        ]
    keys = jax.random.split(key, len(config.critic_hidden) + 2)
    layers = [_dense(keys[0], state_dim, config.critic_state_hidden, bounds[0])]
    sizes = (config.critic_state_hidden + action_dim, *config.critic_hidden, 1)
    for i, (n_in, n_out) in enumerate(itertools.pairwise(sizes)):
        layers.append(_dense(keys[i + 1], n_in, n_out, bounds[i + 1]))
    return layers


def actor_preactivation(params: Params, state: Array) -> Array:
    """The actor's output before tanh; |value| > 3 means saturated. Shape (..., S) -> (..., A)."""
    h = state.astype(F32)
    for w, b in params[:-1]:
        h = jax.nn.relu(h @ w + b)
    w, b = params[-1]
    return h @ w + b


def actor_apply(params: Params, state: Array) -> Array:
    """Normalized action in [-1, 1]. Shape (..., S) -> (..., A)."""
    return jnp.tanh(actor_preactivation(params, state))


def critic_apply(params: Params, state: Array, action: Array) -> Array:
    """Q(s, a). Shapes (..., S), (..., A) -> (...). The action joins where the parameters
    take it: at the input if the first layer's weights are (S + A, ·), else after the first
    layer (DDPG's critic, :attr:`LearnerConfig.critic_state_hidden`)."""
    w, b = params[0]
    state, action = state.astype(F32), action.astype(F32)
    if w.shape[0] == state.shape[-1] + action.shape[-1]:
        h = jax.nn.relu(jnp.concatenate([state, action], axis=-1) @ w + b)
    else:
        h = jax.nn.relu(state @ w + b)
        h = jnp.concatenate([h, action], axis=-1)
    for w, b in params[1:-1]:
        h = jax.nn.relu(h @ w + b)
    w, b = params[-1]
    return (h @ w + b)[..., 0]


def optimizers(config: DDPGConfig) -> tuple[optax.GradientTransformation, ...]:
    """(actor optimizer, critic optimizer): Adam with the configured learning rates."""
    return optax.adam(config.actor_lr), optax.adam(config.critic_lr)


def init(
    key: Array,
    config: DDPGConfig,
    state_dim: int,
    action_dim: int,
    bounds: InitBounds | None = None,
) -> AgentState:
    """Fresh networks (targets equal to them) and optimizer states; ``bounds`` default to
    :func:`init_bounds` (pass them as arrays to share one compiled init across
    ``last_layer_init`` values)."""
    bounds = init_bounds(config, state_dim, action_dim) if bounds is None else bounds
    k_actor, k_critic = jax.random.split(key)
    actor = init_actor(k_actor, config, state_dim, action_dim, bounds.actor)
    critic = init_critic(k_critic, config, state_dim, action_dim, bounds.critic)
    actor_opt, critic_opt = optimizers(config)
    return AgentState(
        actor=actor,
        critic=critic,
        actor_target=actor,
        critic_target=critic,
        actor_opt=actor_opt.init(actor),
        critic_opt=critic_opt.init(critic),
    )


def td_errors(
    agent: AgentState,
    config: DDPGConfig,
    state: Array,
    action: Array,
    reward: Array,
    next_state: Array,
    terminated: Array,
) -> Array:
    """TD errors r + γ Q⁻(s', π⁻(s')) - Q(s, a) of normalized experiences. Shapes (B, ...) -> (B,).

    A terminated experience does not bootstrap; a truncated one does (Magman only truncates).
    """
    next_q = critic_apply(
        agent.critic_target, next_state, actor_apply(agent.actor_target, next_state)
    )
    target = reward.astype(F32) + config.gamma * (1.0 - terminated.astype(F32)) * next_q
    return jax.lax.stop_gradient(target) - critic_apply(agent.critic, state, action)


def soft_update(tau: float, online: Any, target: Any) -> Any:
    """The target networks tracking the online ones: ξ⁻ ← τ ξ + (1 - τ) ξ⁻, leaf by leaf
    (eq. 3-4; TD3's and SAC's targets too)."""
    return jax.tree_util.tree_map(lambda o, t: tau * o + (1.0 - tau) * t, online, target)


def update(
    agent: AgentState,
    config: DDPGConfig,
    state: Array,
    action: Array,
    reward: Array,
    next_state: Array,
    terminated: Array,
    weights: Array,
) -> tuple[AgentState, UpdateInfo]:
    """One critic step, one actor step, one soft target update, on a normalized batch.

    Shapes: state (B, S), action (B, A), reward (B,), next_state (B, S), terminated (B,),
    weights (B,) importance weights (ones for uniform sampling).
    """
    actor_optimizer, critic_optimizer = optimizers(config)
    weights = weights.astype(F32)

    def critic_loss(critic: Params) -> tuple[Array, Array]:
        errors = td_errors(
            agent._replace(critic=critic), config, state, action, reward, next_state, terminated
        )
        return jnp.mean(weights * errors**2), errors

    (loss, errors), grads = jax.value_and_grad(critic_loss, has_aux=True)(agent.critic)
    updates, critic_opt = critic_optimizer.update(grads, agent.critic_opt, agent.critic)
    critic = optax.apply_updates(agent.critic, updates)

    def actor_objective(actor: Params) -> Array:
        return jnp.mean(critic_apply(critic, state, actor_apply(actor, state)))

    objective, grads = jax.value_and_grad(actor_objective)(agent.actor)
    grads = jax.tree_util.tree_map(jnp.negative, grads)  # ascend Q
    updates, actor_opt = actor_optimizer.update(grads, agent.actor_opt, agent.actor)
    actor = optax.apply_updates(agent.actor, updates)

    new = AgentState(
        actor=actor,
        critic=critic,
        actor_target=soft_update(config.tau, actor, agent.actor_target),
        critic_target=soft_update(config.tau, critic, agent.critic_target),
        actor_opt=actor_opt,
        critic_opt=critic_opt,
    )
    return new, UpdateInfo(loss, objective, jnp.abs(errors))


@dataclasses.dataclass(frozen=True)
class DDPG:
    """DDPG as an :class:`~retain.agents.protocol.Agent`: the functions of this module with
    ``config``. Its state is an :class:`AgentState`; it draws no randomness of its own."""

    config: DDPGConfig = dataclasses.field(default_factory=DDPGConfig)

    name: ClassVar[str] = "ddpg"
    deterministic: ClassVar[bool] = True

    def init(self, key: Array, state_dim: int, action_dim: int, inputs: InitBounds) -> AgentState:
        """:func:`init` with the layers' bounds ``inputs`` (:meth:`init_inputs`)."""
        return init(key, self.config, state_dim, action_dim, inputs)

    def init_inputs(self, state_dim: int, action_dim: int) -> InitBounds:
        """The layers' :func:`init_bounds`: the only value of ``last_layer_init`` the init reads."""
        return init_bounds(self.config, state_dim, action_dim)

    def acting(self, state: AgentState) -> Params:
        """The actor's parameters."""
        return state.actor

    def policy(self, params: Params, obs: Array) -> Array:
        """:func:`actor_apply`. (..., S) -> (..., A)."""
        return actor_apply(params, obs)

    def explore(self, params: Params, obs: Array, key: Array, scale: Array, step: Array) -> Array:
        """The policy's action: the engine adds the exploration noise. (S,) -> (A,)."""
        return actor_apply(params, obs)

    def update(
        self, state: AgentState, batch: Transitions, weights: Array, index: Array
    ) -> tuple[AgentState, Array, dict[str, Array]]:
        """:func:`update` (every update the same: ``index`` unread): (state, |TD errors| (B,),
        critic loss and actor objective)."""
        new, info = update(state, self.config, *batch, weights)
        metrics = {"critic_loss": info.critic_loss, "actor_objective": info.actor_objective}
        return new, info.td_error, metrics

    def td_errors(self, state: AgentState, batch: Transitions) -> Array:
        """:func:`td_errors`, (B,)."""
        return td_errors(state, self.config, *batch)

    def preactivation(self, params: Params, obs: Array) -> Array:
        """:func:`actor_preactivation`. (..., S) -> (..., A)."""
        return actor_preactivation(params, obs)
