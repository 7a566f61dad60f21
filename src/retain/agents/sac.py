"""SAC (Haarnoja et al. 2018, with the learned temperature of "SAC: algorithms and
applications") as pure JAX functions over plain pytrees.

The actor is a tanh-Gaussian: u ~ N(μ(s), σ(s)²), a = tanh(u), with log σ clipped to
[-20, 2] as in SB3. Twin critics and their targets; the temperature α = exp(log α) is learned
towards the target entropy -A. :class:`SACConfig` holds the networks, optimizers, γ, τ,
batches, update ratio and warm-up (:class:`~retain.agents.learner.LearnerConfig`) and what SAC
adds, with SB3's defaults. One update (:func:`update`) follows SB3's ``SAC.train``: with
a ~ π(s), a' ~ π(s') sampled and α the temperature before this step,

    temperature: log α steps on -mean(log α (log π(a|s) + target entropy)) (unless fixed)
    critics:     y = r + γ (1 - terminated) (min_i Qᵢ⁻(s', a') - α log π(a'|s'))
                 both step on ½ Σᵢ mean(w (y - Qᵢ(s, a))²)
    actor:       steps on mean(α log π(a|s) - min_i Qᵢ(s, a)), the critics just updated
    targets:     Qᵢ⁻ track by τ

**Decaying exploration** (the paper's premise) means for SAC that its *behaviour* narrows:
an exploring action is tanh(μ + ε_k σ ξ), so ε_k = 1 is SAC's own sampling and ε_k = 0 its mean
action (what the evaluation runs). The learning rule is unchanged: its targets and its actor
loss sample at full width, so the critic still values the maximum-entropy policy.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any, ClassVar, NamedTuple

import jax
import jax.numpy as jnp
import optax

from retain._checks import require_number, require_positive
from retain.agents import ddpg
from retain.agents.ddpg import InitBounds, Params
from retain.agents.learner import SB3LearnerConfig
from retain.agents.protocol import Transitions

Array = jax.Array
F32 = jnp.float32

#: SB3's bounds on the actor's log standard deviation.
LOG_STD_MIN, LOG_STD_MAX = -20.0, 2.0

__all__ = [
    "LOG_STD_MAX",
    "LOG_STD_MIN",
    "SAC",
    "SACConfig",
    "SACState",
    "gaussian",
    "init",
    "log_prob",
    "sample",
    "td_errors",
    "update",
]


@dataclasses.dataclass(frozen=True)
class SACConfig(SB3LearnerConfig):
    """SAC's settings. Defaults: Stable-Baselines3 2.x's ``SAC``: [256, 256] networks with the
    action at the critic's input, Adam 3e-4, γ 0.99, τ 0.005, batch 256, one gradient step per
    environment step after 100 warm-up steps, the learned temperature, Torch's fan-in init."""

    actor_hidden: tuple[int, ...] = (256, 256)
    critic_hidden: tuple[int, ...] = (256, 256)
    actor_lr: float = 3e-4
    critic_lr: float = 3e-4
    init_temperature: float = 1.0
    """The temperature α at the start (SB3's ent_coef="auto" starts at 1)."""
    learn_temperature: bool = True
    """True: α is learned towards the target entropy (SB3's ent_coef="auto"); False: α stays
    `init_temperature` throughout (SB3's ent_coef given as a number)."""
    temperature_lr: float = 3e-4
    """Adam learning rate of log α (SB3's default learning rate); read only when it is learned."""
    target_entropy: float | None = None
    """The entropy the temperature steers towards; None: -A (the action dimension)."""

    def __post_init__(self) -> None:
        super().__post_init__()
        require_positive("sac init_temperature", self.init_temperature)
        require_positive("sac temperature_lr", self.temperature_lr)
        if not isinstance(self.learn_temperature, bool):
            raise ValueError(
                f"sac learn_temperature must be True or False, got {self.learn_temperature!r}"
            )
        if self.target_entropy is not None:
            require_number("sac target_entropy", self.target_entropy)


class SACState(NamedTuple):
    """Actor, two critics and their targets, log α, optimizer states, and the sampling key."""

    actor: Params
    critics: tuple[Params, Params]
    critic_targets: tuple[Params, Params]
    log_temperature: Array  # float32 ()
    actor_opt: Any
    critic_opt: Any
    temperature_opt: Any
    key: Array


def init(
    key: Array,
    config: SACConfig,
    state_dim: int,
    action_dim: int,
    bounds: InitBounds,
) -> SACState:
    """Fresh networks (critic targets equal to them), log α = log ``init_temperature``,
    optimizer states. The actor has DDPG's hidden layers and 2A outputs (μ, log σ)."""
    k_actor, k_q1, k_q2, k_sample = jax.random.split(key, 4)
    actor = ddpg.init_actor(k_actor, config, state_dim, 2 * action_dim, bounds.actor)
    critics = tuple(
        ddpg.init_critic(k, config, state_dim, action_dim, bounds.critic) for k in (k_q1, k_q2)
    )
    log_temperature = jnp.asarray(math.log(config.init_temperature), F32)
    actor_opt, critic_opt = ddpg.optimizers(config)
    return SACState(
        actor=actor,
        critics=critics,
        critic_targets=critics,
        log_temperature=log_temperature,
        actor_opt=actor_opt.init(actor),
        critic_opt=critic_opt.init(critics),
        temperature_opt=optax.adam(config.temperature_lr).init(log_temperature),
        key=k_sample,
    )


def gaussian(actor: Params, obs: Array) -> tuple[Array, Array]:
    """(μ, log σ) of the pre-tanh Gaussian, each (..., A), log σ clipped to [-20, 2]."""
    out = ddpg.actor_preactivation(actor, obs)
    mean, log_std = jnp.split(out, 2, axis=-1)
    return mean, jnp.clip(log_std, LOG_STD_MIN, LOG_STD_MAX)


def log_prob(mean: Array, log_std: Array, pre_tanh: Array) -> Array:
    """log π(tanh(u)) of the tanh-Gaussian at u = ``pre_tanh``: the Gaussian's log density
    minus Σ log(1 - tanh(u)²), the latter as 2 (log 2 - u - softplus(-2u)) (exact, and finite
    where tanh(u) rounds to ±1). (..., A) -> (...)."""
    z = (pre_tanh - mean) / jnp.exp(log_std)
    gauss = -0.5 * z**2 - log_std - 0.5 * math.log(2 * math.pi)
    squash = 2.0 * (math.log(2.0) - pre_tanh - jax.nn.softplus(-2.0 * pre_tanh))
    return jnp.sum(gauss - squash, axis=-1)


def sample(
    actor: Params, obs: Array, key: Array, scale: Array | float = 1.0
) -> tuple[Array, Array]:
    """An action tanh(μ + ``scale`` σ ξ) and its log π under the full-width policy (``scale``
    1: SAC's own sampling). (..., S) -> ((..., A), (...))."""
    mean, log_std = gaussian(actor, obs)
    u = mean + scale * jnp.exp(log_std) * jax.random.normal(key, mean.shape, F32)
    return jnp.tanh(u), log_prob(mean, log_std, u)


def _target(
    state: SACState, config: SACConfig, batch: Transitions, key: Array, temperature: Array
) -> Array:
    """y = r + γ (1 - terminated) (min_i Qᵢ⁻(s', a') - α log π(a'|s')), a' ~ π(s'), (B,)."""
    next_action, next_log_prob = sample(state.actor, batch.next_state, key)
    q1, q2 = (ddpg.critic_apply(c, batch.next_state, next_action) for c in state.critic_targets)
    soft = jnp.minimum(q1, q2) - temperature * next_log_prob
    bootstrap = config.gamma * (1.0 - batch.terminated.astype(F32)) * soft
    return jax.lax.stop_gradient(batch.reward.astype(F32) + bootstrap)


def td_errors(state: SACState, config: SACConfig, batch: Transitions) -> Array:
    """Signed TD errors of critic 1 against the soft target, with a' drawn from a key derived
    from the state's (so a function of the state alone), (B,)."""
    key = jax.random.fold_in(state.key, 1)
    y = _target(state, config, batch, key, jnp.exp(state.log_temperature))
    return y - ddpg.critic_apply(state.critics[0], batch.state, batch.action)


def update(
    state: SACState, config: SACConfig, batch: Transitions, weights: Array
) -> tuple[SACState, Array, dict[str, Array]]:
    """One SAC step on a normalized batch (see the module docstring). Returns (state,
    max_i |y - Qᵢ(s, a)| (B,), {critic_loss, actor_loss, temperature})."""
    actor_optimizer, critic_optimizer = ddpg.optimizers(config)
    temperature_optimizer = optax.adam(config.temperature_lr)
    weights = weights.astype(F32)
    key, k_pi, k_next = jax.random.split(state.key, 3)
    action_dim = batch.action.shape[-1]
    entropy = -float(action_dim) if config.target_entropy is None else config.target_entropy
    temperature = jnp.exp(state.log_temperature)  # this step's α, before its own update

    def policy_sample(actor: Params) -> tuple[Array, Array]:
        return sample(actor, batch.state, k_pi)

    _, log_pi = policy_sample(state.actor)

    def temperature_loss(log_temperature: Array) -> Array:
        return -jnp.mean(log_temperature * jax.lax.stop_gradient(log_pi + entropy))

    log_temperature, temperature_opt = state.log_temperature, state.temperature_opt
    if config.learn_temperature:
        grad = jax.grad(temperature_loss)(state.log_temperature)
        steps, temperature_opt = temperature_optimizer.update(grad, state.temperature_opt)
        log_temperature = optax.apply_updates(state.log_temperature, steps)

    y = _target(state, config, batch, k_next, temperature)

    def critic_loss(critics: tuple[Params, Params]) -> tuple[Array, Array]:
        errors = jnp.stack([y - ddpg.critic_apply(c, batch.state, batch.action) for c in critics])
        return 0.5 * jnp.sum(jnp.mean(weights * errors**2, axis=-1)), errors

    (loss, errors), grads = jax.value_and_grad(critic_loss, has_aux=True)(state.critics)
    steps, critic_opt = critic_optimizer.update(grads, state.critic_opt, state.critics)
    critics = optax.apply_updates(state.critics, steps)

    def actor_loss(actor: Params) -> Array:
        action, log_prob_ = policy_sample(actor)
        q1, q2 = (ddpg.critic_apply(c, batch.state, action) for c in critics)
        return jnp.mean(temperature * log_prob_ - jnp.minimum(q1, q2))

    objective, grads = jax.value_and_grad(actor_loss)(state.actor)
    steps, actor_opt = actor_optimizer.update(grads, state.actor_opt, state.actor)
    actor = optax.apply_updates(state.actor, steps)
    critic_targets = ddpg.soft_update(config.tau, critics, state.critic_targets)
    new = SACState(
        actor=actor,
        critics=critics,
        critic_targets=critic_targets,
        log_temperature=log_temperature,
        actor_opt=actor_opt,
        critic_opt=critic_opt,
        temperature_opt=temperature_opt,
        key=key,
    )
    metrics = {"critic_loss": loss, "actor_loss": objective, "temperature": temperature}
    return new, jnp.max(jnp.abs(errors), axis=0), metrics


@dataclasses.dataclass(frozen=True)
class SAC:
    """SAC as an :class:`~retain.agents.protocol.Agent`: stochastic, it samples its own
    exploring actions, at the engine's scale ε_k (see the module docstring)."""

    config: SACConfig = dataclasses.field(default_factory=SACConfig)

    name: ClassVar[str] = "sac"
    deterministic: ClassVar[bool] = False

    def init(self, key: Array, state_dim: int, action_dim: int, inputs: InitBounds) -> SACState:
        """:func:`init`."""
        return init(key, self.config, state_dim, action_dim, inputs)

    def init_inputs(self, state_dim: int, action_dim: int) -> InitBounds:
        """DDPG's layer bounds for an actor of 2A outputs and the critics."""
        return ddpg.init_bounds(self.config, state_dim, action_dim)

    def acting(self, state: SACState) -> Params:
        """The actor's parameters."""
        return state.actor

    def policy(self, params: Params, obs: Array) -> Array:
        """The mean action tanh(μ(s)). (..., S) -> (..., A)."""
        return jnp.tanh(gaussian(params, obs)[0])

    def explore(self, params: Params, obs: Array, key: Array, scale: Array) -> Array:
        """tanh(μ + ``scale`` σ ξ). (S,) -> (A,)."""
        return sample(params, obs, key, scale)[0]

    def update(
        self, state: SACState, batch: Transitions, weights: Array, index: Array
    ) -> tuple[SACState, Array, dict[str, Array]]:
        """:func:`update` (every update the same: ``index`` unread)."""
        return update(state, self.config, batch, weights)

    def td_errors(self, state: SACState, batch: Transitions) -> Array:
        """:func:`td_errors`, (B,)."""
        return td_errors(state, self.config, batch)

    def preactivation(self, params: Params, obs: Array) -> None:
        """None: a squashed Gaussian's mean saturating is not DDPG's dead gradient (its
        log-density term pulls it back), so the diagnostic is not reported."""
        return None
