"""retain's SB3 buffers under SBX (SB3's algorithms in JAX, ``retain[sbx]``): SBX takes them
as ``replay_buffer_class``, trains TD3 and SAC from them, and reads the n-step discounts they
return. SBX runs about 12 ms a step on this 2-core machine whatever the buffer (SB3's own:
12.3 ms, RetentionReplayBuffer 12.9, DualReplayBuffer 12.8, 1,000 SAC steps each), so a learning
curve is measured outside the suite (docs/integrations.md, SBX)."""

from __future__ import annotations

import gymnasium as gym
import jax
import numpy as np
import pytest

pytest.importorskip("sbx", reason="the sbx extra is not installed")

from sbx import SAC, TD3

from retain.integrations.sb3 import DualReplayBuffer, RetentionReplayBuffer


@pytest.mark.parametrize(
    "algorithm, buffer, n_steps",
    [(TD3, RetentionReplayBuffer, 1), (SAC, DualReplayBuffer, 3)],
    ids=["td3-kde", "sac-dual-3-step"],
)
def test_sbx_trains_from_retains_buffers(algorithm, buffer, n_steps):
    kwargs = {"n_steps": n_steps, "gamma": 0.99} if n_steps > 1 else {}
    model = algorithm(
        "MlpPolicy",
        gym.make("Pendulum-v1"),
        buffer_size=300,
        learning_starts=100,
        replay_buffer_class=buffer,
        replay_buffer_kwargs=kwargs,
        seed=0,
        verbose=0,
    )
    sampled = []
    original = model.replay_buffer.sample

    def spy(batch_size, env=None):
        sampled.append(original(batch_size, env))
        return sampled[-1]

    model.replay_buffer.sample = spy
    before = [np.asarray(x).copy() for x in jax.tree.leaves(model.policy.actor_state.params)]
    model.learn(250)
    assert isinstance(model.replay_buffer, buffer) and model.replay_buffer.size() == 250
    assert len(model.replay_buffer.memory) > 0  # the retain memory holds what SBX stored
    assert len(sampled) == 150  # one batch per step after learning_starts
    after = jax.tree.leaves(model.policy.actor_state.params)
    assert any(not np.array_equal(a, b) for a, b in zip(before, after, strict=True))
    discounts = sampled[-1].discounts
    if n_steps == 1:
        assert discounts is None  # SBX then uses its own gamma
    else:  # SBX reads them: gamma^k for the k steps each n-step window spans
        values = discounts.numpy().ravel()
        powers = 0.99 ** np.arange(1, 4, dtype=np.float32)
        nearest = np.abs(values[:, None] - powers[None]).min(axis=1)
        assert nearest.max() < 1e-6 and np.isclose(values, powers[-1]).any(), values
