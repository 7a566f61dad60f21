"""The two SB3 replay buffers backed by retain's memories, and the callback that records each
action's exploration effect (see :mod:`retain.integrations.sb3` for their conventions)."""

from __future__ import annotations

import copy
import warnings
from typing import Any, Literal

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
from retain.memory.mixture import draw_sources, source_order
from retain.memory.policy import RetentionPolicy, uses_td_errors
from retain.memory.replay import ReplayMemory
from retain.memory.sampling import Constant, Linear

__all__ = ["DualReplayBuffer", "RecordExploration", "RetentionReplayBuffer"]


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


def _fits(value: Any, dtype: np.dtype) -> bool:
    """Whether ``value`` is stored in ``dtype`` unchanged (an integer space's observations)."""
    with np.errstate(invalid="ignore", over="ignore"):
        return bool(np.array_equal(np.asarray(value).astype(dtype), value))


class _Memory:
    """A retain memory fed SB3's (n_envs, ...) transitions, with SB3's arrays beside it.

    The retain memory holds the float32 features retention reads (flattened observations and
    actions); SB3's arrays (``observations``, ``next_observations``, ``actions``, ``rewards``,
    ``dones``, ``timeouts``, shaped ``(rows, n_envs, ...)`` with SB3's dtypes) hold each slot's
    experience as given, and samples are read from them. Slot s is cell ``[s // n_envs,
    s % n_envs]``: retention picks slots anywhere, so a column is not one env's stream.

    With ``n_steps`` > 1 the memory stores n-step transitions (see :class:`NStepWindows`): a
    slot's ``rewards`` is the window's return, ``next_observations`` and ``dones`` (the
    termination) are those of the window's last step, ``timeouts`` stays 0, and ``lengths``
    keeps the window length, so that a sample carries its target's discount γ^k.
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
        # SB3's rule: buffer_size // n_envs rows of n_envs experiences.
        slots = max(capacity // n_envs, 1) * n_envs
        self.memory = ReplayMemory(
            slots, self.obs_dim, self.action_dim, retention=retention, seed=seed
        )
        self.windows = NStepWindows(n_envs, n_steps, self.gamma) if n_steps > 1 else None
        self._allocate(observation_space.dtype, ReplayBuffer._maybe_cast_dtype(action_space.dtype))

    @property
    def rows(self) -> int:
        """Rows of SB3's arrays: the slots in rows of ``n_envs`` (a partial last row only in
        memories pickled before the arrays were kept)."""
        return -(-self.memory.capacity // self.n_envs)

    def _allocate(self, obs_dtype: Any, action_dtype: Any) -> None:
        rows, n = self.rows, self.n_envs
        self.observations = np.zeros((rows, n, *self.obs_shape), obs_dtype)
        self.next_observations = np.zeros((rows, n, *self.obs_shape), obs_dtype)
        self.actions = np.zeros((rows, n, self.action_dim), action_dtype)
        self.rewards = np.zeros((rows, n), np.float32)
        self.dones = np.zeros((rows, n), np.float32)
        self.timeouts = np.zeros((rows, n), np.float32)
        self.lengths = np.zeros(self.memory.capacity, np.int32)  # n-step window length per slot
        self._unwritten: list[tuple[Any, tuple[np.ndarray, ...]]] = []  # (slots, columns)

    def _slots(self, array: np.ndarray) -> np.ndarray:
        """``array`` (rows, n_envs, ...) viewed as (capacity, ...): one row per slot."""
        return array.reshape(-1, *array.shape[2:])[: self.memory.capacity]

    def clear(self) -> None:
        """Empty the memory: a fresh one with the same policy and seed."""
        m = self.memory
        self.memory = ReplayMemory(
            m.capacity, m.state_dim, m.action_dim, m.retention, m.sampling, m.seed
        )
        if self.windows is not None:
            self.windows.clear()
        self._allocate(self.observations.dtype, self.actions.dtype)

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
            require_real_array(_rows(value, name, (n, self.obs_dim)), name, (n, self.obs_dim))
            stored_as = self.observations.dtype
            if stored_as.kind in "iu" and not _fits(value, stored_as):
                raise ValueError(
                    f"{name} holds values a {stored_as} observation space cannot store "
                    f"(fractions or out of range), e.g. {np.ravel(value)[:3].tolist()}"
                )
        action, reward = (
            require_real_array(_rows(value, name, shape), name, shape)
            for name, value, shape in (
                ("action", action, (n, self.action_dim)),
                ("reward", reward, (n,)),
            )
        )
        # Copies as given (SB3 copies too): the caller may reuse its arrays.
        obs, next_obs = np.array(obs), np.array(next_obs)
        if self.windows is None:
            # SB3's arrays: dones = the episode ended, timeouts = by truncation (when handled).
            columns = (
                obs,
                next_obs,
                action,
                reward,
                done,
                done & ~terminated,
                np.ones(n, np.int32),
            )
            self._insert(columns, terminated, exploration)
            return
        # Validated above, so the windows only change when the step is accepted.
        released = self.windows.push(obs, next_obs, action, reward, terminated, done, exploration)
        if released:
            obs, action, ret, next_obs, term, explored, lengths = released
            columns = (obs, next_obs, action, ret, term, np.zeros_like(term), lengths)
            self._insert(columns, term, explored)

    def _insert(
        self, columns: tuple[np.ndarray, ...], terminated: np.ndarray, exploration: np.ndarray
    ) -> None:
        """Offer B experiences to the memory and keep their ``columns`` (obs, next_obs, action,
        reward, done, timeout, window length; B rows each) until their slots are known."""
        obs, next_obs, action, reward = columns[:4]
        b = len(reward)
        # The insert overlaps SB3's own work; the next read of the arrays waits for it.
        slots = self.memory.add_batch(
            np.asarray(obs, np.float32).reshape(b, self.obs_dim),
            action,
            reward,
            np.asarray(next_obs, np.float32).reshape(b, self.obs_dim),
            terminated,
            exploration,
            wait=False,
        )
        self._unwritten.append((slots, columns))

    def write_arrays(self) -> None:
        """Copy the experiences of the inserts so far into the slots the memory chose, in order
        (a slot written twice in one batch keeps the later experience; dropped ones: none)."""
        targets = (
            self.observations, self.next_observations, self.actions, self.rewards, self.dones,
            self.timeouts,
        )  # fmt: skip
        for slots, columns in self._unwritten:
            slots = np.asarray(slots)
            last = np.zeros(len(slots), bool)
            # The last offer to each slot, read backwards; -1 (dropped) is no slot.
            _, first_from_end = np.unique(slots[::-1], return_index=True)
            last[len(slots) - 1 - first_from_end] = True
            last &= slots >= 0
            for target, column in zip(targets, columns[:6], strict=True):
                self._slots(target)[slots[last]] = np.asarray(column)[last]
            self.lengths[slots[last]] = columns[6][last]
        self._unwritten.clear()

    def sample(self, batch_size: int) -> tuple[np.ndarray | None, ...]:
        """(obs, actions, next_obs, dones (B, 1), rewards (B, 1), discounts (B, 1) or None) in
        the arrays' dtypes, read from the slots the memory's sampler draws; discounts only with
        n-step returns."""
        batch = self.memory.sample(batch_size)
        self.write_arrays()
        slots = batch.indices
        discounts = None
        if self.windows is not None:
            k = self.lengths[slots].astype(np.float32)
            discounts = (self.gamma**k).astype(np.float32).reshape(-1, 1)
        dones = self._slots(self.dones)[slots] * (1 - self._slots(self.timeouts)[slots])
        return (
            self._slots(self.observations)[slots],
            self._slots(self.actions)[slots],
            self._slots(self.next_observations)[slots],
            dones.reshape(-1, 1),
            self._slots(self.rewards)[slots].reshape(-1, 1),
            discounts,
        )

    def __getstate__(self) -> dict[str, Any]:
        self.write_arrays()
        return dict(self.__dict__)

    def __setstate__(self, state: dict[str, Any]) -> None:
        state = dict(state)
        unplaced = state.pop("_unplaced", [])
        self.__dict__.update(state)
        if "observations" not in state:  # pickled before the arrays: rebuilt from the memory
            self._rebuild_arrays(unplaced)

    def _rebuild_arrays(self, unplaced: list[tuple[Any, np.ndarray]]) -> None:
        """SB3's arrays of a memory pickled before they were kept (float32 features only)."""
        lengths = self.lengths
        self._allocate(np.float32, np.float32)  # what those versions stored
        memory, stored = self.memory, slice(0, len(self.memory))
        for target, values in (
            (self.observations, memory.states.reshape(-1, *self.obs_shape)),
            (self.next_observations, memory.next_states.reshape(-1, *self.obs_shape)),
            (self.actions, memory.actions),
            (self.rewards, memory.rewards),
            (self.dones, memory.terminated),
        ):
            self._slots(target)[stored] = values
        self.lengths[:] = lengths
        for slots, window_lengths in unplaced:
            found = np.asarray(slots)
            self.lengths[found[found >= 0]] = window_lengths[found >= 0]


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
        if not isinstance(buffer, RetentionReplayBuffer):
            raise ValueError(
                "RecordExploration needs retain's RetentionReplayBuffer, got "
                f"{type(buffer).__name__}"
            )
        taken = np.asarray(self.locals["buffer_actions"], np.float32)
        greedy, _ = self.model.policy.predict(self.model._last_obs, deterministic=True)
        greedy = self.model.policy.scale_action(np.asarray(greedy, np.float32))
        taken, greedy = taken.reshape(len(taken), -1), greedy.reshape(len(taken), -1)
        buffer.set_exploration(np.mean(np.abs(taken - greedy), axis=1))
        return True


def _sb3_array(name: str, layout: str) -> property:
    def read(self: RetentionReplayBuffer) -> np.ndarray:
        self.part.write_arrays()
        return getattr(self.part, name)

    return property(
        read,
        doc=f"SB3's ``{name}`` array, {layout}; slot s of the memory at ``[s // n_envs, "
        "s % n_envs]``. Read it; the buffer writes it.",
    )


class RetentionReplayBuffer(ReplayBuffer):
    """An SB3 replay buffer whose retention is any retain policy: distribution-based (KDE,
    the default), or FIFO, Reservoir, Full, Expl, TDE, your own.

    Args (after SB3's own, which SB3 passes itself):
        low, high: KDE bounds per flattened observation then action dimension (see module).
        C: KDE kernel constant (default 10), or ``"auto"`` (chosen from the contents every
            200 offers, :class:`~retain.memory.retention.KDE`).
        retention: another retain retention policy instead of KDE (FIFO, Reservoir, Full, or
            ``Expl(α)`` with ``callback=RecordExploration()`` in ``learn``).
        seed: seed of the memory's randomness (default: follows SB3's ``seed=``).
        n_steps, gamma: n-step returns as SB3's ``NStepReplayBuffer`` computes them (see module).

    One memory of ``buffer_size // n_envs * n_envs`` slots (SB3's rule) is shared by the
    ``n_envs`` streams; ``size()`` is the number of stored experiences. SB3's arrays
    (``observations``, ``next_observations``, ``actions``, ``rewards``, ``dones``,
    ``timeouts``; shapes ``(buffer_size, n_envs, ...)``, with ``buffer_size`` SB3's row count,
    and SB3's dtypes: observations as the space gives them) hold what each slot retains, and
    samples are read from them. Retention chooses the slots, so a column of the arrays is not
    one env's stream; ``full`` says every slot holds an experience, and until then rows
    ``[0, pos)`` are complete, as in SB3.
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
        C: float | Literal["auto"] = 10.0,
        retention: RetentionPolicy | None = None,
        seed: int | None = None,
        n_steps: int = 1,
        gamma: float = 0.99,
    ) -> None:
        _check_sb3_options(optimize_memory_usage, n_steps, gamma)
        require_int("buffer_size", buffer_size, 1)
        if retention is None:
            retention = kde_retention(observation_space, action_space, low, high, C)
        seed = _default_seed(action_space) if seed is None else require_int("seed", seed, 0)
        # SB3's arrays live beside the retain memory (in ``part``), kept in step with its slots.
        BaseBuffer.__init__(self, buffer_size, observation_space, action_space, device, n_envs)
        self.optimize_memory_usage = False
        self.handle_timeout_termination = handle_timeout_termination
        self.n_steps, self.gamma = n_steps, float(gamma)
        self._exploration: np.ndarray | None = None
        self.part = _Memory(
            buffer_size, observation_space, action_space, n_envs, retention, seed, n_steps, gamma
        )
        self.buffer_size = self.part.rows  # SB3's: rows of n_envs experiences

    @property
    def memory(self) -> ReplayMemory:
        """The retain memory holding the experiences' features (what retention reads)."""
        return self.part.memory

    observations = _sb3_array("observations", "(buffer_size, n_envs, *obs_shape), obs dtype")
    next_observations = _sb3_array(
        "next_observations", "(buffer_size, n_envs, *obs_shape), obs dtype"
    )
    actions = _sb3_array("actions", "(buffer_size, n_envs, action_dim), SB3's action dtype")
    rewards = _sb3_array("rewards", "(buffer_size, n_envs) float32")
    dones = _sb3_array("dones", "(buffer_size, n_envs) float32: the episode ended")
    timeouts = _sb3_array("timeouts", "(buffer_size, n_envs) float32: ended by a time limit")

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
        # While filling, retention writes the slots in order: rows [0, pos) are complete.
        stored = len(self.memory)
        self.full = stored == self.memory.capacity
        self.pos = 0 if self.full else stored // self.n_envs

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


class KDEReplayBuffer(RetentionReplayBuffer):
    """Deprecated: the old name of :class:`RetentionReplayBuffer` (it takes any retention
    policy, KDE by default); the same buffer, with a DeprecationWarning when built."""

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        warnings.warn(
            "KDEReplayBuffer is now RetentionReplayBuffer (it takes any retention policy, KDE "
            "by default); the old name will be removed in a later release",
            DeprecationWarning,
            stacklevel=2,
        )
        super().__init__(*args, **kwargs)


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

    The buffer's own SB3 arrays are D_π's, exactly SB3's ``ReplayBuffer``'s; D_U's are
    ``buffer.kde.observations`` etc., laid out as :class:`RetentionReplayBuffer`'s (``kde_size //
    n_envs`` rows). Samples keep the arrays' dtypes.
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
        C: float | Literal["auto"] = 10.0,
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
        # The mixture's draws are retain's (keyed by `seed` and a count of them); SB3's uniform
        # draw of D_π's rows has its own generator; the KDE memory its own stream from `seed`.
        self._seed, self._draws = seed, 0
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
        """Empty both memories (the mixture's draws start over, as the KDE memory's do)."""
        super().reset()
        self.kde.clear()
        self._draws = 0

    def sample(self, batch_size: int, env: VecNormalize | None = None) -> ReplayBufferSamples:
        """A mixed mini-batch: each element from D_U with probability β (retain's mixture,
        :func:`~retain.memory.mixture.draw_sources`; D_U left out while it is empty), else
        from D_π; the elements in the order drawn."""
        batch_size = require_int("batch_size", batch_size, 1)
        if self.size() == 0:
            raise ValueError("cannot sample from an empty buffer; add experiences first")
        beta = self.current_beta()
        # D_U is empty until its first (n-step) window completes
        source = draw_sources(
            (self.size(), len(self.memory)), (1.0 - beta, beta), self._seed, self._draws, batch_size
        )
        self._draws += 1
        from_kde = int(source.sum())
        parts = []
        if from_kde < batch_size:
            parts.append(self._fifo_arrays(batch_size - from_kde))
        if from_kde:
            # Always draw a full batch from D_U and keep the first `from_kde` (i.i.d. draws, so
            # still uniform): one compiled shape instead of one per possible count.
            parts.append(tuple(_head(a, from_kde) for a in self.kde.sample(batch_size)))
        # the parts hold D_π's elements, then D_U's: each element back to its place in `source`
        place = source_order(source)
        arrays = tuple(
            None if column[0] is None else np.concatenate(column)[place]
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
            self.observations[rows, envs],
            self.actions[rows, envs],
            self.next_observations[rows, envs],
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
            self.observations[rows, envs],
            self.actions[rows, envs],
            self.next_observations[final, envs],
            dones.astype(np.float32).reshape(-1, 1),
            returns.astype(np.float32),
            discounts.astype(np.float32),
        )
