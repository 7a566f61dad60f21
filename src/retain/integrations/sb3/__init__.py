"""Stable-Baselines3 replay buffers backed by retain's memories (``pip install "retain[sb3]"``).

Drop-in ``replay_buffer_class=`` for SB3's DDPG, TD3 and SAC:

    from stable_baselines3 import TD3
    from retain.integrations.sb3 import DualReplayBuffer

    model = TD3("MlpPolicy", env, replay_buffer_class=DualReplayBuffer,
                replay_buffer_kwargs=dict(kde_size=2000, beta=0.25))

* :class:`RetentionReplayBuffer`: one memory with distribution-based retention (paper eq. 7) by
  default: once full, a new experience overwrites the most densely surrounded one; any other
  retain retention policy with ``retention=`` (``KDEReplayBuffer``, its old name, is a
  deprecated alias).
* :class:`DualReplayBuffer`: the paper's two memories, SB3's own FIFO buffer (D_π) plus a KDE
  memory (D_U) fed the same stream; each element of a batch comes from D_U with probability β.

The retention logic is retain's (:class:`~retain.memory.replay.ReplayMemory`); SB3's
conventions hold: ``(n_envs, ...)`` inputs, time-limit truncations not treated as terminal when
``handle_timeout_termination``, samples as ``ReplayBufferSamples`` on the buffer's device,
``VecNormalize`` applied at sampling, ``save_replay_buffer``/``load_replay_buffer`` (pickled
through retain's checksummed memory format), and SB3's arrays (``observations`` ...
``timeouts``, shapes ``(buffer_size, n_envs, ...)``, observations in their space's dtype) kept in
step with the slots retention chose; samples are read from them. The KDE reads float32
features computed from the observations.

KDE works on the state-action vector. Its bounds default to the observation space's bounds and
to [-1, 1] for actions (SB3 stores actions rescaled to [-1, 1]). Where the observation space is
unbounded in some dimension and no ``low``/``high`` are given, the buffer uses
:class:`~retain.memory.retention.RunningKDE`: every dimension normalized by the running range of
the data seen so far (exact densities, re-normalized whenever the range grows). Pass
``low``/``high`` (one value per flattened observation dimension, then per action dimension) to
fix the box instead.

N-step returns: ``replay_buffer_kwargs=dict(n_steps=3, gamma=0.99)`` (SB3 ignores its own
``n_steps=`` with a custom buffer class and says so). Samples then carry SB3's n-step targets:
``rewards`` = Σ_{k<K} γ^k r_{t+k} and ``discounts`` = γ^K, where the window of K ≤ n steps
stops at the first termination or truncation; ``dones`` is the termination at the window's
last step and ``next_observations`` its next observation; SB3's TD3/SAC/DDPG read
``discounts``. D_π (the FIFO of :class:`DualReplayBuffer`) computes them at sampling time from
its sequential storage, with SB3's ``NStepReplayBuffer`` arithmetic. A retained memory has no
sequence to look along (retention overwrites anywhere), so the KDE memory receives each step as
an n-step transition once its window is complete: n steps later, or when its episode ends. Until
then the newest n - 1 steps of each env are held back (SB3's buffer samples those with windows
cut at its newest step). Both give the same targets, bit for bit, on the same stream (tested).
With ``VecNormalize(norm_reward=True)`` the n-step return is scaled as a whole; SB3 scales each
reward, which differs only where its per-reward clipping bites.

Randomness: every draw derives from ``seed``; by default the seed follows SB3's own ``seed=``
(it is drawn from a copy of the algorithm's action-space generator, leaving SB3's stream as it
would be with its own buffer).

Modules: :mod:`~retain.integrations.sb3.buffers` (the two buffers and the callback),
:mod:`~retain.integrations.sb3.nstep` (n-step windows), :mod:`~retain.integrations.sb3.spaces`
(the KDE's box from SB3's spaces), :mod:`~retain.integrations.sb3.evaluation` (greedy returns
of a model; Magman's paper evaluation and bounds).
"""

from __future__ import annotations

from retain.integrations.sb3.buffers import (
    DualReplayBuffer,
    KDEReplayBuffer,
    RecordExploration,
    RetentionReplayBuffer,
)
from retain.integrations.sb3.evaluation import (
    greedy_return,
    greedy_reward_per_step,
    magman_kde_bounds,
)
from retain.integrations.sb3.spaces import kde_box, kde_retention

__all__ = [
    "DualReplayBuffer",
    "KDEReplayBuffer",
    "RecordExploration",
    "RetentionReplayBuffer",
    "greedy_return",
    "greedy_reward_per_step",
    "kde_box",
    "kde_retention",
    "magman_kde_bounds",
]
