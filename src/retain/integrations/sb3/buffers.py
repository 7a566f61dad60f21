"""The two SB3 replay buffers backed by retain's memories, and the callback that records each
action's exploration effect (see :mod:`retain.integrations.sb3` for their conventions)."""

from __future__ import annotations

import copy
from typing import Any

import numpy as np

try:
    import torch as th
    from gymnasium import spaces
    from stable_baselines3.common.buffers import BaseBuffer, ReplayBuffer
    from stable_baselines3.common.callbacks import BaseCallback
    from stable_baselines3.common.type_aliases import ReplayBufferSamples
    from stable_baselines3.common.vec_env import VecNormalize
except ImportError as error:  # pragma: no cover - depends on the installed extras
    raise ImportError(
        'retain.integrations.sb3 needs Stable-Baselines3 and torch: pip install "retain[sb3]"'
    ) from error

from retain._checks import require_flags, require_int, require_number, require_real_array
from retain.integrations.sb3.nstep import NStepWindows
from retain.integrations.sb3.spaces import flat_dims, kde_retention
from retain.memory.policy import RetentionPolicy, uses_td_errors
from retain.memory.replay import ReplayMemory
from retain.memory.sampling import Constant, Linear

__all__ = ["DualReplayBuffer", "KDEReplayBuffer", "RecordExploration"]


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
    """A retain memory fed SB3's (n_envs, ...) transitions and read as SB3's sample arrays.

    With ``n_steps`` > 1 the memory stores n-step transitions (see :class:`NStepWindows`) and
    keeps the window length of the experience in each slot, so that a sample carries its
    target's discount γ^k.
    """

    def __init__(
        self,
        capacity: int,
        observation_space: spaces.Box,
        action_space: spaces.Box,
        n_envs: int,
        retention: RetentionPolicy,
        seed: int,
        n_steps: int = 1,
        gamma: float = 0.99,
    ) -> None:
        if uses_td_errors(retention):
            raise ValueError(
                f"{retention!r} needs TD errors, which SB3's algorithms do not report to their "
                "buffer; use KDE, FIFO, Reservoir or Full"
            )
        self.needs_exploration = retention.needs_exploration
        self.obs_shape = tuple(observation_space.shape)
        self.obs_dim, self.action_dim = flat_dims(observation_space, action_space)
        self.n_envs = n_envs
        self.n_steps, self.gamma = n_steps, float(gamma)
        self.memory = ReplayMemory(
            capacity, self.obs_dim, self.action_dim, retention=retention, seed=seed
        )
        self.windows = NStepWindows(n_envs, n_steps, self.gamma) if n_steps > 1 else None
        self.lengths = np.zeros(capacity, np.int32)  # n-step window length per slot
        self._unplaced: list[tuple[Any, np.ndarray]] = []  # (slots, lengths) not yet recorded

    def clear(self) -> None:
        """Empty the memory: a fresh one with the same policy and seed."""
        m = self.memory
        self.memory = ReplayMemory(
            m.capacity, m.state_dim, m.action_dim, m.retention, m.sampling, m.seed
        )
        if self.windows is not None:
            self.windows.clear()
        self.lengths[:] = 0
        self._unplaced.clear()

    def add(self, obs, next_obs, action, reward, terminated, done, exploration=None) -> None:
        n = self.n_envs
        if exploration is None:
            if self.needs_exploration:
                raise ValueError(
                    f"{type(self.memory.retention).__name__} retention reads each action's "
                    "exploration effect ‖a - μ(s)‖₁ / A, which SB3 does not pass to its buffer: "
                    "train with "
                    "model.learn(..., callback=RecordExploration())"
                )
            exploration = np.zeros(n, np.float32)
        exploration = require_real_array(exploration, "exploration", (n,))
        for name, value in (("obs", obs), ("next_obs", next_obs)):
            if np.shape(value) != (n, *self.obs_shape):  # as SB3's own buffer stores them
                raise ValueError(
                    f"{name} must have shape (n_envs, *obs_shape) = {(n, *self.obs_shape)}, "
                    f"got {np.shape(value)}"
                )
        obs, next_obs, action, reward = (
            require_real_array(_rows(value, name, shape), name, shape)
            for name, value, shape in (
                ("obs", obs, (n, self.obs_dim)),
                ("next_obs", next_obs, (n, self.obs_dim)),
                ("action", action, (n, self.action_dim)),
                ("reward", reward, (n,)),
            )
        )
        if self.windows is None:
            self._insert(obs, action, reward, next_obs, terminated, exploration)
            return
        # Validated above, so the windows only change when the step is accepted.
        released = self.windows.push(obs, next_obs, action, reward, terminated, done, exploration)
        if released:
            obs, action, ret, next_obs, term, explored, lengths = released
            slots = self._insert(obs, action, ret, next_obs, term, explored)
            self._unplaced.append((slots, lengths))

    def _insert(self, obs, action, reward, next_obs, terminated, exploration):
        # The insert overlaps SB3's own work; the next sample waits for it.
        return self.memory.add_batch(
            obs, action, reward, next_obs, terminated, exploration, wait=False
        )

    def _place(self) -> None:
        """Record the window lengths of the slots the inserts so far wrote, in order."""
        for slots, lengths in self._unplaced:
            for slot, length in zip(np.asarray(slots).tolist(), lengths.tolist(), strict=True):
                if slot >= 0:
                    self.lengths[slot] = length
        self._unplaced.clear()

    def sample(self, batch_size: int) -> tuple[np.ndarray, ...]:
        """(obs, actions, next_obs, dones (B, 1), rewards (B, 1), discounts (B, 1) or None) as
        float32 numpy arrays; discounts only with n-step returns."""
        batch = self.memory.sample(batch_size)
        discounts = None
        if self.windows is not None:
            self._place()
            k = self.lengths[batch.indices].astype(np.float32)
            discounts = (self.gamma**k).astype(np.float32).reshape(-1, 1)
        return (
            batch.state.reshape(batch_size, *self.obs_shape),
            batch.action,
            batch.next_state.reshape(batch_size, *self.obs_shape),
            batch.terminated.astype(np.float32).reshape(-1, 1),
            batch.reward.reshape(-1, 1),
            discounts,
        )

    def __getstate__(self) -> dict[str, Any]:
        self._place()
        return dict(self.__dict__)


def _terminated(
    done: Any, infos: list[dict[str, Any]], n_envs: int, handle_timeouts: bool
) -> tuple[np.ndarray, np.ndarray]:
    """(terminated, done), each (n_envs,) bool. SB3's rule: a done caused by a time limit is
    not terminal (when timeouts are handled); either way the episode ends."""
    done = require_flags(_rows(done, "done", (n_envs,)), "done", (n_envs,))
    if len(infos) != n_envs:
        raise ValueError(f"infos must hold one dict per env ({n_envs}), got {len(infos)}")
    if not handle_timeouts:
        return done, done
    timeouts = np.array([bool(info.get("TimeLimit.truncated", False)) for info in infos])
    return done & ~timeouts, done


def _as_samples(
    buffer: ReplayBuffer, arrays: tuple[np.ndarray | None, ...], env: VecNormalize | None
) -> ReplayBufferSamples:
    """SB3's samples from (obs, actions, next_obs, dones, rewards, discounts or None):
    normalized, as tensors."""
    obs, actions, next_obs, dones, rewards, discounts = arrays
    data = (
        buffer._normalize_obs(obs, env),
        actions,
        buffer._normalize_obs(next_obs, env),
        dones,
        buffer._normalize_reward(rewards, env),
    )
    samples = [buffer.to_torch(a) for a in data]
    return ReplayBufferSamples(*samples, None if discounts is None else buffer.to_torch(discounts))


def _head(array: np.ndarray | None, count: int) -> np.ndarray | None:
    return None if array is None else array[:count]


def _check_sb3_options(optimize_memory_usage: bool, n_steps: int, gamma: float) -> None:
    if optimize_memory_usage:
        raise ValueError("retain's SB3 buffers do not support optimize_memory_usage=True")
    require_int("n_steps", n_steps, 1)
    require_number("gamma", gamma, 0.0, 1.0)


class RecordExploration(BaseCallback):
    """Gives the buffer each step's exploration effect, which Expl retention ranks by.

    SB3 passes its buffer the action taken (noise included) but not the policy's own action
    μ(s). Before SB3 stores a step, this callback computes ‖a - μ(s)‖₁ / A for every env, in
    SB3's scaled [-1, 1] action units (μ(s): ``policy.predict(obs, deterministic=True)``), and
    hands it to the buffer: ``model.learn(n, callback=RecordExploration())``.
    """

    def _on_step(self) -> bool:
        buffer = self.model.replay_buffer
        if not isinstance(buffer, KDEReplayBuffer):
            raise ValueError(
                f"RecordExploration needs retain's KDEReplayBuffer, got {type(buffer).__name__}"
            )
        taken = np.asarray(self.locals["buffer_actions"], np.float32)
        greedy, _ = self.model.policy.predict(self.model._last_obs, deterministic=True)
        greedy = self.model.policy.scale_action(np.asarray(greedy, np.float32))
        taken, greedy = taken.reshape(len(taken), -1), greedy.reshape(len(taken), -1)
        buffer.set_exploration(np.mean(np.abs(taken - greedy), axis=1))
        return True


class KDEReplayBuffer(ReplayBuffer):
    """An SB3 replay buffer whose retention is distribution-based (or any retain policy).

    Args (after SB3's own, which SB3 passes itself):
        low, high: KDE bounds per flattened observation then action dimension (see module).
        C: KDE kernel constant (default 10).
        retention: another retain retention policy instead of KDE (FIFO, Reservoir, Full, or
            ``Expl(α)`` with ``callback=RecordExploration()`` in ``learn``).
        seed: seed of the memory's randomness (default: follows SB3's ``seed=``).
        n_steps, gamma: n-step returns as SB3's ``NStepReplayBuffer`` computes them (see module).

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
        n_steps: int = 1,
        gamma: float = 0.99,
    ) -> None:
        _check_sb3_options(optimize_memory_usage, n_steps, gamma)
        require_int("buffer_size", buffer_size, 1)
        if retention is None:
            retention = kde_retention(observation_space, action_space, low, high, C)
        seed = _default_seed(action_space) if seed is None else seed
        # The experiences live in the retain memory, so SB3's arrays are not allocated.
        BaseBuffer.__init__(self, buffer_size, observation_space, action_space, device, n_envs)
        self.optimize_memory_usage = False
        self.handle_timeout_termination = handle_timeout_termination
        self.n_steps, self.gamma = n_steps, float(gamma)
        self._exploration: np.ndarray | None = None
        self.part = _Memory(
            buffer_size, observation_space, action_space, n_envs, retention, seed, n_steps, gamma
        )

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
        terminated, done = _terminated(done, infos, self.n_envs, self.handle_timeout_termination)
        self.part.add(obs, next_obs, action, reward, terminated, done, self._exploration)
        self._exploration = None  # consumed (only once the step was accepted)
        self.pos = (self.pos + 1) % self.buffer_size
        self.full = len(self.memory) == self.memory.capacity

    def set_exploration(self, exploration: np.ndarray) -> None:
        """The exploration effect ‖a - μ(s)‖₁ / A (n_envs,) of the transitions the next
        :meth:`add` stores; :class:`RecordExploration` calls it every step (Expl needs it)."""
        self._exploration = require_real_array(exploration, "exploration", (self.n_envs,))

    def size(self) -> int:
        """Number of stored experiences."""
        return len(self.memory)

    def reset(self) -> None:
        """Empty the buffer (a fresh memory with the same policy and seed)."""
        super().reset()
        self.part.clear()
        self._exploration = None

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
        n_steps, gamma: n-step returns from both memories, as SB3's ``NStepReplayBuffer``
            computes them (see module).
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
        n_steps: int = 1,
        gamma: float = 0.99,
    ) -> None:
        _check_sb3_options(optimize_memory_usage, n_steps, gamma)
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
        self.n_steps, self.gamma = n_steps, float(gamma)
        self.kde = _Memory(
            kde_size, observation_space, action_space, n_envs, retention, seed, n_steps, gamma
        )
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
        terminated, ended = _terminated(done, infos, self.n_envs, self.handle_timeout_termination)
        self.kde.add(obs, next_obs, action, reward, terminated, ended)  # validates; raises first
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
        if len(self.memory) == 0:  # n-step: D_U's first window is not complete yet
            from_kde = 0
        parts = []
        if from_kde < batch_size:
            parts.append(self._fifo_arrays(batch_size - from_kde))
        if from_kde:
            # Always draw a full batch from D_U and keep the first `from_kde` (i.i.d. draws, so
            # still uniform): one compiled shape instead of one per possible count.
            parts.append(tuple(_head(a, from_kde) for a in self.kde.sample(batch_size)))
        arrays = tuple(
            None if column[0] is None else np.concatenate(column)
            for column in zip(*parts, strict=True)
        )
        return _as_samples(self, arrays, env)

    def _fifo_arrays(self, count: int) -> tuple[np.ndarray | None, ...]:
        """SB3's uniform FIFO draw, from this buffer's own generator instead of numpy's global."""
        upper = self.buffer_size if self.full else self.pos
        rows = self._rng.integers(0, upper, size=count)
        envs = self._rng.integers(0, self.n_envs, size=count)
        if self.n_steps > 1:
            return self.n_step_arrays(rows, envs)
        dones = self.dones[rows, envs] * (1 - self.timeouts[rows, envs])
        return (
            self.observations[rows, envs].astype(np.float32),
            self.actions[rows, envs].astype(np.float32),
            self.next_observations[rows, envs].astype(np.float32),
            dones.astype(np.float32).reshape(-1, 1),
            self.rewards[rows, envs].astype(np.float32).reshape(-1, 1),
            None,
        )

    def n_step_arrays(self, rows: np.ndarray, envs: np.ndarray) -> tuple[np.ndarray, ...]:
        """D_π's n-step transitions starting at ``rows`` (B,) of ``envs`` (B,): (obs, actions,
        next_obs, dones (B, 1), returns (B, 1), discounts (B, 1)), as SB3's NStepReplayBuffer
        computes them (its arithmetic, so the values agree bit for bit)."""
        n = self.n_steps
        window = (rows[:, None] + np.arange(n)[None]) % self.buffer_size  # (B, n)
        column = envs[:, None]
        ends = np.logical_or(self.dones[window, column], self.timeouts[window, column])
        # The newest step's successor is not stored yet: a window stops there.
        ends |= window == (self.pos - 1) % self.buffer_size
        last = np.where(ends.any(axis=1), ends.argmax(axis=1), n - 1)
        mask = np.arange(n)[None] <= last[:, None]
        discounts = self.gamma ** mask.sum(axis=1, keepdims=True).astype(np.float32)
        powers = self.gamma ** np.arange(n, dtype=np.float32)[None]
        returns = (self.rewards[window, column] * powers * mask).sum(axis=1, keepdims=True)
        final = (rows + last) % self.buffer_size
        dones = self.dones[final, envs] * (1.0 - self.timeouts[final, envs])
        return (
            self.observations[rows, envs].astype(np.float32),
            self.actions[rows, envs].astype(np.float32),
            self.next_observations[final, envs].astype(np.float32),
            dones.astype(np.float32).reshape(-1, 1),
            returns.astype(np.float32),
            discounts.astype(np.float32),
        )
