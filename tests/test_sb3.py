"""retain's SB3 buffers: SB3 conventions, retention, mixture, persistence, training."""

from __future__ import annotations

import pickle

import gymnasium as gym
import numpy as np
import pytest

pytest.importorskip("stable_baselines3", reason="the sb3 extra is not installed")

import torch
from gymnasium import spaces
from stable_baselines3 import DDPG, SAC, TD3
from stable_baselines3.common.callbacks import BaseCallback

import retain
from retain import KDE, MagmanParams, ReplayMemory
from retain.integrations.sb3 import (
    DualReplayBuffer,
    KDEReplayBuffer,
    RecordExploration,
    RetentionReplayBuffer,
    greedy_return,
    greedy_reward_per_step,
    kde_box,
    magman_kde_bounds,
)
from retain.memory.retention import RunningKDE
from retain.memory.sampling import Linear

OBS = spaces.Box(-1.0, 1.0, (2,), np.float32)
ACT = spaces.Box(-1.0, 1.0, (1,), np.float32)


def transition(t: float, n_envs: int = 1):
    """A transition whose observation encodes t, shaped as SB3 passes it."""
    obs = np.full((n_envs, 2), t, np.float32)
    return (obs, obs + 0.01, np.full((n_envs, 1), -t), np.full(n_envs, t), np.zeros(n_envs, bool))


def add(buffer, t: float, infos=None):
    obs, next_obs, action, reward, done = transition(t, buffer.n_envs)
    buffer.add(obs, next_obs, action, reward, done, infos or [{}] * buffer.n_envs)


# ------------------------------------------------------------------------ SB3 conventions


@pytest.mark.parametrize("cls", [RetentionReplayBuffer, DualReplayBuffer])
def test_samples_follow_sb3_conventions(cls):
    buffer = cls(100, OBS, ACT, device="cpu", n_envs=2, seed=0)
    for t in np.linspace(-0.9, 0.9, 30):
        add(buffer, t)
    samples = buffer.sample(16)
    assert samples.observations.shape == (16, 2) and samples.actions.shape == (16, 1)
    assert samples.next_observations.shape == (16, 2)
    assert samples.rewards.shape == (16, 1) and samples.dones.shape == (16, 1)
    assert samples.discounts is None  # no n-step returns, as SB3's ReplayBuffer
    for tensor in samples[:5]:
        assert isinstance(tensor, torch.Tensor) and tensor.device.type == "cpu"
    # Each sampled transition is one that was added: next_obs = obs + 0.01, action = -obs.
    obs = samples.observations.numpy()
    np.testing.assert_allclose(samples.next_observations.numpy(), obs + 0.01, atol=1e-6)
    np.testing.assert_allclose(samples.actions.numpy()[:, 0], -obs[:, 0], atol=1e-6)
    np.testing.assert_allclose(samples.rewards.numpy()[:, 0], obs[:, 0], atol=1e-6)


@pytest.mark.parametrize("cls", [RetentionReplayBuffer, DualReplayBuffer])
@pytest.mark.parametrize("handle", [True, False])
def test_time_limit_truncations_are_not_terminal_when_handled(cls, handle):
    buffer = cls(50, OBS, ACT, device="cpu", seed=0, handle_timeout_termination=handle)
    obs, next_obs, action, reward, _ = transition(0.5)
    buffer.add(obs, next_obs, action, reward, np.array([True]), [{"TimeLimit.truncated": True}])
    dones = buffer.sample(8).dones.numpy()
    assert np.all(dones == (0.0 if handle else 1.0))
    buffer.add(obs, next_obs, action, reward, np.array([True]), [{}])  # a real termination
    assert set(np.unique(buffer.sample(64).dones.numpy())) == ({0.0, 1.0} if handle else {1.0})


def test_kde_buffer_retains_exactly_what_the_retain_memory_retains():
    buffer = RetentionReplayBuffer(40, OBS, ACT, device="cpu", seed=3)
    reference = ReplayMemory(40, 2, 1, retention=KDE.from_box(kde_box(OBS, ACT)), seed=3)
    rng = np.random.default_rng(0)
    for _ in range(300):
        t = float(rng.uniform(-0.9, 0.9)) ** 3  # denser near 0: KDE evicts there
        add(buffer, t)
        obs, next_obs, action, reward, _ = transition(t)
        reference.add(obs[0], action[0], reward[0], next_obs[0])
    assert buffer.size() == 40 and buffer.full
    np.testing.assert_array_equal(buffer.memory.states, reference.states)
    kept = buffer.memory.states[:, 0]
    assert kept.std() > 0.4  # spread over the range, unlike the last 40 of the stream


@pytest.mark.parametrize("beta", [0.0, 0.3, 1.0])
def test_dual_buffer_mixes_with_probability_beta(beta):
    buffer = DualReplayBuffer(100, OBS, ACT, device="cpu", kde_size=50, beta=beta, seed=1)
    stream = np.round(np.random.default_rng(0).uniform(-0.9, 0.9, 1000), 6)
    for t in stream:
        add(buffer, float(t))
    kde = set(np.round(buffer.memory.states[:, 0], 6))
    fifo = set(np.round(buffer.observations[:, 0, 0], 6))  # D_π: the last 100
    only_kde, only_fifo = kde - fifo, fifo - kde
    assert len(only_kde) >= 30 and len(only_fifo) >= 80
    draws = np.round(
        np.concatenate([buffer.sample(64).observations.numpy()[:, 0] for _ in range(200)]), 6
    )
    assert set(draws) <= kde | fifo
    # Each draw is from D_U with probability beta, then uniform over D_U (and so for D_π).
    from_only_kde = np.mean([d in only_kde for d in draws])
    from_only_fifo = np.mean([d in only_fifo for d in draws])
    assert from_only_kde == pytest.approx(beta * len(only_kde) / len(kde), abs=0.02)
    assert from_only_fifo == pytest.approx((1 - beta) * len(only_fifo) / len(fifo), abs=0.02)


def test_dual_buffer_draws_each_elements_memory_with_retains_mixture():
    from retain.memory.mixture import draw_sources

    buffer = DualReplayBuffer(100, OBS, ACT, device="cpu", kde_size=50, beta=0.4, seed=5)
    for t in np.round(np.random.default_rng(1).uniform(-0.9, 0.9, 1000), 6):
        add(buffer, float(t))
    kde = set(np.round(buffer.memory.states[:, 0], 6))
    fifo = set(np.round(buffer.observations[:, 0, 0], 6))
    for count in range(3):
        source = draw_sources((100, 50), (0.6, 0.4), 5, count, 64)
        drawn = np.round(buffer.sample(64).observations.numpy()[:, 0], 6)
        # element b from D_U exactly where retain's mixture says so, in the order drawn
        assert all(d in (kde if s else fifo) for d, s in zip(drawn, source, strict=True))
        assert {d for d, s in zip(drawn, source, strict=True) if s} - fifo
        assert {d for d, s in zip(drawn, source, strict=True) if not s} - kde


def test_kde_replay_buffer_is_a_deprecated_name_of_the_retention_buffer():
    with pytest.warns(DeprecationWarning, match="RetentionReplayBuffer"):
        old = KDEReplayBuffer(40, OBS, ACT, device="cpu", seed=3)
    new = RetentionReplayBuffer(40, OBS, ACT, device="cpu", seed=3)
    assert isinstance(old, RetentionReplayBuffer)
    for t in np.linspace(-0.9, 0.9, 120):
        add(old, float(t))
        add(new, float(t))
    np.testing.assert_array_equal(old.memory.states, new.memory.states)


def test_dual_buffer_beta_schedule_follows_environment_steps():
    buffer = DualReplayBuffer(
        100, OBS, ACT, device="cpu", beta=Linear(start=0.0, end=1.0, steps=10), seed=0
    )
    betas = []
    for t in range(12):
        add(buffer, t / 20)
        betas.append(buffer.current_beta())
    np.testing.assert_allclose(betas[:10], np.arange(1, 11) / 10, atol=1e-6)
    assert betas[-1] == 1.0


# ------------------------------------------------------------------------ randomness


@pytest.mark.parametrize("cls", [RetentionReplayBuffer, DualReplayBuffer])
def test_same_seed_same_samples_and_default_seed_follows_sb3(cls):
    def draws(seed=None, space_seed=None):
        act = spaces.Box(-1.0, 1.0, (1,), np.float32)
        if space_seed is not None:
            act.seed(space_seed)
        buffer = cls(30, OBS, act, device="cpu", seed=seed)
        for t in np.linspace(-0.9, 0.9, 50):
            add(buffer, float(t))
        return np.concatenate([buffer.sample(8).observations.numpy() for _ in range(5)])

    np.testing.assert_array_equal(draws(seed=4), draws(seed=4))
    assert not np.array_equal(draws(seed=4), draws(seed=5))
    np.testing.assert_array_equal(draws(space_seed=7), draws(space_seed=7))
    assert not np.array_equal(draws(space_seed=7), draws(space_seed=8))


def test_default_seed_leaves_the_action_space_stream_untouched():
    act = spaces.Box(-1.0, 1.0, (1,), np.float32)
    act.seed(0)
    DualReplayBuffer(10, OBS, act, device="cpu")
    fresh = spaces.Box(-1.0, 1.0, (1,), np.float32)
    fresh.seed(0)
    np.testing.assert_array_equal(act.sample(), fresh.sample())


# ------------------------------------------------------------------------ bad input


@pytest.mark.parametrize("cls", [RetentionReplayBuffer, DualReplayBuffer])
@pytest.mark.parametrize(
    ("change", "message"),
    [
        (lambda a: {**a, "obs": np.full((1, 2), np.nan)}, "finite"),
        (lambda a: {**a, "obs": np.zeros((1, 3))}, "obs must have shape"),
        (lambda a: {**a, "next_obs": np.zeros((2, 1))}, "next_obs must have shape"),
        (lambda a: {**a, "action": np.zeros((1, 2))}, "action must hold"),
        (lambda a: {**a, "reward": np.array([np.inf])}, "finite"),
        (lambda a: {**a, "infos": [{}, {}]}, "one dict per env"),
    ],
)
def test_bad_transitions_are_refused_and_change_nothing(cls, change, message):
    buffer = cls(20, OBS, ACT, device="cpu", seed=0)
    for t in np.linspace(-0.5, 0.5, 5):
        add(buffer, float(t))
    before = pickle.dumps(buffer)
    obs, next_obs, action, reward, done = transition(0.1)
    args = {"obs": obs, "next_obs": next_obs, "action": action, "reward": reward, "done": done}
    args["infos"] = [{}]
    with pytest.raises(ValueError, match=message):
        buffer.add(**change(args))
    after = pickle.loads(before)
    assert buffer.size() == after.size() and buffer.pos == after.pos
    np.testing.assert_array_equal(buffer.memory.states, after.memory.states)
    for name in ("observations", "next_observations", "actions", "rewards", "dones"):
        np.testing.assert_array_equal(getattr(buffer, name), getattr(after, name), err_msg=name)


def test_bad_options_get_clear_errors():
    unbounded = spaces.Box(-np.inf, np.inf, (2,), np.float32)
    with pytest.raises(ValueError, match=r"dimension\(s\) \[0, 1\] are unbounded"):
        kde_box(unbounded, ACT)
    # without bounds, the buffer normalizes by the running range of what it has seen
    assert isinstance(
        RetentionReplayBuffer(10, unbounded, ACT, device="cpu").memory.retention, RunningKDE
    )
    fixed = RetentionReplayBuffer(
        10, unbounded, ACT, device="cpu", low=[-5, -5, -1], high=[5, 5, 1]
    )
    assert isinstance(fixed.memory.retention, KDE)
    with pytest.raises(ValueError, match="KDE low must have 3 values"):
        RetentionReplayBuffer(10, OBS, ACT, device="cpu", low=[0, 0], high=[1, 1, 1])
    with pytest.raises(ValueError, match="Box observation space"):
        RetentionReplayBuffer(10, spaces.Discrete(3), ACT, device="cpu")
    with pytest.raises(ValueError, match="optimize_memory_usage"):
        DualReplayBuffer(10, OBS, ACT, device="cpu", optimize_memory_usage=True)
    with pytest.raises(ValueError, match="beta"):
        DualReplayBuffer(10, OBS, ACT, device="cpu", beta=1.5)
    with pytest.raises(ValueError, match="kde_size"):
        DualReplayBuffer(10, OBS, ACT, device="cpu", kde_size=0)
    for cls in (RetentionReplayBuffer, DualReplayBuffer):
        with pytest.raises(ValueError, match="seed"):
            cls(10, OBS, ACT, device="cpu", seed=-1)
    with pytest.raises(ValueError, match="TD errors"):
        RetentionReplayBuffer(10, OBS, ACT, device="cpu", retention=retain.TDE())
    with pytest.raises(ValueError, match="TD errors"):
        RetentionReplayBuffer(10, OBS, ACT, device="cpu", retention=retain.memory.StochasticTDE())
    expl = RetentionReplayBuffer(10, OBS, ACT, device="cpu", retention=retain.memory.Expl())
    with pytest.raises(ValueError, match="callback=RecordExploration"):
        add(expl, 0.1)  # Expl needs each step's exploration effect
    assert expl.size() == 0
    with pytest.raises(ValueError, match="empty"):
        DualReplayBuffer(10, OBS, ACT, device="cpu").sample(4)
    with pytest.raises(ValueError, match="n_steps"):
        RetentionReplayBuffer(10, OBS, ACT, device="cpu", n_steps=0)
    with pytest.raises(ValueError, match="gamma"):
        DualReplayBuffer(10, OBS, ACT, device="cpu", n_steps=3, gamma=1.5)


# ------------------------------------------------------------------------ with SB3 models


def magman(**kwargs):
    return gym.make(retain.ENV_ID, **kwargs)


def small() -> dict:
    return {"net_arch": [32, 32]}  # a fresh dict each time: SB3's SAC adds keys to it


@pytest.mark.parametrize("algorithm", [DDPG, TD3, SAC])
def test_works_as_replay_buffer_class_for_ddpg_td3_sac(algorithm, tmp_path):
    model = algorithm(
        "MlpPolicy",
        magman(max_steps=50),
        buffer_size=500,
        learning_starts=50,
        batch_size=32,
        policy_kwargs=small(),
        replay_buffer_class=DualReplayBuffer,
        replay_buffer_kwargs={"kde_size": 100, **magman_kde_bounds()},
        seed=0,
        device="cpu",
    )
    model.learn(200)
    assert isinstance(model.replay_buffer, DualReplayBuffer)
    assert model.replay_buffer.size() == 200 and len(model.replay_buffer.memory) == 100
    # save_replay_buffer / load_replay_buffer keep both memories and the random streams.
    model.save_replay_buffer(tmp_path / "buffer.pkl")
    expected = model.replay_buffer.sample(32)
    model.load_replay_buffer(tmp_path / "buffer.pkl")
    restored = model.replay_buffer.sample(32)
    for a, b in zip(expected[:5], restored[:5], strict=True):
        torch.testing.assert_close(a, b, rtol=0, atol=0)
    model.learn(20, reset_num_timesteps=False)


class EvaluateEvery(BaseCallback):
    """Mean reward per step of a deterministic episode from the task start, every n steps."""

    def __init__(self, every: int) -> None:
        super().__init__()
        self.every, self.curve = every, []

    def _on_step(self) -> bool:
        if self.num_timesteps % self.every == 0:
            self.curve.append(greedy_reward_per_step(self.model))
        return True


def learning_curve(buffer_class, kwargs, steps=5000, seed=0):
    model = TD3(
        "MlpPolicy",
        magman(),
        buffer_size=steps,
        learning_starts=200,
        batch_size=64,
        policy_kwargs={"net_arch": [64, 64]},
        replay_buffer_class=buffer_class,
        replay_buffer_kwargs=kwargs,
        seed=seed,
        device="cpu",
    )
    callback = EvaluateEvery(1000)
    model.learn(steps, callback=callback)
    return model, np.array(callback.curve)


@pytest.mark.slow
def test_td3_with_dual_buffer_trains_on_magman_for_5000_steps():
    # The README one-liner: no bounds, so the KDE normalizes by the running range (RunningKDE).
    # Against SB3's own buffer, same seed and steps: benchmarks/sb3_learning.py (a figure, not
    # a test: docs/integrations.md has its numbers).
    model, curve = learning_curve(DualReplayBuffer, {"kde_size": 2000, "beta": 0.25})
    assert model.num_timesteps == 5000
    assert model.replay_buffer.size() == 5000 and len(model.replay_buffer.memory) == 2000
    print(f"TD3 + DualReplayBuffer, reward/step every 1000 steps: {np.round(curve, 3)}")
    assert curve.shape == (5,) and np.all(np.isfinite(curve))
    assert curve[-1] > -3.0, curve  # a still-untrained policy scores about -3.5 per step
    assert curve[-1] > curve[0] - 0.1, curve  # the mixture does not undo what was learned
    # D_U spreads over the state space more than the last 2000 experiences (D_π's window) do.
    buffer, params = model.replay_buffer, MagmanParams()
    recent = buffer.observations[buffer.pos - 2000 : buffer.pos, 0] if buffer.pos >= 2000 else None
    recent = buffer.observations[-2000:, 0] if recent is None else recent
    box = params.state_box
    kde_coverage = retain.memory.coverage(buffer.memory.states, box)
    fifo_coverage = retain.memory.coverage(recent, box)
    print(f"coverage of the (y, ydot) grid: D_U {kde_coverage:.3f}, last 2000 {fifo_coverage:.3f}")
    assert kde_coverage > fifo_coverage


@pytest.mark.parametrize("cls", [RetentionReplayBuffer, DualReplayBuffer])
def test_reset_empties_the_buffer(cls):
    buffer = cls(20, OBS, ACT, device="cpu", seed=0)
    for t in np.linspace(-0.5, 0.5, 30):
        add(buffer, float(t))
    buffer.reset()
    assert buffer.size() == 0 and len(buffer.memory) == 0 and not buffer.full
    add(buffer, 0.25)
    assert buffer.size() == 1
    np.testing.assert_allclose(buffer.sample(4).observations.numpy(), 0.25)


# ------------------------------------------------------------------------ n-step returns


def n_step_stream(steps: int, n_envs: int, seed: int):
    """SB3-shaped transitions with terminations and time-limit truncations in every env."""
    rng = np.random.default_rng(seed)
    for t in range(steps):
        obs = rng.uniform(-1, 1, (n_envs, 2)).astype(np.float32)
        next_obs = rng.uniform(-1, 1, (n_envs, 2)).astype(np.float32)
        action = rng.uniform(-1, 1, (n_envs, 1)).astype(np.float32)
        reward = rng.normal(size=n_envs).astype(np.float32)
        terminal = rng.random(n_envs) < 0.08
        timeout = ~terminal & (rng.random(n_envs) < 0.08)
        infos = [{"TimeLimit.truncated": bool(x)} for x in timeout]
        yield t, obs, next_obs, action, reward, terminal | timeout, infos


def sb3_n_step_samples(sb3, rows: np.ndarray, envs: np.ndarray) -> list[np.ndarray]:
    """SB3's n-step samples of (row, env) pairs; SB3 draws the env of each row from numpy's
    global generator, so the draw is replaced by the given envs for this one call."""
    original = np.random.randint
    np.random.randint = lambda *a, size=None: envs
    try:
        samples = sb3._get_samples(rows)
    finally:
        np.random.randint = original
    fields = ("observations", "actions", "next_observations", "dones", "rewards", "discounts")
    return [getattr(samples, f).numpy() for f in fields]


def sb3_n_step_buffer(rows: int, n_envs: int, handle: bool = True):
    from stable_baselines3.common.buffers import NStepReplayBuffer

    # SB3 divides buffer_size by n_envs
    return NStepReplayBuffer(
        rows * n_envs, OBS, ACT, "cpu", n_envs, handle_timeout_termination=handle,
        n_steps=3, gamma=0.9,
    )  # fmt: skip


@pytest.mark.parametrize("handle", [True, False])
@pytest.mark.parametrize("n_envs", [1, 3])
def test_n_step_kde_buffer_stores_exactly_sb3s_n_step_transitions(n_envs, handle):
    steps = 120
    sb3 = sb3_n_step_buffer(steps, n_envs, handle)
    ours = RetentionReplayBuffer(
        steps * n_envs, OBS, ACT, "cpu", n_envs, handle_timeout_termination=handle,
        retention=retain.FIFO(), n_steps=3, gamma=0.9, seed=0,
    )  # fmt: skip
    for _, *transition in n_step_stream(steps, n_envs, seed=0):
        sb3.add(*transition)
        ours.add(*transition)
    rows = np.repeat(np.arange(steps), n_envs)
    envs = np.tile(np.arange(n_envs), steps)
    theirs = np.concatenate(sb3_n_step_samples(sb3, rows, envs), axis=1)
    # A step enters the memory once its window is complete: all but the last n - 1 steps of
    # an env whose episode has not ended; SB3 samples those with windows cut at its newest step.
    memory, part = ours.memory, ours.part
    part.write_arrays()
    discounts = 0.9 ** part.lengths[: len(memory)].astype(np.float32)
    stored = np.concatenate(
        [memory.states, memory.actions, memory.next_states, memory.terminated[:, None],
         memory.rewards[:, None], discounts[:, None]],
        axis=1,
    )  # fmt: skip
    pending = [len(window) for window in part.windows.pending]
    assert len(memory) == steps * n_envs - sum(pending) and max(pending) <= 2
    complete = np.ones(len(rows), bool)
    for env, count in enumerate(pending):
        complete[(envs == env) & (rows >= steps - count)] = False
    order = lambda a: a[np.lexsort(a[:, :2].T)]  # noqa: E731 - observations are unique
    np.testing.assert_array_equal(order(stored), order(theirs[complete]))
    # Episode ends cut some windows short (γ or γ^2), others are full (γ^3).
    assert set(part.lengths[: len(memory)].tolist()) == {1, 2, 3} and memory.terminated.any()


@pytest.mark.parametrize("n_envs", [1, 3])
def test_n_step_dual_buffer_fifo_part_gives_sb3s_targets(n_envs):
    sb3 = sb3_n_step_buffer(64, n_envs)
    dual = DualReplayBuffer(64 * n_envs, OBS, ACT, "cpu", n_envs, n_steps=3, gamma=0.9, seed=0)
    for _, *transition in n_step_stream(100, n_envs, seed=1):  # 100 steps wrap 64 rows
        sb3.add(*transition)
        dual.add(*transition)
    assert dual.full and dual.pos == 36
    rows = np.repeat(np.arange(64), n_envs)
    envs = np.tile(np.arange(n_envs), 64)
    theirs = sb3_n_step_samples(sb3, rows, envs)
    ours = dual.n_step_arrays(rows, envs)
    names = ("observations", "actions", "next_observations", "dones", "rewards", "discounts")
    for name, mine, sb3s in zip(names, ours, theirs, strict=True):
        np.testing.assert_array_equal(mine, sb3s, err_msg=name)
    # Samples carry the discounts, from both memories, and SB3's algorithms read them.
    batch = dual.sample(256)
    assert batch.discounts.shape == (256, 1)
    assert set(np.round(batch.discounts.numpy().ravel().tolist(), 5)) == {0.9, 0.81, 0.729}


@pytest.mark.parametrize("cls", [RetentionReplayBuffer, DualReplayBuffer])
def test_n_step_buffers_train_td3_without_bounds_and_save_mid_window(cls, tmp_path):
    model = TD3(
        "MlpPolicy",
        magman(max_steps=50),
        buffer_size=300,
        learning_starts=50,
        batch_size=32,
        policy_kwargs=small(),
        replay_buffer_class=cls,
        replay_buffer_kwargs={"n_steps": 3, "gamma": 0.99},  # SB3 passes its n_steps only here
        seed=0,
        device="cpu",
    )
    model.learn(151)  # 151 steps: windows are pending when the buffer is saved
    buffer = model.replay_buffer
    assert isinstance(buffer.memory.retention, RunningKDE)  # Magman's velocity is unbounded
    assert any(
        buffer.part.windows.pending if cls is RetentionReplayBuffer else buffer.kde.windows.pending
    )
    model.save_replay_buffer(tmp_path / "buffer.pkl")
    expected = buffer.sample(64)
    assert expected.discounts is not None and expected.discounts.shape == (64, 1)
    assert torch.all(expected.discounts <= 0.99) and torch.any(expected.discounts < 0.98)
    model.load_replay_buffer(tmp_path / "buffer.pkl")
    restored = model.replay_buffer.sample(64)
    for a, b in zip(expected, restored, strict=True):
        torch.testing.assert_close(a, b, rtol=0, atol=0)
    model.learn(20, reset_num_timesteps=False)


def test_one_step_buffers_give_no_discounts():
    for cls in (RetentionReplayBuffer, DualReplayBuffer):
        buffer = cls(20, OBS, ACT, device="cpu", seed=0)
        for t in np.linspace(-0.5, 0.5, 5):
            add(buffer, float(t))
        assert buffer.sample(4).discounts is None  # SB3 then uses its own gamma


def test_bound_free_one_liner_on_an_unbounded_observation_env():
    from gymnasium.utils.env_checker import check_env

    env = retain.envs.UnboundedObservation(gym.make("Pendulum-v1"))
    check_env(env, skip_render_check=True)
    assert np.all(np.isinf(env.observation_space.low)) and np.all(
        np.isinf(env.observation_space.high)
    )
    model = SAC(
        "MlpPolicy",
        env,
        buffer_size=2000,
        learning_starts=100,
        batch_size=32,
        policy_kwargs=small(),
        replay_buffer_class=DualReplayBuffer,
        replay_buffer_kwargs={"kde_size": 200, "beta": 0.25},  # the README one-liner, no bounds
        seed=0,
        device="cpu",
    )
    model.learn(1000)
    buffer = model.replay_buffer
    assert isinstance(buffer.memory.retention, RunningKDE) and len(buffer.memory) == 200
    score = greedy_return(model, gym.make("Pendulum-v1"), episodes=2)
    assert -2000 < score < 0 and score == greedy_return(model, gym.make("Pendulum-v1"), 2)

    # Under the running range it ended with, D_U is spread more evenly (lower mean eq. 7
    # density) than the newest 200 steps (what D_π's newest part holds) and covers more of the
    # (angle, angular velocity) plane.
    aux = buffer.memory.memory_state.aux
    low, high = np.asarray(aux.low, np.float64), np.asarray(aux.high, np.float64)

    def mean_density(points):
        z = 2 * (points - low) / (high - low) - 1
        return np.exp(-((z[:, None] - z[None]) ** 2).sum(-1) * 10 / 2).mean()

    def plane(obs):
        return np.stack([np.arctan2(obs[:, 1], obs[:, 0]), obs[:, 2]], axis=1)

    recent = np.concatenate([buffer.observations[800:1000, 0], buffer.actions[800:1000, 0]], 1)
    retained = np.concatenate([buffer.memory.states, buffer.memory.actions], 1)
    box = ((-np.pi, -8.0), (np.pi, 8.0))
    print(
        f"mean density: D_U {mean_density(retained):.4f}, last 200 {mean_density(recent):.4f}; "
        f"coverage of (angle, velocity): D_U {retain.memory.coverage(plane(retained), box):.3f}, "
        f"last 200 {retain.memory.coverage(plane(recent), box):.3f}"
    )
    # the same normalization as the memory's own densities (their mean is the matrix's mean)
    np.testing.assert_allclose(buffer.memory.densities.mean(), mean_density(retained), rtol=1e-4)
    health = buffer.memory.kernel_health  # the buffer's diagnostic: 4-D, C = 10, not degenerate
    print(f"D_U kernel: {health.describe()}")
    assert health == retain.memory.kernel_health(buffer.memory.densities, C=10.0)
    assert not health.degenerate
    assert mean_density(retained) < mean_density(recent)
    assert retain.memory.coverage(plane(retained), box) > retain.memory.coverage(plane(recent), box)


def test_expl_retention_with_sb3_keeps_the_exploratory_actions():
    model = TD3(
        "MlpPolicy",
        magman(max_steps=50),
        buffer_size=100,
        learning_starts=50,
        batch_size=32,
        policy_kwargs=small(),
        replay_buffer_class=RetentionReplayBuffer,
        replay_buffer_kwargs={"retention": retain.memory.Expl(1.2, 50)},
        action_noise=None,
        seed=0,
        device="cpu",
    )
    seen = []

    class Spy(BaseCallback):
        def _on_step(self) -> bool:
            seen.append(self.model.replay_buffer._exploration.copy())
            return True

    model.learn(400, callback=[RecordExploration(), Spy()])
    stream = np.concatenate(seen)
    kept = np.asarray(model.replay_buffer.memory.memory_state.storage.exploration)
    assert stream.shape == (400,) and np.all(stream >= 0) and len(kept) == 100
    # the first 50 steps are random actions (large effects), then the policy's own (0: TD3
    # without action noise). Expl overwrites the least exploratory first: of the 50 random
    # ones, FIFO would keep none after 300 more writes, uniform overwrites 50 · 0.99^300 ≈ 2.5
    assert np.all(stream[60:] < 1e-6) and stream[:50].mean() > 0.1
    assert np.sum(kept > 0.01) >= 20
    with pytest.raises(ValueError, match="needs retain's RetentionReplayBuffer"):
        TD3("MlpPolicy", magman(max_steps=50), learning_starts=10, seed=0, device="cpu").learn(
            20, callback=RecordExploration()
        )
