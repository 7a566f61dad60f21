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

**gSDE** (``use_sde``; Raffin et al. 2022, SB3's ``use_sde=True`` with ``full_std``): the
actor's last hidden layer z(s) sets the exploration (and learns through it, as SB3's SAC). A
learned matrix log σ (Z, A), starting at ``log_std_init``, gives u = μ(s) + z(s) W with
W ~ N(0, σ²) drawn once
for a whole engine episode or every ``sde_sample_freq`` steps of it (from a key renewed at
init and after each update: a stretch of steps explores along one smooth function of the
state), and once per update for the update's actions (one
matrix for the batch, its states and next states, as SB3 resets it per gradient step); the
policy's density is N(μ, z² σ² + 1e-6) per action dimension; μ is clipped to ±2 (SB3's
``clip_mean``).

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

from retain._checks import require_bool, require_int, require_number, require_positive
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
    "SDE_CLIP_MEAN",
    "SDE_EPSILON",
    "SACConfig",
    "SACState",
    "exploring_noise",
    "gaussian",
    "init",
    "log_prob",
    "noise_matrix",
    "sample",
    "sde_gaussian",
    "sde_log_prob",
    "sde_sample",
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
    use_sde: bool = False
    """Generalized state-dependent exploration (gSDE, SB3's use_sde): explore along the actor's
    last hidden features with a learned noise matrix, drawn once per episode (module
    docstring); False: SAC's own Gaussian of a state-dependent σ, drawn at every step."""
    log_std_init: float = -3.0
    """gSDE only: the start of every entry of the learned log σ matrix (SB3's default -3)."""
    sde_sample_freq: int | None = None
    """gSDE only: draw the exploring noise matrix anew every this many steps of an episode;
    None: once per episode (SB3's sde_sample_freq=-1, once per rollout: the engine's rollout is
    the episode; SB3's off-policy rollout is train_freq steps)."""

    def __post_init__(self) -> None:
        super().__post_init__()
        require_positive("sac init_temperature", self.init_temperature)
        require_positive("sac temperature_lr", self.temperature_lr)
        require_bool("sac learn_temperature", self.learn_temperature)
        if self.target_entropy is not None:
            require_number("sac target_entropy", self.target_entropy)
        require_bool("sac use_sde", self.use_sde)
        require_number("sac log_std_init", self.log_std_init)
        if not self.use_sde and self.log_std_init != -3.0:
            raise ValueError("sac log_std_init is read only with use_sde=True (gSDE)")
        if self.sde_sample_freq is not None:
            require_int("sac sde_sample_freq", self.sde_sample_freq, 1)
            if not self.use_sde:
                raise ValueError("sac sde_sample_freq is read only with use_sde=True (gSDE)")


#: gSDE's bound on the actor's mean action before tanh (SB3's clip_mean).
SDE_CLIP_MEAN = 2.0
#: gSDE's floor added to the policy's variance (SB3's StateDependentNoiseDistribution).
SDE_EPSILON = 1e-6


class SACState(NamedTuple):
    """Actor, two critics and their targets, log α, optimizer states, and the sampling key.
    With gSDE the actor is (its layers, the log σ matrix (Z, A)), optimized together."""

    actor: Any
    critics: tuple[Params, Params]
    critic_targets: tuple[Params, Params]
    log_temperature: Array  # float32 ()
    actor_opt: Any
    critic_opt: Any
    temperature_opt: Any
    key: Array
    exploring: Array | None = None
    """gSDE only: the key of the next episode's noise matrices W ~ N(0, σ²) (Z, A), renewed at
    init and after every update (:func:`exploring_noise` draws them); None without gSDE."""


def noise_matrix(log_std: Array, key: Array) -> Array:
    """A gSDE noise matrix W = σ ξ, ξ ~ N(0, 1) from ``key``, σ = exp(``log_std``), (Z, A);
    reparameterized, so its gradient reaches log σ."""
    return jnp.exp(log_std) * jax.random.normal(key, log_std.shape, F32)


def exploring_noise(log_std: Array, key: Array, segment: Array | int = 0) -> Array:
    """gSDE's noise matrix of an episode's ``segment`` (its steps of one draw): a
    :func:`noise_matrix` from ``key`` folded with the segment, (Z, A)."""
    return noise_matrix(log_std, jax.random.fold_in(key, segment))


def init(
    key: Array,
    config: SACConfig,
    state_dim: int,
    action_dim: int,
    bounds: InitBounds,
) -> SACState:
    """Fresh networks (critic targets equal to them), log α = log ``init_temperature``,
    optimizer states. The actor has DDPG's hidden layers and 2A outputs (μ, log σ); with gSDE
    A outputs (μ) and the log σ matrix (Z, A) at ``log_std_init``."""
    k_actor, k_q1, k_q2, k_sample = jax.random.split(key, 4)
    if config.use_sde:
        layers = ddpg.init_actor(k_actor, config, state_dim, action_dim, bounds.actor)
        log_std = jnp.full((config.actor_hidden[-1], action_dim), config.log_std_init, F32)
        actor: Any = (layers, log_std)
    else:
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
        exploring=jax.random.fold_in(k_sample, 2) if config.use_sde else None,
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


def sde_gaussian(layers: Params, obs: Array) -> tuple[Array, Array]:
    """gSDE's (μ clipped to ±:data:`SDE_CLIP_MEAN`, the last hidden features z), (..., A) and
    (..., Z). The features are learned through the noise and the density too (SB3's SAC
    actor: ``learn_features=True``)."""
    features = jax.nn.relu(ddpg.actor_preactivation(layers[:-1], obs))
    w, b = layers[-1]
    return jnp.clip(features @ w + b, -SDE_CLIP_MEAN, SDE_CLIP_MEAN), features


def sde_log_prob(mean: Array, features: Array, log_std: Array, pre_tanh: Array) -> Array:
    """log π(tanh(u)) under gSDE at u = ``pre_tanh``: per action dimension a Gaussian of mean
    μ and variance z² σ² + :data:`SDE_EPSILON` (z: ``features``, σ = exp(``log_std``) (Z, A)),
    less tanh's Σ log(1 - tanh(u)²) as in :func:`log_prob`. (..., A) -> (...)."""
    variance = (features**2) @ jnp.exp(2.0 * log_std) + SDE_EPSILON
    gauss = -0.5 * (pre_tanh - mean) ** 2 / variance - 0.5 * jnp.log(2 * math.pi * variance)
    squash = 2.0 * (math.log(2.0) - pre_tanh - jax.nn.softplus(-2.0 * pre_tanh))
    return jnp.sum(gauss - squash, axis=-1)


def sde_sample(actor: Any, obs: Array, noise: Array, scale: Array | float = 1.0) -> tuple:
    """A gSDE action tanh(μ + ``scale`` z W) for the noise matrix W = ``noise`` (Z, A), and its
    log π under the full-width policy. ``actor``: (layers, log σ). (..., S) -> ((..., A),
    (...))."""
    layers, log_std = actor
    mean, features = sde_gaussian(layers, obs)
    u = mean + scale * features @ noise
    return jnp.tanh(u), sde_log_prob(mean, features, log_std, u)


def _draw(config: SACConfig, actor: Any, obs: Array, key: Array) -> tuple[Array, Array]:
    """(a ~ π(s), log π(a|s)) for a batch of states (B, S): SAC's own sampling (:func:`sample`)
    or, with gSDE, one noise matrix W ~ N(0, σ²) from ``key`` for the batch (reparameterized:
    its gradient reaches log σ)."""
    if not config.use_sde:
        return sample(actor, obs, key)
    return sde_sample(actor, obs, noise_matrix(actor[1], key))


def _target(
    state: SACState, config: SACConfig, batch: Transitions, key: Array, temperature: Array
) -> Array:
    """y = r + γ (1 - terminated) (min_i Qᵢ⁻(s', a') - α log π(a'|s')), a' ~ π(s'), (B,)."""
    next_action, next_log_prob = _draw(config, state.actor, batch.next_state, key)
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

    def policy_sample(actor: Any) -> tuple[Array, Array]:
        return _draw(config, actor, batch.state, k_pi)

    _, log_pi = policy_sample(state.actor)

    def temperature_loss(log_temperature: Array) -> Array:
        return -jnp.mean(log_temperature * jax.lax.stop_gradient(log_pi + entropy))

    log_temperature, temperature_opt = state.log_temperature, state.temperature_opt
    if config.learn_temperature:
        grad = jax.grad(temperature_loss)(state.log_temperature)
        steps, temperature_opt = temperature_optimizer.update(grad, state.temperature_opt)
        log_temperature = optax.apply_updates(state.log_temperature, steps)

    # gSDE: the update's one noise matrix serves its next states too (SB3 draws it per step)
    y = _target(state, config, batch, k_pi if config.use_sde else k_next, temperature)

    def critic_loss(critics: tuple[Params, Params]) -> tuple[Array, Array]:
        errors = jnp.stack([y - ddpg.critic_apply(c, batch.state, batch.action) for c in critics])
        return 0.5 * jnp.sum(jnp.mean(weights * errors**2, axis=-1)), errors

    (loss, errors), grads = jax.value_and_grad(critic_loss, has_aux=True)(state.critics)
    steps, critic_opt = critic_optimizer.update(grads, state.critic_opt, state.critics)
    critics = optax.apply_updates(state.critics, steps)

    def actor_loss(actor: Any) -> Array:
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
        exploring=jax.random.fold_in(key, 2) if config.use_sde else None,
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

    def acting(self, state: SACState) -> Any:
        """The actor's parameters; with gSDE (its layers, log σ, this episode's noise key
        :attr:`SACState.exploring`)."""
        if not self.config.use_sde:
            return state.actor
        return (*state.actor, state.exploring)

    def policy(self, params: Any, obs: Array) -> Array:
        """The mean action tanh(μ(s)). (..., S) -> (..., A)."""
        if self.config.use_sde:
            return jnp.tanh(sde_gaussian(params[0], obs)[0])
        return jnp.tanh(gaussian(params, obs)[0])

    def explore(self, params: Any, obs: Array, key: Array, scale: Array, step: Array) -> Array:
        """tanh(μ + ``scale`` σ ξ); with gSDE tanh(μ + ``scale`` z(s) W), W the noise matrix of
        the episode or of ``step``'s segment (``sde_sample_freq``; the step's ``key`` unread).
        (S,) -> (A,)."""
        if self.config.use_sde:
            layers, log_std, noise_key = params
            freq = self.config.sde_sample_freq
            segment = 0 if freq is None else jnp.asarray(step, jnp.int32) // freq
            mean, features = sde_gaussian(layers, obs)
            return jnp.tanh(mean + scale * features @ exploring_noise(log_std, noise_key, segment))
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
