"""One DDPG update against an independent reference written plainly here, in float64.

The reference shares no code with ``retain.agents.ddpg``: its own networks (numpy), its own
critic target with termination masking, its own losses (gradients by ``jax.grad`` of the
losses written here), its own Adam (Kingma & Ba, with optax's epsilon placement) and its own
soft target update. The library runs in float32, so the tolerances are float32 rounding:
TD errors to 1e-4 relative, parameters to 1% of one Adam step (see :func:`_assert_close`).
Golden files only guard the learner on the CPU that wrote them; this test guards it
everywhere (checked by hand: a target update written as τ·target + (1-τ)·online, and a
critic target that bootstraps through termination, each fail it).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from retain.agents import ddpg
from retain.engine import training
from retain.engine.config import TrainConfig
from retain.engine.exploration import ExplorationConfig

S, A, B = 2, 3, 16
CONFIG = ddpg.DDPGConfig(critic_lr=3e-3, actor_lr=2e-3, gamma=0.9, tau=0.05)


def _np(params):
    return [(np.asarray(w, np.float64), np.asarray(b, np.float64)) for w, b in params]


def actor(params, s):
    """tanh(W_L relu(... relu(W_1 s + b_1) ...) + b_L), written out."""
    h = s
    for w, b in params[:-1]:
        h = jnp.maximum(h @ w + b, 0.0)
    w, b = params[-1]
    return jnp.tanh(h @ w + b)


def critic(params, s, a):
    """DDPG's critic: the state passes one ReLU layer, then joins the action, [relu(W_0 s +
    b_0), a]; or, where the first layer takes S + A inputs (TD3's and SAC's), relu(W_0 [s, a] +
    b_0)."""
    w, b = params[0]
    if w.shape[0] == s.shape[-1] + a.shape[-1]:
        h = jnp.maximum(jnp.concatenate([s, a], axis=-1) @ w + b, 0.0)
    else:
        h = jnp.concatenate([jnp.maximum(s @ w + b, 0.0), a], axis=-1)
    for w, b in params[1:-1]:
        h = jnp.maximum(h @ w + b, 0.0)
    w, b = params[-1]
    return (h @ w + b)[:, 0]


def adam_step(params, grads, m, v, lr, t, b1=0.9, b2=0.999, eps=1e-8):
    """One Adam step with bias correction; returns (params, m, v)."""
    new_p, new_m, new_v = [], [], []
    for (p_w, p_b), (g_w, g_b), (m_w, m_b), (v_w, v_b) in zip(params, grads, m, v, strict=True):
        layer_p, layer_m, layer_v = [], [], []
        for p, g, m_, v_ in ((p_w, g_w, m_w, v_w), (p_b, g_b, m_b, v_b)):
            m_ = b1 * m_ + (1 - b1) * g
            v_ = b2 * v_ + (1 - b2) * g * g
            m_hat, v_hat = m_ / (1 - b1**t), v_ / (1 - b2**t)
            layer_p.append(p - lr * m_hat / (np.sqrt(v_hat) + eps))
            layer_m.append(m_)
            layer_v.append(v_)
        new_p.append(tuple(layer_p))
        new_m.append(tuple(layer_m))
        new_v.append(tuple(layer_v))
    return new_p, new_m, new_v


def reference_update(online, targets, batch, gamma, tau, lrs, moments, t):
    """One DDPG update in float64: critic step on the weighted squared TD error with targets
    r + γ (1 - terminated) Q⁻(s', π⁻(s')), actor step ascending Q(s, π(s)) with the *updated*
    critic, then θ⁻ ← τ θ + (1 - τ) θ⁻ for both networks. Also returns the TD errors and the
    diagnostics (critic loss before its step, actor objective before its step)."""
    actor_p, critic_p = online
    actor_t, critic_t = targets
    s, a, r, s2, done, w = batch
    with jax.enable_x64(True):
        y = r + gamma * (1.0 - done) * np.asarray(critic(critic_t, s2, actor(actor_t, s2)))

        def critic_loss(params):
            return jnp.mean(w * (y - critic(params, s, a)) ** 2)

        def actor_loss(params, critic_params):
            return -jnp.mean(critic(critic_params, s, actor(params, s)))

        td = y - np.asarray(critic(critic_p, s, a))
        critic_grads = _np(jax.grad(critic_loss)(critic_p))
        critic_new, *critic_moments = adam_step(critic_p, critic_grads, *moments[1], lrs[1], t)
        actor_grads = _np(jax.grad(actor_loss)(actor_p, critic_new))
        diagnostics = (
            float(critic_loss(critic_p)),  # the loss the critic step descended
            -float(actor_loss(actor_p, critic_new)),  # the Q the actor step ascended
        )
        actor_new, *actor_moments = adam_step(actor_p, actor_grads, *moments[0], lrs[0], t)
    track = lambda new, old: [  # noqa: E731
        (tau * nw + (1 - tau) * ow, tau * nb + (1 - tau) * ob)
        for (nw, nb), (ow, ob) in zip(new, old, strict=True)
    ]
    return (
        (actor_new, critic_new),
        (track(actor_new, actor_t), track(critic_new, critic_t)),
        (actor_moments, critic_moments),
        td,
        diagnostics,
    )


def _zeros_like(params):
    return [(np.zeros_like(w), np.zeros_like(b)) for w, b in params]


def _batch(key, terminated_fraction):
    keys = jax.random.split(key, 6)
    s = np.asarray(jax.random.uniform(keys[0], (B, S), minval=-1, maxval=1), np.float64)
    a = np.asarray(jax.random.uniform(keys[1], (B, A), minval=-1, maxval=1), np.float64)
    r = np.asarray(jax.random.normal(keys[2], (B,)), np.float64)
    s2 = np.asarray(jax.random.uniform(keys[3], (B, S), minval=-1, maxval=1), np.float64)
    done = np.asarray(jax.random.uniform(keys[4], (B,)) < terminated_fraction, np.float64)
    w = np.asarray(jax.random.uniform(keys[5], (B,), minval=0.5, maxval=1.5), np.float64)
    return s, a, r, s2, done, w


def _agent_with_distinct_targets(key):
    """Fresh networks whose targets differ from them (as after training), so that the target
    networks' role in the critic target and in the soft update is visible."""
    k_agent, k_actor, k_critic = jax.random.split(key, 3)
    agent = ddpg.init(k_agent, CONFIG, S, A)
    fan_in = ddpg.DDPGConfig(last_layer_init="fan_in")
    return agent._replace(
        actor_target=ddpg.init_actor(k_actor, fan_in, S, A),
        critic_target=ddpg.init_critic(k_critic, fan_in, S, A),
    )


#: Largest parameter difference seen, per network: the test prints it (-s) for the docstring.
WORST: dict[str, float] = {}


def _assert_close(library, reference, what, step):
    """Parameters equal to within 1% of one Adam step (``step`` = the learning rate): Adam
    divides a gradient by its own magnitude, so a gradient near Adam's epsilon turns float32
    rounding into a visible share of a step (measured: up to 0.3% of one)."""
    for i, ((lw, lb), (rw, rb)) in enumerate(zip(library, reference, strict=True)):
        for name, got, want in (("W", lw, rw), ("b", lb, rb)):
            got = np.asarray(got, np.float64)
            key = what.split(": ")[1]
            WORST[key] = max(WORST.get(key, 0.0), float(np.abs(got - want).max()) / step)
            np.testing.assert_allclose(
                got, want, rtol=0, atol=0.01 * step, err_msg=f"{what} layer {i} {name}"
            )


@pytest.mark.parametrize("terminated_fraction", [0.0, 0.5], ids=["no-terminations", "half"])
def test_three_updates_match_the_reference(terminated_fraction):
    agent = _agent_with_distinct_targets(jax.random.key(7))
    online = (_np(agent.actor), _np(agent.critic))
    targets = (_np(agent.actor_target), _np(agent.critic_target))
    moments = tuple((_zeros_like(p), _zeros_like(p)) for p in online)
    update = jax.jit(ddpg.update, static_argnums=1)
    for t in (1, 2, 3):
        batch = _batch(jax.random.key(100 + t), terminated_fraction)
        if terminated_fraction:
            assert 0 < batch[4].sum() < B
        s, a, r, s2, done, w = (jnp.asarray(x, jnp.float32) for x in batch)
        agent, info = update(agent, CONFIG, s, a, r, s2, done, w)
        online, targets, moments, td, (loss, objective) = reference_update(
            online, targets, batch, CONFIG.gamma, CONFIG.tau,
            (CONFIG.actor_lr, CONFIG.critic_lr), moments, t,
        )  # fmt: skip
        np.testing.assert_allclose(np.asarray(info.td_error), np.abs(td), rtol=1e-4, atol=1e-6)
        assert float(info.critic_loss) == pytest.approx(loss, rel=1e-4, abs=1e-7)
        assert float(info.actor_objective) == pytest.approx(objective, rel=1e-4, abs=1e-6)
        critic_step, actor_step = CONFIG.critic_lr, CONFIG.actor_lr
        _assert_close(agent.critic, online[1], f"update {t}: critic", critic_step)
        _assert_close(agent.actor, online[0], f"update {t}: actor", actor_step)
        tau = CONFIG.tau  # a target moves by τ of its network's step
        _assert_close(
            agent.critic_target, targets[1], f"update {t}: critic target", tau * critic_step
        )
        _assert_close(agent.actor_target, targets[0], f"update {t}: actor target", tau * actor_step)
    print("largest difference in steps:", WORST)


def test_td_errors_mask_terminations_and_bootstrap_truncations():
    agent = _agent_with_distinct_targets(jax.random.key(3))
    s, a, r, s2, _, _ = _batch(jax.random.key(4), 0.0)
    done = np.zeros(B)
    done[::2] = 1.0
    got = ddpg.td_errors(agent, CONFIG, *(jnp.asarray(x, jnp.float32) for x in (s, a, r, s2, done)))
    with jax.enable_x64(True):
        q = np.asarray(critic(_np(agent.critic), s, a))
        next_q = np.asarray(
            critic(_np(agent.critic_target), s2, actor(_np(agent.actor_target), s2))
        )
    expected = r + CONFIG.gamma * (1 - done) * next_q - q
    np.testing.assert_allclose(np.asarray(got), expected, rtol=1e-4, atol=1e-6)
    np.testing.assert_allclose(np.asarray(got)[::2], (r - q)[::2], rtol=1e-4, atol=1e-6)


def test_the_actor_maps_states_to_tanh_of_its_network():
    agent = ddpg.init(jax.random.key(5), ddpg.DDPGConfig(last_layer_init="fan_in"), S, A)
    s = np.asarray(jax.random.uniform(jax.random.key(6), (B, S), minval=-1, maxval=1))
    with jax.enable_x64(True):
        want = np.asarray(actor(_np(agent.actor), s.astype(np.float64)))
    got = np.asarray(ddpg.actor_apply(agent.actor, jnp.asarray(s, jnp.float32)))
    np.testing.assert_allclose(got, want, rtol=1e-5, atol=1e-6)
    assert np.abs(got).max() < 1.0 and got.std() > 0.01  # a real, unsaturated policy


# ---------------------------------------------------------------------------- the action path


def _to_unit(box, x):
    """The state box mapped to [-1, 1], written out: 2 (x - low) / (high - low) - 1."""
    low, high = np.asarray(box.low), np.asarray(box.high)
    return 2.0 * (np.asarray(x, np.float64) - low) / (high - low) - 1.0


def _from_unit(box, u):
    low, high = np.asarray(box.low), np.asarray(box.high)
    return low + (np.asarray(u, np.float64) + 1.0) * (high - low) / 2.0


@pytest.mark.parametrize("task", ["magman", "pendulum"])
def test_the_noise_free_policy_is_the_actor_between_the_task_boxes(task):
    """Physical states in, physical actions out: normalize by the state box, the actor, then
    the action box's affine image (what evaluation and ``retain rollout`` act with)."""
    params = TrainConfig(task=task).params
    dims = params.state_box.dim, params.action_box.dim
    agent = ddpg.init(jax.random.key(8), ddpg.DDPGConfig(last_layer_init="fan_in"), *dims)
    states = np.asarray(params.state_box.uniform(jax.random.key(9), (B,)), np.float64)
    with jax.enable_x64(True):
        unit = np.asarray(actor(_np(agent.actor), _to_unit(params.state_box, states)))
    want = _from_unit(params.action_box, unit)
    state = jnp.asarray(states, jnp.float32)
    got = np.asarray(training.policy(ddpg.DDPG(), params, agent.actor, state))
    np.testing.assert_allclose(got, want, rtol=1e-5, atol=1e-6 * np.ptp(want))


def _reference_rollout(config, actor_params, epsilon, noise, key):
    """One exploring episode written out: n_t from the noise process (OU or the clipped random
    walk) with ξ_t ~ N(0, I) drawn from the t-th of ``steps`` keys, a_t = clip(π(s_t) + ε n_t,
    -1, 1) in network units, the task's own transition. Returns (states, unit actions, greedy
    unit actions, final noise)."""
    params, e = config.params, config.exploration
    keys = jax.random.split(key, config.steps)
    s = np.asarray(params.task_start, np.float64)
    n = np.zeros_like(noise) if e.process == "ou" else np.asarray(noise, np.float64)
    states, actions, greedy = [], [], []
    for t in range(config.steps):
        xi = np.asarray(jax.random.normal(keys[t], n.shape, jnp.float32), np.float64)
        if e.process == "ou":
            n = n - e.theta * n * e.dt + e.sigma * np.sqrt(e.dt) * xi
        else:
            n = np.clip(n - e.walk_decay * n + e.walk_scale * xi, -1.0, 1.0)
        with jax.enable_x64(True):
            mu = np.asarray(actor(actor_params, _to_unit(params.state_box, s[None])))[0]
        a = np.clip(mu + epsilon * n, -1.0, 1.0)
        states.append(s)
        actions.append(a)
        greedy.append(mu)
        current = jnp.asarray(_from_unit(params.action_box, a), jnp.float32)
        s = np.asarray(params.transition(jnp.asarray(s, jnp.float32), current)[0], np.float64)
    return np.asarray(states), np.asarray(actions), np.asarray(greedy), n


@pytest.mark.parametrize(
    ("exploration", "episode"),
    [
        (ExplorationConfig(), 3),  # the paper: OU reset per episode, ε_3 = 0.998³
        (ExplorationConfig(process="random_walk", epsilon0=3.0), 0),  # actions clip
        (ExplorationConfig(schedule="linear", slope=0.1, floor=0.2), 9),  # at the floor
    ],
    ids=["ou", "random-walk-clipped", "linear-floor"],
)
def test_the_exploring_rollout_is_the_noise_process_added_and_clipped(exploration, episode):
    config = TrainConfig(trials=1, episodes=10, eval_every=10, steps=25, exploration=exploration)
    params = config.params
    trial = training.init_trial(config, jax.random.key(11))
    carried = jnp.asarray([0.3, -0.6, 0.9], jnp.float32)  # the last episode's final noise
    trial = trial._replace(episode=jnp.asarray(episode, jnp.int32), noise=carried)
    if exploration.schedule == "linear":
        epsilon = max(exploration.floor, exploration.epsilon0 - exploration.slope * episode)
    else:
        epsilon = exploration.epsilon0 * exploration.decay**episode
    key = jax.random.key(12)
    experiences, _, end = jax.jit(training.rollout, static_argnums=0)(config, trial, key)
    states, actions, greedy, n = _reference_rollout(
        config, _np(trial.agent.actor), epsilon, np.asarray(carried, np.float64), key
    )
    got_actions = _to_unit(params.action_box, experiences.action)
    np.testing.assert_allclose(np.asarray(experiences.state), states, rtol=1e-4, atol=1e-6)
    np.testing.assert_allclose(got_actions, actions, atol=1e-5)
    np.testing.assert_allclose(np.asarray(end), n, rtol=1e-5, atol=1e-6)
    explored = np.abs(actions - greedy).mean(axis=1)  # ‖a - π(s)‖₁ / A per step
    np.testing.assert_allclose(np.asarray(experiences.exploration), explored, atol=1e-5)
    assert explored.min() > 0.0  # every step explored
    if exploration.process == "random_walk":
        assert np.isclose(np.abs(actions), 1.0).any()  # the clip was exercised


@pytest.mark.parametrize("last", ["small", "fan_in"])
def test_initialization_is_fan_in_with_a_small_output_layer(last):
    """The paper's initialization (after Lillicrap et al.): every layer U(±1/√fan_in), the
    output layers U(±3e-3) with last_layer_init="small". The critic's second layer takes the
    first layer's features and the action. Every weight and bias lies in its bound, and the
    draws come close to it (8,000+ draws of the widest layers)."""
    config = ddpg.DDPGConfig(last_layer_init=last)
    S, A = 2, 3
    bounds = ddpg.init_bounds(config, S, A)
    out = 3e-3 if last == "small" else None
    expected_actor = (1 / np.sqrt(2), 1 / np.sqrt(50), out or 1 / np.sqrt(50))
    expected_critic = (1 / np.sqrt(2), 1 / np.sqrt(53), 1 / np.sqrt(50), out or 1 / np.sqrt(20))
    np.testing.assert_allclose(bounds.actor, expected_actor, rtol=1e-12)
    np.testing.assert_allclose(bounds.critic, expected_critic, rtol=1e-12)
    state = ddpg.init(jax.random.key(0), config, S, A)
    for params, layer_bounds in ((state.actor, bounds.actor), (state.critic, bounds.critic)):
        assert len(params) == len(layer_bounds)
        for (w, b), bound in zip(params, layer_bounds, strict=True):
            values = np.abs(np.concatenate([np.ravel(w), np.ravel(b)]))
            assert values.max() <= bound * (1 + 1e-6)
            if values.size >= 1000:
                assert values.max() >= 0.99 * bound
    assert [w.shape for w, _ in state.critic] == [(2, 50), (53, 50), (50, 20), (20, 1)]


def test_the_evaluation_is_the_noise_free_episode_from_each_start():
    """evaluate's (task, generalization) written out: the noise-free policy from the task start
    and from each generalization start for ``steps`` steps, the task's score per step averaged
    over the episode; generalization averages every generalization start. Run in x64 mode, as
    the engine runs it, where the episodes must still be float32 (found by the mutation pass:
    the starts in float64, and the generalization mean skipping its first start, survived)."""
    config = TrainConfig(trials=1, episodes=2, eval_every=1, steps=15)
    params = config.params
    agent = ddpg.init(jax.random.key(13), ddpg.DDPGConfig(last_layer_init="fan_in"), 2, 3)
    per_start = []
    for start in (params.task_start, *params.generalization_starts):
        s, scores = jnp.asarray(start, jnp.float32), []
        for _ in range(config.steps):
            with jax.enable_x64(True):
                unit = np.asarray(
                    actor(
                        _np(agent.actor),
                        _to_unit(params.state_box, np.asarray(s, np.float64)[None]),
                    )
                )[0]
            a = jnp.asarray(_from_unit(params.action_box, unit), jnp.float32)
            s2, _ = params.transition(s, a)
            scores.append(float(params.score(s, a, s2)))
            s = s2
        per_start.append(np.mean(scores))
    assert len(per_start) > 2 and np.ptp(per_start[1:]) > 0  # the starts' scores differ
    with jax.enable_x64(True):
        task, general, _ = jax.jit(training.evaluate, static_argnums=0)(config, agent.actor)
    assert task.dtype == general.dtype == np.float32
    assert float(task) == pytest.approx(per_start[0], rel=1e-4, abs=1e-6)
    assert float(general) == pytest.approx(np.mean(per_start[1:]), rel=1e-4, abs=1e-6)
