"""SB3's replay-buffer contract, for both of retain's SB3 buffers: the arrays SB3's helpers and
users read (``observations`` ... ``timeouts``, ``pos``, ``full``) with SB3's shapes and dtypes,
kept in step with the slots retention chose; samples in those dtypes, normalized through
``VecNormalize``, on the buffer's device; Discrete actions refused. Written against SB3's own
``ReplayBuffer`` as the reference."""

from __future__ import annotations

import pickle

import numpy as np
import pytest

pytest.importorskip("stable_baselines3", reason="the sb3 extra is not installed")

import gymnasium as gym
import torch
from gymnasium import spaces
from stable_baselines3 import TD3
from stable_baselines3.common.buffers import ReplayBuffer
from stable_baselines3.common.vec_env import DummyVecEnv, VecNormalize

import retain
from retain.integrations.sb3 import DualReplayBuffer, RetentionReplayBuffer
from retain.integrations.sb3.buffers import _Memory

OBS_DTYPES = [
    np.uint8, np.int8, np.uint16, np.int16, np.uint32, np.int32, np.uint64, np.int64,
    np.float16, np.float32, np.float64,
]  # fmt: skip
ACTIONS = {
    "float32": spaces.Box(-1.0, 1.0, (2,), np.float32),
    "float64": spaces.Box(-1.0, 1.0, (2,), np.float64),
}
ARRAYS = ("observations", "next_observations", "actions", "rewards", "dones", "timeouts")


def stream(obs_space: spaces.Box, action_space: spaces.Box, n_envs: int, steps: int, seed: int):
    """(obs, next_obs, action, reward, done, infos) as SB3 passes them, with terminations and
    time-limit truncations; observations drawn from the space, in its dtype."""
    obs_space, action_space = (
        spaces.Box(s.low, s.high, s.shape, s.dtype, seed=seed + i)
        for i, s in enumerate((obs_space, action_space))
    )
    rng = np.random.default_rng(seed)
    for _ in range(steps):
        obs = np.stack([obs_space.sample() for _ in range(n_envs)])
        next_obs = np.stack([obs_space.sample() for _ in range(n_envs)])
        action = np.stack([action_space.sample() for _ in range(n_envs)])
        reward = rng.normal(size=n_envs).astype(np.float32)
        done = rng.random(n_envs) < 0.15
        infos = [{"TimeLimit.truncated": bool(d and rng.random() < 0.5)} for d in done]
        yield obs, next_obs, action, reward, done, infos


def filled(cls, obs_space, action_space, n_envs=2, steps=40, size=30, device="cpu", **kwargs):
    """A buffer of ``cls`` and SB3's own ReplayBuffer fed the same stream (past capacity)."""
    ours = cls(size, obs_space, action_space, device, n_envs, seed=0, **kwargs)
    sb3 = ReplayBuffer(size, obs_space, action_space, device, n_envs)
    for step in stream(obs_space, action_space, n_envs, steps, seed=1):
        ours.add(*step)
        sb3.add(*step)
    return ours, sb3


# ------------------------------------------------------------------------ arrays and dtypes


@pytest.mark.parametrize("action", sorted(ACTIONS))
@pytest.mark.parametrize("obs_dtype", OBS_DTYPES, ids=lambda d: np.dtype(d).name)
@pytest.mark.parametrize("cls", [RetentionReplayBuffer, DualReplayBuffer])
def test_arrays_and_samples_have_sb3s_shapes_and_dtypes(cls, obs_dtype, action):
    obs_space = spaces.Box(0, 100, (3,), obs_dtype)
    ours, sb3 = filled(cls, obs_space, ACTIONS[action])  # D_U: kde_size 30 too
    arrays = [ours] if cls is RetentionReplayBuffer else [ours, ours.kde]
    for holder in arrays:
        for name in ARRAYS:
            mine, theirs = getattr(holder, name), getattr(sb3, name)
            assert mine.shape == theirs.shape == (15, 2, *theirs.shape[2:]), name
            assert mine.dtype == theirs.dtype, name
    assert ours.observations.dtype == obs_dtype
    assert ours.actions.dtype == np.float32  # SB3 casts float64 actions (its GH#1145)
    # Full; KDE's pos restarts at row 0 (retention picks the slots), D_π's is SB3's.
    pos = 0 if cls is RetentionReplayBuffer else sb3.pos
    assert (ours.buffer_size, ours.full, ours.pos) == (sb3.buffer_size, True, pos)
    samples, theirs = ours.sample(64), sb3.sample(64)
    for field in ("observations", "actions", "next_observations", "dones", "rewards"):
        mine, reference = getattr(samples, field), getattr(theirs, field)
        assert mine.dtype == reference.dtype and mine.shape == reference.shape, field
    assert samples.observations.numpy().dtype == obs_dtype


@pytest.mark.parametrize("n_steps", [1, 3])
def test_arrays_hold_each_slots_experience_as_given(n_steps):
    """Every slot the memory retains is the same experience in SB3's arrays, unconverted
    (uint8 images here), also when one batch writes a slot twice or drops experiences."""
    obs_space = spaces.Box(0, 255, (2, 3), np.uint8)
    action_space = ACTIONS["float32"]
    buffer = RetentionReplayBuffer(
        8, obs_space, action_space, "cpu", 4, seed=0, n_steps=n_steps, gamma=0.9
    )
    offered, repeated = [], 0
    original = buffer.memory.add_batch

    def spy(*args, **kwargs):
        slots = np.asarray(original(*args, **kwargs))
        nonlocal repeated
        kept = slots[slots >= 0]
        repeated += len(kept) - len(np.unique(kept))
        offered.append(slots)
        return slots

    buffer.part.memory.add_batch = spy
    for step in stream(obs_space, action_space, 4, 200, seed=2):
        buffer.add(*step)
    assert repeated > 0  # KDE overwrote a slot it had written in the same batch
    memory = buffer.memory
    assert buffer.full and len(memory) == memory.capacity == 8
    flat = {name: getattr(buffer, name).reshape(8, -1) for name in ARRAYS}
    np.testing.assert_array_equal(flat["observations"].astype(np.float32), memory.states)
    np.testing.assert_array_equal(flat["next_observations"].astype(np.float32), memory.next_states)
    np.testing.assert_array_equal(flat["actions"], memory.actions)
    np.testing.assert_array_equal(flat["rewards"][:, 0], memory.rewards)
    terminal = flat["dones"][:, 0] * (1 - flat["timeouts"][:, 0])
    np.testing.assert_array_equal(terminal, memory.terminated)
    # A sample is read from the arrays: the observations are SB3's uint8 images.
    samples = buffer.sample(32)
    assert samples.observations.dtype == torch.uint8 and samples.observations.shape == (32, 2, 3)
    images = {o.tobytes() for o in buffer.observations.reshape(8, 2, 3)}
    assert {o.tobytes() for o in samples.observations.numpy()} <= images
    assert (samples.discounts is None) == (n_steps == 1)


def test_pos_and_full_describe_the_filled_rows_as_sb3s_do():
    obs_space, action_space = spaces.Box(-1, 1, (2,), np.float32), ACTIONS["float32"]
    buffer = RetentionReplayBuffer(10, obs_space, action_space, "cpu", 3, seed=0)
    assert buffer.buffer_size == 3 and buffer.memory.capacity == 9  # SB3's 10 // 3 rows
    for count, step in enumerate(stream(obs_space, action_space, 3, 5, seed=0), 1):
        buffer.add(*step)
        assert buffer.full == (count >= 3) and buffer.pos == (0 if count >= 3 else count)
        assert buffer.size() == min(3 * count, 9)
    buffer.reset()
    assert (buffer.pos, buffer.full, buffer.size()) == (0, False, 0)
    assert not buffer.observations.any() and buffer.observations.dtype == np.float32


def test_dual_buffers_fifo_arrays_are_sb3s_own():
    obs_space = spaces.Box(0, 100, (3,), np.int16)
    ours, sb3 = filled(DualReplayBuffer, obs_space, ACTIONS["float64"], n_envs=3, steps=25)
    for name in ARRAYS:
        np.testing.assert_array_equal(getattr(ours, name), getattr(sb3, name), err_msg=name)
    assert (ours.pos, ours.full) == (sb3.pos, sb3.full)


@pytest.mark.parametrize("cls", [RetentionReplayBuffer, DualReplayBuffer])
def test_observations_an_integer_space_cannot_hold_are_refused_and_change_nothing(cls):
    obs_space = spaces.Box(0, 100, (3,), np.uint8)
    buffer = cls(20, obs_space, ACTIONS["float32"], "cpu", 1, seed=0)
    steps = list(stream(obs_space, ACTIONS["float32"], 1, 6, seed=0))
    for step in steps[:5]:
        buffer.add(*step)
    before = pickle.dumps(buffer)
    obs, next_obs, action, reward, done, infos = steps[5]
    for bad in (obs + 0.5, obs.astype(np.int64) - 300):
        with pytest.raises(ValueError, match="obs holds values a uint8 observation space"):
            buffer.add(bad, next_obs, action, reward, done, infos)
    after = pickle.loads(before)
    for name in ARRAYS:
        np.testing.assert_array_equal(getattr(buffer, name), getattr(after, name), err_msg=name)
    assert (buffer.size(), buffer.pos) == (after.size(), after.pos)
    buffer.add(obs.astype(np.float64), next_obs, action, reward, done, infos)  # whole numbers


@pytest.mark.parametrize("cls", [RetentionReplayBuffer, DualReplayBuffer])
def test_discrete_actions_are_refused(cls):
    with pytest.raises(ValueError, match="need a Box action space, got Discrete"):
        cls(10, spaces.Box(-1, 1, (2,), np.float32), spaces.Discrete(4), "cpu")


# ------------------------------------------------------------------------ normalization, device


@pytest.mark.parametrize("cls", [RetentionReplayBuffer, DualReplayBuffer])
def test_samples_are_normalized_through_vec_normalize(cls):
    """SB3 stores raw observations and rewards and normalizes at sampling time with the
    VecNormalize statistics of that moment."""
    env = VecNormalize(DummyVecEnv([lambda: gym.make("Pendulum-v1")]), gamma=0.9)
    env.seed(0)
    env.action_space.seed(0)
    buffer = cls(500, env.observation_space, env.action_space, "cpu", 1, seed=0)
    twin = cls(500, env.observation_space, env.action_space, "cpu", 1, seed=0)
    env.reset()
    obs = env.get_original_obs()
    for _ in range(400):
        action = np.array([env.action_space.sample()])
        _, _, done, infos = env.step(action)
        next_obs, reward = env.get_original_obs(), env.get_original_reward()
        for b in (buffer, twin):
            b.add(obs, next_obs, action, reward, done, infos)
        obs = next_obs
    normalized, raw = buffer.sample(256, env=env), twin.sample(256)
    np.testing.assert_allclose(
        normalized.observations.numpy(), env.normalize_obs(raw.observations.numpy()), rtol=1e-6
    )
    np.testing.assert_allclose(
        normalized.rewards.numpy(), env.normalize_reward(raw.rewards.numpy()), rtol=1e-6
    )
    # Pendulum's cos θ, sin θ, θ̇ have nonzero means and spreads far from 1 before normalizing.
    assert np.all(np.abs(normalized.observations.numpy().mean(0)) < 0.5)
    assert np.all(np.abs(normalized.observations.numpy().std(0) - 1) < 0.5)


@pytest.mark.parametrize("device", ["cpu", "auto", "cuda"])
@pytest.mark.parametrize("cls", [RetentionReplayBuffer, DualReplayBuffer])
def test_samples_are_tensors_on_the_buffers_device(cls, device):
    if device == "cuda" and not torch.cuda.is_available():
        pytest.skip("no CUDA device")
    obs_space = spaces.Box(0, 255, (4,), np.uint8)
    buffer, _ = filled(cls, obs_space, ACTIONS["float32"], steps=20, device=device, n_steps=2)
    expected = "cuda" if torch.cuda.is_available() and device != "cpu" else "cpu"
    for tensor in buffer.sample(16):
        assert isinstance(tensor, torch.Tensor) and tensor.device.type == expected


# ------------------------------------------------------------------------ persistence, training


@pytest.mark.parametrize("cls", [RetentionReplayBuffer, DualReplayBuffer])
def test_arrays_and_dtypes_survive_pickling(cls):
    obs_space = spaces.Box(0, 255, (2, 2), np.uint8)
    buffer, _ = filled(cls, obs_space, ACTIONS["float32"], n_steps=3)
    restored = pickle.loads(pickle.dumps(buffer))
    holders = [(buffer, restored)] + (
        [(buffer.kde, restored.kde)] if cls is DualReplayBuffer else []
    )
    for mine, theirs in holders:
        for name in ARRAYS:
            np.testing.assert_array_equal(getattr(mine, name), getattr(theirs, name))
            assert getattr(mine, name).dtype == getattr(theirs, name).dtype
    for a, b in zip(buffer.sample(32), restored.sample(32), strict=True):
        torch.testing.assert_close(a, b, rtol=0, atol=0)


def test_a_memory_pickled_before_the_arrays_gets_them_from_its_features():
    obs_space = spaces.Box(-1, 1, (2,), np.float32)
    buffer, _ = filled(RetentionReplayBuffer, obs_space, ACTIONS["float32"], n_steps=3)
    state = buffer.part.__getstate__()
    old = {k: v for k, v in state.items() if k not in (*ARRAYS, "rows", "_unwritten")}
    old["_unplaced"] = []
    rebuilt = _Memory.__new__(_Memory)
    rebuilt.__setstate__(pickle.loads(pickle.dumps(old)))
    for name in ("observations", "next_observations", "actions", "rewards"):
        np.testing.assert_array_equal(getattr(rebuilt, name), getattr(buffer.part, name))
    terminal = buffer.part.dones * (1 - buffer.part.timeouts)
    np.testing.assert_array_equal(rebuilt.dones, terminal)
    np.testing.assert_array_equal(rebuilt.lengths, buffer.part.lengths)


class UInt8Pendulum(gym.ObservationWrapper):
    """Pendulum with its observation quantized to uint8, as a camera-like sensor gives it."""

    def __init__(self) -> None:
        super().__init__(gym.make("Pendulum-v1", max_episode_steps=50))
        self.observation_space = spaces.Box(0, 255, (3,), np.uint8)

    def observation(self, observation: np.ndarray) -> np.ndarray:
        scaled = (observation / np.array([1.0, 1.0, 8.0]) + 1) * 127.5
        return np.clip(np.round(scaled), 0, 255).astype(np.uint8)


@pytest.mark.parametrize("cls", [RetentionReplayBuffer, DualReplayBuffer])
def test_td3_trains_on_uint8_observations(cls):
    model = TD3(
        "MlpPolicy",
        UInt8Pendulum(),
        buffer_size=200,
        learning_starts=50,
        batch_size=16,
        policy_kwargs={"net_arch": [16]},
        replay_buffer_class=cls,
        seed=0,
        device="cpu",
    )
    model.learn(120)
    buffer = model.replay_buffer
    assert buffer.observations.dtype == np.uint8 and buffer.size() > 0
    assert model.replay_buffer.sample(8).observations.dtype == torch.uint8
    assert isinstance(buffer.memory.retention, retain.KDE)  # bounds from the uint8 space
