"""TD3 and SAC against independent references written plainly here, in float64, and every
agent through the engine's seam (the Agent protocol, the registry, the config).

The references share no code with ``retain.agents``: their own networks, critic targets with
termination masking, losses (gradients by ``jax.grad`` of the losses written here), Adam
(test_ddpg_reference's) and target updates. What they share is the random draws: the same
normal variates from the same keys (the key's split is the agent's documented stream), so the
comparison is of the arithmetic. Tolerances as in test_ddpg_reference: float32 rounding.
"""

from __future__ import annotations

import dataclasses
import functools
import json
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from jax.extend.core import ClosedJaxpr

from retain.agents import ddpg, sac, td3
from retain.agents.learner import paper_settings
from retain.agents.protocol import Agent, Transitions
from retain.agents.registry import agent_names, build_agent, register_agent
from retain.engine import driver
from retain.engine.config import TrainConfig, paper_learner
from retain.engine.driver import run
from retain.engine.exploration import ExplorationConfig
from retain.engine.programs import program_keys, structural
from retain.engine.training import knobs, train, train_trials, trial_keys
from test_ddpg_reference import _assert_close, _np, _zeros_like, actor, adam_step, critic

S, A, B = 2, 3, 16
LEARNER = {"critic_lr": 3e-3, "actor_lr": 2e-3, "gamma": 0.9, "tau": 0.05}
CONFIG = ddpg.DDPGConfig(**LEARNER)


def _td3_config(**options):
    """TD3 with CONFIG's learner settings (the paper's networks) and ``options``."""
    return paper_settings(td3.TD3Config, **LEARNER, **options)


def _sac_config(**options):
    """SAC with CONFIG's learner settings (the paper's networks) and ``options``."""
    return paper_settings(sac.SACConfig, **LEARNER, **options)


def _batch(key, terminated_fraction=0.5):
    keys = jax.random.split(key, 6)
    s = np.asarray(jax.random.uniform(keys[0], (B, S), minval=-1, maxval=1), np.float64)
    a = np.asarray(jax.random.uniform(keys[1], (B, A), minval=-0.9, maxval=0.9), np.float64)
    r = np.asarray(jax.random.normal(keys[2], (B,)), np.float64)
    s2 = np.asarray(jax.random.uniform(keys[3], (B, S), minval=-1, maxval=1), np.float64)
    done = np.asarray(jax.random.uniform(keys[4], (B,)) < terminated_fraction, np.float64)
    w = np.asarray(jax.random.uniform(keys[5], (B,), minval=0.5, maxval=1.5), np.float64)
    assert 0 < done.sum() < B or terminated_fraction == 0
    return s, a, r, s2, done, w


def _f32(batch):
    s, a, r, s2, done, w = (jnp.asarray(x, jnp.float32) for x in batch)
    return Transitions(s, a, r, s2, done), w


def _distinct(key, n_out=A, critic_state_hidden=50):
    """Networks other than the online ones, as targets after training would be."""
    fan_in = ddpg.DDPGConfig(last_layer_init="fan_in", critic_state_hidden=critic_state_hidden)
    k_a, k_1, k_2 = jax.random.split(key, 3)
    return (
        ddpg.init_actor(k_a, fan_in, S, n_out),
        tuple(ddpg.init_critic(k, fan_in, S, A) for k in (k_1, k_2)),
    )


def _track(tau, new, old):
    return [
        (tau * nw + (1 - tau) * ow, tau * nb + (1 - tau) * ob)
        for (nw, nb), (ow, ob) in zip(new, old, strict=True)
    ]


# ------------------------------------------------------------------------------------- TD3


def _td3_state(key, config=None):
    config = _td3_config() if config is None else config
    state = td3.init(key, config, S, A, ddpg.init_bounds(config, S, A))
    actor_t, critics_t = _distinct(jax.random.fold_in(key, 1), A, config.critic_state_hidden)
    return state._replace(actor_target=actor_t, critic_targets=critics_t)


def _td3_reference(state, batch, options, t, moments):
    """One TD3 update in float64 (module docstring of retain.agents.td3). ``moments``: Adam's
    (m, v) of the actor and of each critic; returns (actor, critics, actor target, critic
    targets, moments, max |TD|)."""
    s, a, r, s2, done, w = batch
    actor_p, (c1, c2) = _np(state.actor), (_np(state.critics[0]), _np(state.critics[1]))
    actor_t = _np(state.actor_target)
    ct1, ct2 = _np(state.critic_targets[0]), _np(state.critic_targets[1])
    _, k_smooth = jax.random.split(state.key)
    xi = np.asarray(jax.random.normal(k_smooth, (B, A), jnp.float32), np.float64)
    noise = np.clip(
        options.target_noise * xi, -options.target_noise_clip, options.target_noise_clip
    )
    with jax.enable_x64(True):
        a2 = np.clip(np.asarray(actor(actor_t, s2)) + noise, -1.0, 1.0)
        q_next = np.minimum(np.asarray(critic(ct1, s2, a2)), np.asarray(critic(ct2, s2, a2)))
        y = r + CONFIG.gamma * (1.0 - done) * q_next
        td = np.maximum(*(np.abs(y - np.asarray(critic(c, s, a))) for c in (c1, c2)))

        def critic_loss(params):
            return jnp.mean(w * (y - critic(params, s, a)) ** 2)

        new_critics, critic_moments = [], []
        for c, (m, v) in zip((c1, c2), moments[1:], strict=True):
            c_new, m, v = adam_step(c, _np(jax.grad(critic_loss)(c)), m, v, CONFIG.critic_lr, t)
            new_critics.append(c_new)
            critic_moments.append((m, v))
        if t % options.policy_delay:  # the actor and the targets wait
            return actor_p, new_critics, actor_t, [ct1, ct2], (moments[0], *critic_moments), td

        def actor_loss(params):
            return -jnp.mean(critic(new_critics[0], s, actor(params, s)))

        # Adam's step count is the actor's own: it steps on every d-th update only
        actor_new, m, v = adam_step(
            actor_p, _np(jax.grad(actor_loss)(actor_p)), *moments[0], CONFIG.actor_lr,
            t // options.policy_delay,
        )  # fmt: skip
    tau = CONFIG.tau
    targets = [_track(tau, c, old) for c, old in zip(new_critics, (ct1, ct2), strict=True)]
    return (
        actor_new,
        new_critics,
        _track(tau, actor_new, actor_t),
        targets,
        ((m, v), *critic_moments),
        td,
    )


def _td3_zero_moments(state):
    """Adam's (m, v) at the start, for :func:`_td3_reference`: the actor's and each critic's."""
    return [(_zeros_like(_np(state.actor)),) * 2] + [
        (_zeros_like(_np(c)),) * 2 for c in state.critics
    ]


@pytest.mark.parametrize("x64", [False, True], ids=["float32-mode", "x64-mode"])
@pytest.mark.parametrize("delay", [1, 2])
@pytest.mark.parametrize("join", [50, None], ids=["action-at-layer-2", "action-at-input"])
def test_td3_updates_match_the_reference(delay, x64, join):
    """In x64 mode too, as the engine runs it: a draw left to the default dtype would then
    draw other (float64) variates than the reference's float32 ones. Both critics: DDPG's,
    where the action joins after the first layer, and the TD3 paper's, (s, a) at the input."""
    with jax.enable_x64(x64):
        _td3_updates_match_the_reference(delay, join)


def _td3_updates_match_the_reference(delay, join):
    options = _td3_config(policy_delay=delay, critic_state_hidden=join)
    state = _td3_state(jax.random.key(7), options)
    moments = _td3_zero_moments(state)
    update = jax.jit(td3.update, static_argnums=(1,))
    for t in (1, 2, 3, 4):
        batch = _batch(jax.random.key(100 + t))
        want = _td3_reference(state, batch, options, t, moments)
        actor_w, critics_w, actor_t_w, critics_t_w, moments, td_w = want
        state, td_got, _ = update(state, options, *_f32(batch), t - 1)
        np.testing.assert_allclose(np.asarray(td_got), td_w, rtol=1e-4, atol=1e-6)
        for i in range(2):
            _assert_close(state.critics[i], critics_w[i], f"update {t}: critic", CONFIG.critic_lr)
            _assert_close(
                state.critic_targets[i], critics_t_w[i], f"update {t}: critic target",
                CONFIG.tau * CONFIG.critic_lr,
            )  # fmt: skip
        _assert_close(state.actor, actor_w, f"update {t}: actor", CONFIG.actor_lr)
        _assert_close(
            state.actor_target, actor_t_w, f"update {t}: actor target", CONFIG.tau * CONFIG.actor_lr
        )
        assert int(state.updates) == t


def test_td3_clips_its_smoothed_target_actions_at_both_ends():
    """A target actor near saturation (its last biases ±3, so tanh ≈ ±0.995) plus the
    smoothing noise leaves [-1, 1] on both sides; the target uses the clipped action."""
    options = _td3_config()
    state = _td3_state(jax.random.key(11))
    *layers, (w, b) = state.actor_target
    biased = jnp.asarray([-3.0, 3.0, -3.0], b.dtype)
    state = state._replace(actor_target=[*layers, (w, biased)])
    moments = _td3_zero_moments(state)
    batch = _batch(jax.random.key(12))
    _, k_smooth = jax.random.split(state.key)
    xi = np.asarray(jax.random.normal(k_smooth, (B, A), jnp.float32), np.float64)
    clip = options.target_noise_clip
    noise = np.clip(options.target_noise * xi, -clip, clip)
    with jax.enable_x64(True):
        raw = np.asarray(actor(_np(state.actor_target), batch[3])) + noise
    assert (raw < -1).any() and (raw > 1).any()  # both bounds are in play
    *_, td_want = _td3_reference(state, batch, options, 1, moments)
    _, td_got, _ = td3.update(state, options, *_f32(batch), 0)
    np.testing.assert_allclose(np.asarray(td_got), td_want, rtol=1e-4, atol=1e-6)


@pytest.mark.parametrize("agent", ["ddpg", "td3", "sac"])
def test_an_update_returns_float32_under_x64_with_float64_weights(agent):
    """The engine runs in x64 mode, where JAX's default float is float64: an update fed float64
    importance weights must still return float32 networks, TD errors and metrics, and agree
    with its float32 self to rounding (optax computes Adam's bias correction in float64 under
    x64, so the bits may differ by an ulp; the reference tests, run in both modes, check the
    values)."""
    batch, _ = _f32(_batch(jax.random.key(5)))
    if agent == "ddpg":
        state = ddpg.init(jax.random.key(0), CONFIG, S, A)
        update = lambda w: ddpg.update(state, CONFIG, *batch, w)  # noqa: E731
    elif agent == "td3":
        state = _td3_state(jax.random.key(0))
        update = lambda w: td3.update(state, _td3_config(), batch, w, 1)  # noqa: E731
    else:
        options = _sac_config()
        state = _sac_state(jax.random.key(0), options)
        update = lambda w: sac.update(state, options, batch, w)  # noqa: E731
    plain = jax.tree.leaves(update(jnp.ones((B,), jnp.float32)))
    with jax.enable_x64(True):
        wide = jax.tree.leaves(update(jnp.ones((B,), jnp.float64)))
    floats = [x for x in wide if jnp.issubdtype(x.dtype, jnp.floating)]
    assert floats and {x.dtype for x in floats} == {jnp.dtype(jnp.float32)}
    for a, b in zip(plain, wide, strict=True):
        if jnp.issubdtype(a.dtype, jnp.floating):
            np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=1e-5, atol=1e-6)


def test_td3_holds_its_actor_between_delayed_steps():
    state = _td3_state(jax.random.key(1))
    first, _, _ = td3.update(state, _td3_config(), *_f32(_batch(jax.random.key(2))), 0)
    for old, new in zip(jax.tree.leaves(state.actor), jax.tree.leaves(first.actor), strict=True):
        np.testing.assert_array_equal(old, new)
    second, _, _ = td3.update(first, _td3_config(), *_f32(_batch(jax.random.key(3))), 1)
    assert any(
        not np.array_equal(o, n)
        for o, n in zip(jax.tree.leaves(first.actor), jax.tree.leaves(second.actor), strict=True)
    )


def _primitives(jaxpr) -> list[str]:
    """Every primitive of a closed jaxpr, nested ones (scan bodies, cond branches) included."""
    names = []
    for eqn in jaxpr.jaxpr.eqns:
        names.append(eqn.primitive.name)
        for param in eqn.params.values():
            for sub in param if isinstance(param, tuple | list) else (param,):
                if isinstance(sub, ClosedJaxpr):
                    names += _primitives(sub)
    return names


def test_td3_skips_the_actor_step_under_vmap_instead_of_selecting_it():
    """Over trials, with the update's index unbatched, the delayed actor step stays a branch
    (a ``cond``): the updates that discard it do not compute it. A condition on the agent's
    own (batched) counter would become a select, computing both sides."""
    states = jax.vmap(_td3_state)(jax.random.split(jax.random.key(0), 3))
    batch, w = _f32(_batch(jax.random.key(1)))

    def trials(config):
        step = lambda s, i: td3.update(s, config, batch, w, i)  # noqa: E731
        return jax.make_jaxpr(lambda s, i: jax.vmap(step, in_axes=(0, None))(s, i))

    assert "cond" in _primitives(trials(_td3_config())(states, jnp.int32(0)))
    assert "cond" not in _primitives(trials(_td3_config(policy_delay=1))(states, jnp.int32(0)))
    # and the engine hands the index over unbatched: in the single program, and in the driver's
    # update stage, which takes the episode count as one scalar beside the batched trial state
    config = TrainConfig(
        agent="td3", trials=2, episodes=1, eval_every=1, steps=4, **paper_learner("td3")
    )
    delay_1 = dataclasses.replace(config, td3=dataclasses.replace(config.td3, policy_delay=1))
    conds = []
    with jax.enable_x64(True):
        for c in (config, delay_1):
            single = jax.make_jaxpr(jax.vmap(functools.partial(train, c)))(trial_keys(c))
            trial = driver.compiled(c)[0](trial_keys(c), knobs(c))
            stage = driver._compiled_stage("update", program_keys(structural(c))["update"], True)
            args = (trial.agent, trial.memories, trial.knobs, np.int32(0), trial.key)
            staged = jax.make_jaxpr(stage)(*args)
            conds.append([_primitives(program).count("cond") for program in (single, staged)])
    assert all(delayed > every for delayed, every in zip(*conds, strict=True)), conds


def test_td3_reports_no_actor_objective_on_the_updates_that_skip_it():
    state = _td3_state(jax.random.key(1))
    batch, w = _f32(_batch(jax.random.key(2)))
    skipped = td3.update(state, _td3_config(), batch, w, 0)[2]["actor_objective"]
    stepped = td3.update(state, _td3_config(), batch, w, 1)[2]["actor_objective"]
    assert np.isnan(skipped) and np.isfinite(stepped)


def test_td3_td_errors_are_critic_ones_against_the_noise_free_twin_minimum():
    state = _td3_state(jax.random.key(4))
    s, a, r, s2, done, _ = _batch(jax.random.key(5))
    got = td3.td_errors(state, _td3_config(), _f32((s, a, r, s2, done, done))[0])
    with jax.enable_x64(True):
        a2 = np.asarray(actor(_np(state.actor_target), s2))
        q_next = np.minimum(*(np.asarray(critic(_np(c), s2, a2)) for c in state.critic_targets))
        want = (
            r + CONFIG.gamma * (1 - done) * q_next - np.asarray(critic(_np(state.critics[0]), s, a))
        )
    np.testing.assert_allclose(np.asarray(got), want, rtol=1e-4, atol=1e-6)


# ------------------------------------------------------------------------------------- SAC


def gaussian_head(params, s):
    """(μ, log σ clipped to [-20, 2]) of an MLP with a linear 2A output, written out."""
    h = s
    for w, b in params[:-1]:
        h = jnp.maximum(h @ w + b, 0.0)
    w, b = params[-1]
    out = h @ w + b
    return out[:, :A], jnp.clip(out[:, A:], -20.0, 2.0)


def tanh_gaussian_log_density(mean, log_std, u):
    """log of the density of a = tanh(u), u ~ N(μ, σ²), by the change of variables written
    directly: log Π N(uᵢ; μᵢ, σᵢ) - log Π (1 - tanh(uᵢ)²)."""
    std = jnp.exp(log_std)
    normal = jnp.exp(-0.5 * ((u - mean) / std) ** 2) / (std * jnp.sqrt(2 * jnp.pi))
    return jnp.sum(jnp.log(normal) - jnp.log(1.0 - jnp.tanh(u) ** 2), axis=-1)


def tanh_gaussian_draw(params, obs, noise):
    """(tanh(u), its log density) at u = μ + σ ``noise`` of the network ``params``."""
    mean, log_std = gaussian_head(params, obs)
    u = mean + jnp.exp(log_std) * noise
    return jnp.tanh(u), tanh_gaussian_log_density(mean, log_std, u)


def test_sac_log_probability_is_the_tanh_gaussian_density():
    keys = jax.random.split(jax.random.key(0), 3)
    mean = jax.random.normal(keys[0], (64, A)) * 2
    log_std = jax.random.uniform(keys[1], (64, A), minval=-2.0, maxval=1.0)
    u = mean + jnp.exp(log_std) * jax.random.normal(keys[2], (64, A))
    got = np.asarray(sac.log_prob(mean, log_std, u))
    with jax.enable_x64(True):
        want = np.asarray(
            tanh_gaussian_log_density(*(np.asarray(x, np.float64) for x in (mean, log_std, u)))
        )
    np.testing.assert_allclose(got, want, rtol=1e-4, atol=1e-4)
    # and it integrates to 1 over the action interval (A = 1, by quadrature in a)
    a = np.linspace(-1 + 1e-7, 1 - 1e-7, 200001)
    density = np.exp(
        np.asarray(
            sac.log_prob(
                jnp.full((a.size, 1), 0.3), jnp.full((a.size, 1), -0.5), jnp.arctanh(a)[:, None]
            )
        )
    )
    assert np.trapezoid(density, a) == pytest.approx(1.0, abs=2e-3)


def _sac_state(key, options):
    state = sac.init(key, options, S, A, ddpg.init_bounds(CONFIG, S, A))
    _, critics_t = _distinct(jax.random.fold_in(key, 1))
    return state._replace(critic_targets=critics_t, log_temperature=jnp.float32(math.log(0.3)))


def _sac_reference(state, batch, options, t, moments):
    """One SAC update in float64 (module docstring of retain.agents.sac)."""
    s, a, r, s2, done, w = batch
    actor_p = _np(state.actor)
    c1, c2 = _np(state.critics[0]), _np(state.critics[1])
    ct1, ct2 = _np(state.critic_targets[0]), _np(state.critic_targets[1])
    log_alpha = float(state.log_temperature)
    _, k_pi, k_next = jax.random.split(state.key, 3)
    xi = np.asarray(jax.random.normal(k_pi, (B, A), jnp.float32), np.float64)
    xi2 = np.asarray(jax.random.normal(k_next, (B, A), jnp.float32), np.float64)
    entropy = -A if options.target_entropy is None else options.target_entropy
    alpha = math.exp(log_alpha)
    with jax.enable_x64(True):
        _, log_pi = tanh_gaussian_draw(actor_p, s, xi)
        g_alpha = -float(np.mean(np.asarray(log_pi) + entropy))  # d/d log α of the loss
        m_a, v_a = moments[3]
        [(new_log_alpha, _)], [(m_a, _)], [(v_a, _)] = adam_step(
            [(np.float64(log_alpha), np.float64(0))], [(g_alpha, 0.0)], [(m_a, 0.0)],
            [(v_a, 0.0)], options.temperature_lr, t,
        )  # fmt: skip
        a2, log_pi2 = tanh_gaussian_draw(actor_p, s2, xi2)
        q_next = np.minimum(np.asarray(critic(ct1, s2, a2)), np.asarray(critic(ct2, s2, a2)))
        y = r + CONFIG.gamma * (1.0 - done) * (q_next - alpha * np.asarray(log_pi2))
        td = np.maximum(*(np.abs(y - np.asarray(critic(c, s, a))) for c in (c1, c2)))

        def critic_loss(params):
            return 0.5 * jnp.mean(w * (y - critic(params, s, a)) ** 2)

        new_critics, critic_moments = [], []
        for c, (m, v) in zip((c1, c2), moments[1:3], strict=True):
            c_new, m, v = adam_step(c, _np(jax.grad(critic_loss)(c)), m, v, CONFIG.critic_lr, t)
            new_critics.append(c_new)
            critic_moments.append((m, v))

        def actor_loss(params):
            action, logp = tanh_gaussian_draw(params, s, xi)
            q = jnp.minimum(critic(new_critics[0], s, action), critic(new_critics[1], s, action))
            return jnp.mean(alpha * logp - q)

        actor_new, m, v = adam_step(
            actor_p, _np(jax.grad(actor_loss)(actor_p)), *moments[0], CONFIG.actor_lr, t
        )
    targets = [_track(CONFIG.tau, c, old) for c, old in zip(new_critics, (ct1, ct2), strict=True)]
    return actor_new, new_critics, targets, new_log_alpha, ((m, v), *critic_moments, (m_a, v_a)), td


@pytest.mark.parametrize("x64", [False, True], ids=["float32-mode", "x64-mode"])
@pytest.mark.parametrize("target_entropy", [None, -0.5])
def test_sac_updates_match_the_reference(target_entropy, x64):
    """In x64 mode too, as the engine runs it (see the TD3 test)."""
    with jax.enable_x64(x64):
        _sac_updates_match_the_reference(target_entropy)


def _sac_updates_match_the_reference(target_entropy):
    options = _sac_config(temperature_lr=1e-2, target_entropy=target_entropy)
    state = _sac_state(jax.random.key(7), options)
    moments = [(_zeros_like(_np(state.actor)),) * 2]
    moments += [(_zeros_like(_np(c)),) * 2 for c in state.critics] + [(0.0, 0.0)]
    update = jax.jit(sac.update, static_argnums=(1,))
    for t in (1, 2, 3):
        batch = _batch(jax.random.key(200 + t))
        actor_w, critics_w, targets_w, log_alpha_w, moments, td_w = _sac_reference(
            state, batch, options, t, moments
        )
        state, td_got, _ = update(state, options, *_f32(batch))
        np.testing.assert_allclose(np.asarray(td_got), td_w, rtol=1e-4, atol=1e-5)
        assert float(state.log_temperature) == pytest.approx(
            log_alpha_w, abs=0.01 * options.temperature_lr
        )
        for i in range(2):
            _assert_close(state.critics[i], critics_w[i], f"update {t}: critic", CONFIG.critic_lr)
            _assert_close(
                state.critic_targets[i], targets_w[i], f"update {t}: critic target",
                CONFIG.tau * CONFIG.critic_lr,
            )  # fmt: skip
        _assert_close(state.actor, actor_w, f"update {t}: actor", CONFIG.actor_lr)


def test_sac_td_errors_are_critic_ones_against_the_soft_target():
    """Found by the mutation pass: critic 2 in place of critic 1 survived."""
    state = _sac_state(jax.random.key(4), _sac_config())
    s, a, r, s2, done, _ = _batch(jax.random.key(5))
    got = sac.td_errors(state, _sac_config(), _f32((s, a, r, s2, done, done))[0])
    # a' from the key the docstring names: the state's, folded with 1
    xi2 = np.asarray(jax.random.normal(jax.random.fold_in(state.key, 1), (B, A), jnp.float32))
    alpha = math.exp(float(state.log_temperature))
    with jax.enable_x64(True):
        a2, log_pi2 = tanh_gaussian_draw(_np(state.actor), s2, xi2.astype(np.float64))
        q_next = np.minimum(*(np.asarray(critic(_np(c), s2, a2)) for c in state.critic_targets))
        y = r + CONFIG.gamma * (1 - done) * (q_next - alpha * np.asarray(log_pi2))
        want = y - np.asarray(critic(_np(state.critics[0]), s, a))
    np.testing.assert_allclose(np.asarray(got), want, rtol=1e-4, atol=1e-5)


@pytest.mark.parametrize("log_std", [-3.0, 0.0], ids=["narrow", "wide"])
def test_sac_temperature_steers_towards_the_entropy_minus_the_action_dimension(log_std):
    """With no target entropy given, it is -A: a policy narrower than that (mean log π > A)
    raises α, a wider one lowers it. Found by the mutation pass: the batch size in place of A
    survived the reference test, whose policies were wide enough for both (Adam's first step
    is lr times the gradient's sign)."""
    options = _sac_config(temperature_lr=1e-2)
    state = _sac_state(jax.random.key(7), options)
    (w, b) = state.actor[-1]
    state = state._replace(actor=[*state.actor[:-1], (w, b.at[A:].set(log_std))])
    batch, weights = _f32(_batch(jax.random.key(8)))
    _, k_pi, _ = jax.random.split(state.key, 3)
    log_pi = sac.sample(state.actor, batch.state, k_pi)[1]
    assert (float(jnp.mean(log_pi)) > A) == (log_std == -3.0)  # the case it is meant to be
    assert float(jnp.mean(log_pi)) < B  # and it would not be against -B
    new, _, _ = sac.update(state, options, batch, weights)
    step = float(new.log_temperature - state.log_temperature)
    assert step == pytest.approx(
        options.temperature_lr if log_std == -3.0 else -options.temperature_lr, rel=1e-3
    )


def test_sac_with_a_fixed_temperature_keeps_it_and_learns_the_rest_as_with_it_learned():
    """learn_temperature=False (SB3's ent_coef given as a number): α stays where it started
    step after step, and this step's critics and actor are those of the learned-α update,
    which uses the α from before its own step too."""
    learned = _sac_config(temperature_lr=1e-2)
    fixed = dataclasses.replace(learned, learn_temperature=False)
    state = _sac_state(jax.random.key(7), learned)
    batch, weights = _f32(_batch(jax.random.key(8)))
    with_learned, _, _ = sac.update(state, learned, batch, weights)
    kept, _, metrics = sac.update(state, fixed, batch, weights)
    assert float(with_learned.log_temperature) != float(state.log_temperature)
    assert float(kept.log_temperature) == float(state.log_temperature)
    assert float(metrics["temperature"]) == pytest.approx(0.3)  # _sac_state's α
    for got, want in ((kept.actor, with_learned.actor), (kept.critics, with_learned.critics)):
        for a, b in zip(jax.tree.leaves(got), jax.tree.leaves(want), strict=True):
            np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    again, _, _ = sac.update(kept, fixed, batch, weights)
    assert float(again.log_temperature) == float(state.log_temperature)
    with pytest.raises(ValueError, match="sac learn_temperature must be True or False"):
        sac.SACConfig(learn_temperature="no")


def _sde_state(key, **options):
    config = _sac_config(use_sde=True, log_std_init=-1.0, **options)
    return config, sac.init(key, config, S, A, ddpg.init_bounds(CONFIG, S, A))


def test_gsde_log_probability_and_draws_follow_the_state_dependent_gaussian():
    """gSDE (SB3's use_sde): u = clip(μ(s), ±2) + z(s) W, a = tanh(u), and log π is that of a
    Gaussian of variance z² σ² + 1e-6 per action dimension, squashed; written out in float64."""
    _, state = _sde_state(jax.random.key(3))
    layers, log_std = state.actor
    assert log_std.shape == (CONFIG.actor_hidden[-1], A) and np.all(np.asarray(log_std) == -1.0)
    assert layers[-1][0].shape[-1] == A  # μ only: the spread is the matrix's
    obs = np.asarray(jax.random.uniform(jax.random.key(4), (32, S), minval=-1, maxval=1))
    noise = np.asarray(jax.random.normal(jax.random.key(5), log_std.shape)) * np.exp(-1.0)
    action, log_pi = sac.sde_sample(state.actor, jnp.asarray(obs, jnp.float32), noise)
    with jax.enable_x64(True):
        h = obs
        for w, b in _np(layers)[:-1]:
            h = np.maximum(h @ w + b, 0.0)
        w, b = _np(layers)[-1]
        mean = np.clip(h @ w + b, -2.0, 2.0)
        u = mean + h @ noise
        std = np.sqrt((h**2) @ np.exp(2 * np.asarray(log_std, np.float64)) + 1e-6)
        normal = np.exp(-0.5 * ((u - mean) / std) ** 2) / (std * np.sqrt(2 * np.pi))
        want = np.sum(np.log(normal) - np.log(1.0 - np.tanh(u) ** 2), axis=-1)
    np.testing.assert_allclose(np.asarray(action), np.tanh(u), rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(np.asarray(log_pi), want, rtol=1e-4, atol=1e-4)


def test_gsde_explores_along_one_noise_matrix_per_episode_and_learns_its_spread():
    """The rollout's exploring action is a function of the state for a whole episode (the step
    key unread), the mean action is the noise-free one, and an update moves log σ (its gradient
    comes through the reparameterized matrix and the density) and draws the next episode's
    matrix anew."""
    config, state = _sde_state(jax.random.key(6), temperature_lr=1e-2)
    agent = sac.SAC(config)
    params = agent.acting(state)
    obs = jnp.asarray([0.3, -0.2], jnp.float32)
    first, again = (
        agent.explore(params, obs, jax.random.key(k), 1.0, jnp.int32(t))
        for k, t in ((0, 0), (1, 7))
    )
    np.testing.assert_array_equal(np.asarray(first), np.asarray(again))
    np.testing.assert_array_equal(
        np.asarray(agent.explore(params, obs, jax.random.key(0), 0.0, jnp.int32(0))),
        np.asarray(agent.policy(params, obs)),
    )
    assert not np.allclose(np.asarray(first), np.asarray(agent.policy(params, obs)))
    batch, weights = _f32(_batch(jax.random.key(7)))
    new, errors, _ = agent.update(state, batch, weights, jnp.int32(0))
    assert np.all(np.isfinite(np.asarray(errors)))
    assert not np.allclose(np.asarray(new.actor[1]), np.asarray(state.actor[1]))
    after = agent.explore(agent.acting(new), obs, jax.random.key(0), 1.0, jnp.int32(0))
    assert not np.allclose(np.asarray(after), np.asarray(first))
    # every sde_sample_freq steps a new matrix: steps 0-3 share one, step 4 has the next
    every_4 = sac.SAC(dataclasses.replace(config, sde_sample_freq=4))
    at = [
        np.asarray(every_4.explore(params, obs, jax.random.key(0), 1.0, jnp.int32(t)))
        for t in (0, 3, 4)
    ]
    np.testing.assert_array_equal(at[0], at[1])
    assert not np.allclose(at[0], at[2])
    np.testing.assert_array_equal(at[0], np.asarray(first))  # segment 0 is the episode's
    with pytest.raises(ValueError, match="sac log_std_init is read only with use_sde=True"):
        sac.SACConfig(log_std_init=-2.0)
    with pytest.raises(ValueError, match="sac sde_sample_freq is read only with use_sde=True"):
        sac.SACConfig(sde_sample_freq=8)
    with pytest.raises(ValueError, match="sac use_sde must be True or False"):
        sac.SACConfig(use_sde=1)


def test_gsde_sac_trains_in_the_engine():
    config = TrainConfig(
        agent="sac", trials=2, episodes=2, eval_every=1, steps=20,
        sac=_sac_config(use_sde=True, learning_starts=0, sde_sample_freq=8),
    )  # fmt: skip
    result = run(config, progress=False)
    assert result.task.shape == (2, 3) and np.all(np.isfinite(result.task))
    assert not np.array_equal(result.task[:, 0], result.task[:, -1])  # it learned something
    # every stage holding the agent tells gSDE's policy from SAC's own
    plain_sac = dataclasses.replace(config.sac, use_sde=False, sde_sample_freq=None)
    plain = dataclasses.replace(config, sac=plain_sac)
    gsde_keys, plain_keys = program_keys(config), program_keys(plain)
    assert all(gsde_keys[stage] != plain_keys[stage] for stage in gsde_keys)


def test_sac_explores_around_its_mean_and_narrows_with_the_scale():
    agent = sac.SAC(_sac_config())
    state = agent.init(jax.random.key(0), S, A, agent.init_inputs(S, A))
    obs = jnp.asarray([[0.2, -0.4]], jnp.float32)
    keys = jax.random.split(jax.random.key(1), 4000)
    draws = {
        scale: np.asarray(
            jax.vmap(lambda k, sc=scale: agent.explore(state.actor, obs[0], k, sc, 0))(keys)
        )
        for scale in (0.0, 0.3, 1.0)
    }
    mean = np.asarray(agent.policy(state.actor, obs))[0]
    np.testing.assert_array_equal(draws[0.0], np.broadcast_to(mean, draws[0.0].shape))
    assert 0 < draws[0.3].std(axis=0).min() < draws[1.0].std(axis=0).min()
    assert np.all(np.abs(draws[1.0]) < 1)
    # at scale 1 the draws follow the density log_prob computes (A = 3: one axis's marginal)
    mu, log_std = (np.asarray(x)[0] for x in sac.gaussian(state.actor, obs))
    u = np.arctanh(draws[1.0])
    np.testing.assert_allclose(u.mean(axis=0), mu, atol=4 * np.exp(log_std).max() / np.sqrt(4000))


# ------------------------------------------------------------------------ the seam


@pytest.mark.parametrize("name", ["ddpg", "td3", "sac"])
def test_every_built_in_agent_meets_the_protocol(name):
    agent = build_agent(name, TrainConfig(agent=name))
    assert isinstance(agent, Agent) and agent.name == name
    state = agent.init(jax.random.key(0), S, A, agent.init_inputs(S, A))
    obs = jnp.zeros((5, S), jnp.float32)
    assert agent.policy(agent.acting(state), obs).shape == (5, A)
    action = agent.explore(
        agent.acting(state), obs[0], jax.random.key(1), jnp.float32(1.0), jnp.int32(0)
    )
    assert action.shape == (A,) and np.all(np.abs(np.asarray(action)) <= 1)
    batch, w = _f32(_batch(jax.random.key(2)))
    new, td, metrics = agent.update(state, batch, w, jnp.int32(1))
    assert td.shape == (B,) and np.all(np.asarray(td) >= 0)
    assert jax.tree.structure(new) == jax.tree.structure(state)
    assert agent.td_errors(new, batch).shape == (B,)
    assert all(np.ndim(v) == 0 for v in metrics.values())


@pytest.mark.parametrize("name", ["ddpg", "td3", "sac"])
def test_every_agent_draws_its_layers_within_the_bounds_it_is_given(name):
    """The engine compiles an agent's init with the bounds as inputs, so configs that differ
    only in them share one program: an init that ignored them would draw every such config's
    networks with the first one's bounds. Found by the mutation pass: SAC's actor drawn with
    its default bounds survived (the tests passed those defaults)."""
    agent = build_agent(name, TrainConfig(agent=name))
    given = agent.init_inputs(S, A)
    given = type(given)(*(tuple(0.01 * (i + 1) for i in range(len(b))) for b in given))
    state = agent.init(jax.random.key(0), S, A, given)
    actor_params = agent.acting(state)
    critics = state.critics if name != "ddpg" else (state.critic,)
    for params, bounds in [(actor_params, given.actor), *((c, given.critic) for c in critics)]:
        assert len(params) == len(bounds)
        for (w, b), bound in zip(params, bounds, strict=True):
            drawn = np.abs(np.concatenate([np.ravel(w), np.ravel(b)]))
            assert drawn.max() <= bound and drawn.max() > 0.5 * bound, (name, bound, drawn.max())


def test_agent_configs_refuse_what_they_would_ignore():
    with pytest.raises(ValueError, match=r"unknown agent 'ppo'.*'ddpg', 'sac', 'td3'"):
        TrainConfig(agent="ppo")
    with pytest.raises(ValueError, match="td3 options are read only with agent='td3'"):
        TrainConfig(agent="ddpg", td3=td3.TD3Config(policy_delay=3))
    with pytest.raises(ValueError, match="sac options are read only with agent='sac'"):
        TrainConfig(agent="td3", sac=sac.SACConfig(init_temperature=0.1))
    with pytest.raises(ValueError, match=r"agent='sac' samples its own.*process, sigma"):
        TrainConfig(agent="sac", exploration=ExplorationConfig(process="gaussian", sigma=0.1))
    with pytest.raises(ValueError, match="td3 policy_delay"):
        td3.TD3Config(policy_delay=0)
    with pytest.raises(ValueError, match="sac init_temperature"):
        sac.SACConfig(init_temperature=0.0)
    TrainConfig(agent="sac", exploration=ExplorationConfig(decay=0.99))  # the schedule is read


def test_configs_round_trip():
    ddpg_dict = TrainConfig().to_dict()
    assert (ddpg_dict["format"], ddpg_dict["version"]) == ("retain.train-config", 2)
    for config in (
        TrainConfig(agent="td3", td3=td3.TD3Config(target_noise=0.1)),
        TrainConfig(agent="sac", sac=sac.SACConfig(target_entropy=-1.0)),
    ):
        assert TrainConfig.from_dict(config.to_dict()) == config
    assert TrainConfig.from_dict(ddpg_dict) == TrainConfig()


@pytest.mark.parametrize(
    "agent, extra",
    [
        (
            "td3",
            {"memory": "hypothetical", "exploration": ExplorationConfig(process="gaussian")},
        ),
        ("sac", {"memory": "tde", "sampling": "prioritized", "passive": True}),
        ("sac", {"sac": sac.SACConfig(use_sde=True, log_std_init=-2.0, learning_starts=0)}),
    ],
    ids=["td3-gaussian-hypothetical", "sac-prioritized-passive", "sac-gsde"],
)
def test_the_staged_driver_runs_the_single_programs_algorithm_for_every_agent(agent, extra):
    """The driver's stages and the one-program ``train_trials`` compute the same trial. For
    DDPG they give the same bits (test_engine, the goldens); for TD3 and SAC XLA rounds the
    two compilations of the updates differently (measured: 1 to 2 values of 14 differ, by one
    float32 ulp, at 4 episodes), so here they agree to float32 rounding."""
    config = TrainConfig(agent=agent, trials=2, episodes=4, eval_every=2, steps=30, **extra)
    staged = run(config, progress=False)
    single = train_trials(config)
    for field in ("task", "generalization", "train_reward", "saturation"):
        np.testing.assert_allclose(
            getattr(staged, field), np.asarray(getattr(single, field)), rtol=1e-5, atol=1e-6
        )
    assert np.isnan(staged.saturation).all() == (agent == "sac")


def test_agents_learn_differently_and_reproduce_from_the_seed():
    results = {
        a: run(TrainConfig(agent=a, trials=2, episodes=4, eval_every=2, steps=30), progress=False)
        for a in ("td3", "sac")
    }
    assert not np.array_equal(results["td3"].task[:, -1], results["sac"].task[:, -1])
    again = run(
        TrainConfig(agent="sac", trials=2, episodes=4, eval_every=2, steps=30), progress=False
    )
    np.testing.assert_array_equal(again.task, results["sac"].task)
    np.testing.assert_array_equal(again.train_reward, results["sac"].train_reward)


@dataclasses.dataclass(frozen=True)
class _FrozenDDPG(ddpg.DDPG):
    """A user's agent variant: DDPG whose updates compute everything and keep nothing,
    registered by name, with no edit to the engine or the config."""

    def update(self, state, batch, weights, index):
        _, td, metrics = super().update(state, batch, weights, index)
        return state, td, metrics


register_agent("test-frozen-ddpg", lambda config: _FrozenDDPG(config.ddpg))


def _not_an_agent(config):
    return object()


def test_a_registered_agent_is_a_name_of_the_config_and_the_engine():
    assert "test-frozen-ddpg" in agent_names()
    with pytest.raises(ValueError, match="taken"):
        register_agent("test-frozen-ddpg", lambda config: ddpg.DDPG(config.ddpg))
    config = TrainConfig(agent="test-frozen-ddpg", trials=1, episodes=2, eval_every=1, steps=20)
    result = run(config, progress=False)
    # it never learns: every evaluation is the untrained policy's
    np.testing.assert_array_equal(result.task[:, 0], result.task[:, -1])
    register_agent("test-not-an-agent", _not_an_agent)
    with pytest.raises(ValueError, match="lacks the Agent protocol"):
        TrainConfig(agent="test-not-an-agent")


def _warm_up_config(learning_starts):
    """TD3 on the swing-up, 100-step episodes, one update per step after ``learning_starts``."""
    options = _td3_config(learning_starts=learning_starts, updates_per_episode=None)
    return TrainConfig(
        task="pendulum", agent="td3", trials=1, episodes=4, eval_every=1, steps=100, td3=options
    )


def test_the_warm_up_holds_the_networks_and_then_one_update_per_step():
    """learning_starts=250 with 100-step episodes: no update after episodes 0 and 1 (100 and
    200 experiences), then the updates of steps 251-300 only (50 of episode 2's 100), then a
    whole episode's; without a warm-up, one update per step from the first episode."""
    from retain.engine import training

    for warmup, want in ((250, [0, 0, 50, 150]), (0, [100, 200, 300, 400])):
        config = _warm_up_config(warmup)
        trial = training.init_trial(config, jax.random.key(0))
        with jax.enable_x64(True):
            episode = jax.jit(lambda t, config=config: training.episode(config, t)[0])
            counts = []
            for _ in range(4):
                trial = episode(trial)
                counts.append(int(trial.agent.updates))
        assert counts == want, (warmup, counts)


_SEEN_INDICES: list[int] = []


@dataclasses.dataclass(frozen=True)
class _IndexProbe(ddpg.DDPG):
    """DDPG sending every update's ``index`` to the host (:data:`_SEEN_INDICES`)."""

    def update(self, state, batch, weights, index):
        jax.debug.callback(lambda i: _SEEN_INDICES.append(int(i)), index)
        return super().update(state, batch, weights, index)


register_agent("test-index-probe", lambda config: _IndexProbe(config.ddpg))


def test_the_update_index_counts_the_trials_learning_updates_in_both_drivers():
    """25-step episodes, one update per step, a 60-step warm-up: index 0 is the update of the
    trial's 61st step (episode 2's 11th), and the count runs on across episodes, as SB3's
    does (TD3's delayed actor keys on it). The single program computes the warm-up's updates
    too (negative indices, discarded); the staged driver runs none of episodes 0 and 1's."""
    settings = paper_settings(ddpg.DDPGConfig, updates_per_episode=None, learning_starts=60)
    config = TrainConfig(
        agent="test-index-probe", trials=2, episodes=4, eval_every=2, steps=25, ddpg=settings
    )
    for driven, want in ((run, range(-10, 40)), (train_trials, range(-60, 40))):
        _SEEN_INDICES.clear()
        jax.block_until_ready(driven(config, progress=False) if driven is run else driven(config))
        jax.effects_barrier()
        assert sorted(set(_SEEN_INDICES)) == list(want), driven.__name__


def test_the_warm_up_acts_uniformly_whatever_the_actor():
    """Within the warm-up the actions are uniform draws that no actor changes; after it, the
    actor's (plus its noise)."""
    from retain.engine import training

    config = _warm_up_config(150)
    trial = training.init_trial(config, jax.random.key(0))
    other = training.init_trial(config, jax.random.key(9)).agent
    with jax.enable_x64(True):
        roll = jax.jit(lambda t, k: training.rollout(config, t, k)[0].action)
        for episode, warm_steps in ((0, 100), (1, 50), (2, 0)):
            at = trial._replace(episode=jnp.int32(episode))
            mine = np.asarray(roll(at, jax.random.key(3)))
            theirs = np.asarray(roll(at._replace(agent=other), jax.random.key(3)))
            np.testing.assert_array_equal(mine[:warm_steps], theirs[:warm_steps])
            if warm_steps < config.steps:
                assert not np.allclose(mine[warm_steps:], theirs[warm_steps:])
            else:  # uniform over the box: spread over it
                box = config.params.action_box
                assert np.ptp(mine) > 0.5 * float(
                    np.max(np.asarray(box.high) - np.asarray(box.low))
                )


@dataclasses.dataclass(frozen=True)
class GainConfig(ddpg.DDPGConfig):
    """DDPG's settings and a gain on the rewards it learns from (an option of its own)."""

    reward_gain: float = 1.0


@dataclasses.dataclass(frozen=True)
class GainDDPG(ddpg.DDPG):
    """DDPG learning from ``reward_gain`` times the reward."""

    config: GainConfig = dataclasses.field(default_factory=GainConfig)

    def update(self, state, batch, weights, index):
        gained = batch._replace(reward=self.config.reward_gain * batch.reward)
        return super().update(state, gained, weights, index)


register_agent("test-gain", lambda config: GainDDPG(config.agent_options), options=GainConfig)


def test_an_agent_with_an_option_of_its_own_through_train_and_study(tmp_path, capsys):
    """The option reaches the agent from the Python API, `retain train --agent-option` and a
    study variant; config.json keeps it, and it changes what is learned."""
    from retain import cli
    from retain.engine.results import read_result

    small = dict(trials=2, episodes=2, eval_every=1, steps=40)
    one = run(TrainConfig(agent="test-gain", **small), progress=False)
    assert one.config.agent_options == GainConfig()
    assert one.config.learner_settings is one.config.agent_options
    half = TrainConfig(agent="test-gain", agent_options=GainConfig(reward_gain=0.5), **small)
    assert not np.array_equal(run(half, progress=False).task, one.task)
    with pytest.raises(ValueError, match="agent 'ddpg' has no options of its own"):
        TrainConfig(agent_options=GainConfig())
    with pytest.raises(ValueError, match="must be a GainConfig, got DDPGConfig"):
        TrainConfig(agent="test-gain", agent_options=ddpg.DDPGConfig())

    out = tmp_path / "train"
    flags = ["--trials", "2", "--episodes", "2", "--eval-every", "1", "--steps", "40"]
    cli.main(["train", "--agent", "test-gain", "--agent-option", "reward_gain=0.5", *flags,
              "--no-progress", "--out", str(out)])  # fmt: skip
    stored = read_result(out)
    assert stored.config == half
    np.testing.assert_array_equal(stored.task, run(half, progress=False).task)
    with pytest.raises(SystemExit):
        cli.main(["train", "--agent", "test-gain", "--agent-option", "gain=2", "--no-progress"])
    assert "FIELD one of ['actor_hidden'" in capsys.readouterr().err

    source = tmp_path / "gain.toml"
    source.write_text(
        'name = "gain"\nmethods = ["fifo"]\n[variants.plain]\nagent = "test-gain"\n'
        '[variants.half]\nagent = "test-gain"\nagent_options = { reward_gain = 0.5 }\n'
    )
    study_out = tmp_path / "study"
    cli.main(["study", str(source), "--scale", "smoke", "--out", str(study_out), "--no-progress"])
    configs = {
        json.loads(path.read_text())["agent_options"]["reward_gain"]
        for path in study_out.rglob("config.json")
    }
    assert configs == {1.0, 0.5}
