"""Stable-Baselines3 replay buffers backed by retain's memories (``pip install "retain[sb3]"``).

Drop-in ``replay_buffer_class=`` for SB3's DDPG, TD3 and SAC:

    from stable_baselines3 import TD3
    from retain.integrations.sb3 import DualReplayBuffer

    model = TD3("MlpPolicy", env, replay_buffer_class=DualReplayBuffer,
                replay_buffer_kwargs=dict(kde_size=2000, beta=0.25))

* :class:`KDEReplayBuffer`: one memory with distribution-based retention (paper eq. 7): once
  full, a new experience overwrites the most densely surrounded one.
* :class:`DualReplayBuffer`: the paper's two memories, SB3's own FIFO buffer (D_π) plus a KDE
  memory (D_U) fed the same stream; each element of a batch comes from D_U with probability β.

The retention logic is retain's (:class:`~retain.memory.replay.ReplayMemory`); SB3's
conventions hold: ``(n_envs, ...)`` inputs, time-limit truncations not treated as terminal when
``handle_timeout_termination``, samples as ``ReplayBufferSamples`` on the buffer's device,
``VecNormalize`` applied at sampling, ``save_replay_buffer``/``load_replay_buffer`` (pickled
through retain's checksummed memory format). Observations are stored as float32.

KDE works on the state-action vector. Its bounds default to the observation space's bounds and
to [-1, 1] for actions (SB3 stores actions rescaled to [-1, 1]). Where the observation space is
unbounded in some dimension and no ``low``/``high`` are given, the buffer uses
:class:`~retain.memory.retention.RunningKDE`: every dimension normalized by the running range of
the data seen so far (exact densities, re-normalized whenever the range grows). Pass
``low``/``high`` (one value per flattened observation dimension, then per action dimension) to
fix the box instead.

Randomness: every draw derives from ``seed``; by default the seed follows SB3's own ``seed=``
(it is drawn from a copy of the algorithm's action-space generator, leaving SB3's stream as it
would be with its own buffer).
"""

from __future__ import annotations

import copy
from typing import Any

import numpy as np

try:
    import torch as th
    from gymnasium import spaces
    from stable_baselines3.common.buffers import BaseBuffer, ReplayBuffer
    from stable_baselines3.common.type_aliases import ReplayBufferSamples
    from stable_baselines3.common.vec_env import VecNormalize
except ImportError as error:  # pragma: no cover - depends on the installed extras
    raise ImportError(
        'retain.integrations.sb3 needs Stable-Baselines3 and torch: pip install "retain[sb3]"'
    ) from error

from retain._checks import require_int, require_number
from retain.box import Box
from retain.envs.magman import MagmanParams
from retain.memory.policy import RetentionPolicy, uses_td_errors
from retain.memory.replay import ReplayMemory
from retain.memory.retention import KDE, RunningKDE
from retain.memory.sampling import Constant, Linear

__all__ = ["DualReplayBuffer", "KDEReplayBuffer", "kde_box", "kde_retention", "magman_kde_bounds"]


# ------------------------------------------------------------------------------ helpers


def _flat_dims(observation_space: spaces.Space, action_space: spaces.Space) -> tuple[int, int]:
    if not isinstance(observation_space, spaces.Box):
        raise ValueError(
            f"retain's SB3 buffers need a Box observation space, got {observation_space}"
        )
    if not isinstance(action_space, spaces.Box):
        raise ValueError(f"retain's SB3 buffers need a Box action space, got {action_space}")
    return int(np.prod(observation_space.shape)), int(np.prod(action_space.shape))


def kde_box(
    observation_space: spaces.Box,
    action_space: spaces.Box,
    low: Any = None,
    high: Any = None,
) -> Box:
    """The KDE's state-action :class:`~retain.box.Box`, obs_dim + action_dim dimensions.

    Defaults: the observation space's bounds, then [-1, 1] per action dimension (SB3's scaled
    actions). Raises ValueError when a default bound is infinite.
    """
    obs_dim, act_dim = _flat_dims(observation_space, action_space)
    defaults = {
        "low": np.concatenate([observation_space.low.ravel(), -np.ones(act_dim)]),
        "high": np.concatenate([observation_space.high.ravel(), np.ones(act_dim)]),
    }
    bounds = {}
    for name, given in (("low", low), ("high", high)):
        if given is None:
            infinite = np.flatnonzero(~np.isfinite(defaults[name])).tolist()
            if infinite:
                raise ValueError(
                    f"observation dimension(s) {infinite} are unbounded in {observation_space}; "
                    f"pass replay_buffer_kwargs=dict(low=..., high=...) with {obs_dim + act_dim} "
                    f"values each ({obs_dim} observation, then {act_dim} action dimensions)"
                )
            given = defaults[name]
        values = np.ravel(np.asarray(given, dtype=object))
        if values.shape != (obs_dim + act_dim,):
            raise ValueError(
                f"KDE {name} must have {obs_dim + act_dim} values ({obs_dim} observation, then "
                f"{act_dim} action dimensions), got {values.shape[0]}"
            )
        bounds[name] = values
    return Box.of(bounds["low"], bounds["high"], "KDE")


def kde_retention(
    observation_space: spaces.Box,
    action_space: spaces.Box,
    low: Any = None,
    high: Any = None,
    C: float = 10.0,
) -> KDE | RunningKDE:
    """The buffers' retention: :class:`KDE` over :func:`kde_box` where the box is known (given,
    or every observation dimension bounded); :class:`RunningKDE` (running-range normalization)
    where an observation dimension is unbounded and no ``low``/``high`` are given."""
    _flat_dims(observation_space, action_space)  # both must be Boxes
    unbounded = not (
        np.all(np.isfinite(observation_space.low)) and np.all(np.isfinite(observation_space.high))
    )
    if low is None and high is None and unbounded:
        return RunningKDE(C=C)
    return KDE.from_box(kde_box(observation_space, action_space, low, high), C=C)


def magman_kde_bounds(params: MagmanParams | None = None) -> dict[str, tuple[float, ...]]:
    """``low``/``high`` for Magman: its state normalization box, then SB3's [-1, 1] actions.

    Magman's velocity is unbounded in its observation space, so its buffers need these:
    ``replay_buffer_kwargs=dict(**magman_kde_bounds(), beta=0.25)``.
    """
    params = MagmanParams() if params is None else params
    box = params.state_box + Box((-1.0,) * params.n_coils, (1.0,) * params.n_coils)
    return {"low": box.low, "high": box.high}


def _default_seed(action_space: spaces.Space) -> int:
    # SB3 seeds its action space with the algorithm's seed before it builds the buffer; a copy
    # of that generator gives a seed that follows SB3's without moving SB3's own stream.
    return int(copy.deepcopy(action_space.np_random).integers(0, 2**31 - 1))


def _rows(value: Any, name: str, shape: tuple[int, ...]) -> np.ndarray:
    """``value`` as an array reshaped to ``shape``, or ValueError naming what was expected."""
    array = np.asarray(value)
    if array.size != int(np.prod(shape)):
        raise ValueError(f"{name} must hold {shape} values (n_envs first), got shape {array.shape}")
    return array.reshape(shape)


class _Memory:
    """A retain memory fed SB3's (n_envs, ...) transitions and read as SB3's sample arrays."""

    def __init__(
        self,
        capacity: int,
        observation_space: spaces.Box,
        action_space: spaces.Box,
        n_envs: int,
        retention: RetentionPolicy,
        seed: int,
    ) -> None:
        if uses_td_errors(retention):
            raise ValueError(
                f"{retention!r} needs TD errors, which SB3's algorithms do not report to their "
                "buffer; use KDE, FIFO, Reservoir or Full"
            )
        self.obs_shape = tuple(observation_space.shape)
        self.obs_dim, self.action_dim = _flat_dims(observation_space, action_space)
        self.n_envs = n_envs
        self.memory = ReplayMemory(
            capacity, self.obs_dim, self.action_dim, retention=retention, seed=seed
        )

    def clear(self) -> None:
        """Empty the memory: a fresh one with the same policy and seed."""
        m = self.memory
        self.memory = ReplayMemory(
            m.capacity, m.state_dim, m.action_dim, m.retention, m.sampling, m.seed
        )

    def add(self, obs, next_obs, action, reward, terminated) -> None:
        n = self.n_envs
        for name, value in (("obs", obs), ("next_obs", next_obs)):
            if np.shape(value) != (n, *self.obs_shape):  # as SB3's own buffer stores them
                raise ValueError(
                    f"{name} must have shape (n_envs, *obs_shape) = {(n, *self.obs_shape)}, "
                    f"got {np.shape(value)}"
                )
        self.memory.add_batch(
            _rows(obs, "obs", (n, self.obs_dim)),
            _rows(action, "action", (n, self.action_dim)),
            _rows(reward, "reward", (n,)),
            _rows(next_obs, "next_obs", (n, self.obs_dim)),
            terminated,
            wait=False,  # the insert overlaps SB3's own work; the next sample waits for it
        )

    def sample(self, batch_size: int) -> tuple[np.ndarray, ...]:
        """(obs, actions, next_obs, dones (B, 1), rewards (B, 1)) as float32 numpy arrays."""
        batch = self.memory.sample(batch_size)
        return (
            batch.state.reshape(batch_size, *self.obs_shape),
            batch.action,
            batch.next_state.reshape(batch_size, *self.obs_shape),
            batch.terminated.astype(np.float32).reshape(-1, 1),
            batch.reward.reshape(-1, 1),
        )


def _terminated(
    done: Any, infos: list[dict[str, Any]], n_envs: int, handle_timeouts: bool
) -> np.ndarray:
    """SB3's rule: a done caused by a time limit is not terminal (when timeouts are handled)."""
    done = _rows(done, "done", (n_envs,)).astype(bool)
    if len(infos) != n_envs:
        raise ValueError(f"infos must hold one dict per env ({n_envs}), got {len(infos)}")
    if not handle_timeouts:
        return done
    timeouts = np.array([bool(info.get("TimeLimit.truncated", False)) for info in infos])
    return done & ~timeouts


def _as_samples(
    buffer: ReplayBuffer, arrays: tuple[np.ndarray, ...], env: VecNormalize | None
) -> ReplayBufferSamples:
    """SB3's samples from (obs, actions, next_obs, dones, rewards): normalized, as tensors."""
    obs, actions, next_obs, dones, rewards = arrays
    data = (
        buffer._normalize_obs(obs, env),
        actions,
        buffer._normalize_obs(next_obs, env),
        dones,
        buffer._normalize_reward(rewards, env),
    )
    return ReplayBufferSamples(*(buffer.to_torch(a) for a in data))


def _check_sb3_options(optimize_memory_usage: bool) -> None:
    if optimize_memory_usage:
        raise ValueError("retain's SB3 buffers do not support optimize_memory_usage=True")


# ------------------------------------------------------------------------------ buffers


class KDEReplayBuffer(ReplayBuffer):
    """An SB3 replay buffer whose retention is distribution-based (or any retain policy).

    Args (after SB3's own, which SB3 passes itself):
        low, high: KDE bounds per flattened observation then action dimension (see module).
        C: KDE kernel constant (default 10).
        retention: another retain retention policy instead of KDE (FIFO, Reservoir, Full).
        seed: seed of the memory's randomness (default: follows SB3's ``seed=``).

    The whole ``buffer_size`` is one memory shared by the ``n_envs`` streams; ``size()`` is the
    number of stored experiences.
    """

    def __init__(
        self,
        buffer_size: int,
        observation_space: spaces.Space,
        action_space: spaces.Space,
        device: th.device | str = "auto",
        n_envs: int = 1,
        optimize_memory_usage: bool = False,
        handle_timeout_termination: bool = True,
        *,
        low: Any = None,
        high: Any = None,
        C: float = 10.0,
        retention: RetentionPolicy | None = None,
        seed: int | None = None,
    ) -> None:
        _check_sb3_options(optimize_memory_usage)
        require_int("buffer_size", buffer_size, 1)
        if retention is None:
            retention = kde_retention(observation_space, action_space, low, high, C)
        seed = _default_seed(action_space) if seed is None else seed
        # The experiences live in the retain memory, so SB3's arrays are not allocated.
        BaseBuffer.__init__(self, buffer_size, observation_space, action_space, device, n_envs)
        self.optimize_memory_usage = False
        self.handle_timeout_termination = handle_timeout_termination
        self.part = _Memory(buffer_size, observation_space, action_space, n_envs, retention, seed)

    @property
    def memory(self) -> ReplayMemory:
        """The retain memory holding the experiences."""
        return self.part.memory

    def add(
        self,
        obs: np.ndarray,
        next_obs: np.ndarray,
        action: np.ndarray,
        reward: np.ndarray,
        done: np.ndarray,
        infos: list[dict[str, Any]],
    ) -> None:
        """Offer one transition per env; shapes (n_envs, *obs_shape), (n_envs, A), (n_envs,)."""
        terminated = _terminated(done, infos, self.n_envs, self.handle_timeout_termination)
        self.part.add(obs, next_obs, action, reward, terminated)
        self.pos = (self.pos + 1) % self.buffer_size
        self.full = len(self.memory) == self.memory.capacity

    def size(self) -> int:
        """Number of stored experiences."""
        return len(self.memory)

    def reset(self) -> None:
        """Empty the buffer (a fresh memory with the same policy and seed)."""
        super().reset()
        self.part.clear()

    def sample(self, batch_size: int, env: VecNormalize | None = None) -> ReplayBufferSamples:
        """A uniform mini-batch of the stored experiences, as torch tensors on ``self.device``."""
        batch_size = require_int("batch_size", batch_size, 1)
        return _as_samples(self, self.part.sample(batch_size), env)


class DualReplayBuffer(ReplayBuffer):
    """The paper's two memories: SB3's FIFO buffer (D_π) and a KDE memory (D_U), mixed by β.

    Args (after SB3's own, which SB3 passes itself):
        kde_size: capacity of the KDE memory (default ``min(buffer_size, 10_000)``; the paper
            uses equal sizes of 2000).
        beta: probability that a batch element comes from the KDE memory: a number in [0, 1]
            or a retain schedule (``Linear``/``Constant``) over environment steps.
        low, high, C: KDE bounds and kernel constant (see module).
        seed: seed of all the buffer's draws (default: follows SB3's ``seed=``).
    """

    def __init__(
        self,
        buffer_size: int,
        observation_space: spaces.Space,
        action_space: spaces.Space,
        device: th.device | str = "auto",
        n_envs: int = 1,
        optimize_memory_usage: bool = False,
        handle_timeout_termination: bool = True,
        *,
        kde_size: int | None = None,
        beta: float | Constant | Linear = 0.25,
        low: Any = None,
        high: Any = None,
        C: float = 10.0,
        seed: int | None = None,
    ) -> None:
        _check_sb3_options(optimize_memory_usage)
        require_int("buffer_size", buffer_size, 1)
        kde_size = min(buffer_size, 10_000) if kde_size is None else kde_size
        require_int("kde_size", kde_size, 1)
        if not isinstance(beta, Constant | Linear):
            beta = require_number("beta", beta, 0.0, 1.0)
        retention = kde_retention(observation_space, action_space, low, high, C)
        seed = _default_seed(action_space) if seed is None else require_int("seed", seed, 0)
        super().__init__(
            buffer_size,
            observation_space,
            action_space,
            device,
            n_envs,
            optimize_memory_usage=False,
            handle_timeout_termination=handle_timeout_termination,
        )
        self.beta = beta
        self.kde = _Memory(kde_size, observation_space, action_space, n_envs, retention, seed)
        # The mixture's and the FIFO's draws; the KDE memory has its own stream from `seed`.
        self._rng = np.random.default_rng([seed, 1])

    @property
    def memory(self) -> ReplayMemory:
        """The retain KDE memory (D_U)."""
        return self.kde.memory

    def add(
        self,
        obs: np.ndarray,
        next_obs: np.ndarray,
        action: np.ndarray,
        reward: np.ndarray,
        done: np.ndarray,
        infos: list[dict[str, Any]],
    ) -> None:
        """Offer one transition per env to both memories (shapes as SB3's ``ReplayBuffer``)."""
        terminated = _terminated(done, infos, self.n_envs, self.handle_timeout_termination)
        self.kde.add(obs, next_obs, action, reward, terminated)  # validates; raises first
        super().add(obs, next_obs, action, reward, done, infos)

    def current_beta(self) -> float:
        """β now: the schedule evaluated at the number of environment steps stored so far."""
        if isinstance(self.beta, float):
            return self.beta
        return float(np.clip(self.beta(self.memory.offered), 0.0, 1.0))

    def reset(self) -> None:
        """Empty both memories."""
        super().reset()
        self.kde.clear()

    def sample(self, batch_size: int, env: VecNormalize | None = None) -> ReplayBufferSamples:
        """A mixed mini-batch: Binomial(B, β) elements from D_U, the rest from D_π."""
        batch_size = require_int("batch_size", batch_size, 1)
        if self.size() == 0:
            raise ValueError("cannot sample from an empty buffer; add experiences first")
        from_kde = int(self._rng.binomial(batch_size, self.current_beta()))
        parts = []
        if from_kde < batch_size:
            parts.append(self._fifo_arrays(batch_size - from_kde))
        if from_kde:
            # Always draw a full batch from D_U and keep the first `from_kde` (i.i.d. draws, so
            # still uniform): one compiled shape instead of one per possible count.
            parts.append(tuple(a[:from_kde] for a in self.kde.sample(batch_size)))
        arrays = tuple(np.concatenate(column) for column in zip(*parts, strict=True))
        return _as_samples(self, arrays, env)

    def _fifo_arrays(self, count: int) -> tuple[np.ndarray, ...]:
        """SB3's uniform FIFO draw, from this buffer's own generator instead of numpy's global."""
        upper = self.buffer_size if self.full else self.pos
        rows = self._rng.integers(0, upper, size=count)
        envs = self._rng.integers(0, self.n_envs, size=count)
        dones = self.dones[rows, envs] * (1 - self.timeouts[rows, envs])
        return (
            self.observations[rows, envs].astype(np.float32),
            self.actions[rows, envs].astype(np.float32),
            self.next_observations[rows, envs].astype(np.float32),
            dones.astype(np.float32).reshape(-1, 1),
            self.rewards[rows, envs].astype(np.float32).reshape(-1, 1),
        )
