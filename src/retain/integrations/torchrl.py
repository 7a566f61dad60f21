"""TorchRL drop-ins (``pip install retain[torchrl]``): a ``Writer`` in which any retain
retention policy picks the slots of a TorchRL replay buffer.

TorchRL composes ``ReplayBuffer(storage, sampler, writer)``; retention is the writer's job, and
its only non-FIFO writer keeps the top k by one key. The swap::

    rb = TensorDictReplayBuffer(storage=LazyTensorStorage(N), batch_size=256)   # round robin
    rb = TensorDictReplayBuffer(storage=LazyTensorStorage(N), batch_size=256,
                                writer=RetentionWriter(KDE(low, high)))          # eq. 7

The storage keeps the data (any TensorDict, on its device); the writer keeps a retain
:class:`~retain.memory.replay.ReplayMemory` of what retention reads of each item, the flattened
observation and action (``observation_key``, ``action_key``), slot for slot with the storage.
Items retention drops get index -1, as TorchRL's own writers return; samplers (uniform,
``PrioritizedSampler``, ...) work on top unchanged. :func:`dual_buffer` is the paper's pair: a
round-robin buffer and a retention buffer fed the same data, each batch element from the
retention one with probability β.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from retain._checks import require_int, require_number
from retain.memory.mixture import draw_sources, source_order
from retain.memory.policy import RetentionPolicy
from retain.memory.replay import ReplayMemory

try:
    import torch
    from tensordict import TensorDictBase
    from torchrl.data import ReplayBuffer
    from torchrl.data.replay_buffers.writers import Writer
except ImportError as error:  # pragma: no cover - exercised without the extra
    raise ImportError(
        "retain.integrations.torchrl needs torchrl: pip install 'retain[torchrl]'"
    ) from error

__all__ = ["DualReplayBuffer", "RetentionWriter", "dual_buffer"]


class RetentionWriter(Writer):
    """A TorchRL ``Writer`` whose retention policy (KDE, TDE, Reservoir, Expl, FIFO or one of
    your own) picks the slot each new item overwrites once the storage is full.

    Args:
        retention: the retain retention policy.
        observation_key, action_key: the TensorDict entries retention reads (flattened per item
            and concatenated, observation first: KDE's bounds cover those numbers in that
            order). ``reward_key`` is stored too when present (policies may read it).
        seed: seed of the policy's draws (Reservoir's coin flips).
    """

    def __init__(
        self,
        retention: RetentionPolicy,
        *,
        observation_key: Any = "observation",
        action_key: Any = "action",
        reward_key: Any = ("next", "reward"),
        seed: int = 0,
    ) -> None:
        super().__init__()
        self.retention = retention
        self.observation_key, self.action_key, self.reward_key = (
            observation_key,
            action_key,
            reward_key,
        )
        self.seed = require_int("seed", seed, 0, 2**32 - 1)
        self.memory: ReplayMemory | None = None
        self._writes = 0

    @property
    def _write_count(self) -> int:
        return self._writes

    @_write_count.setter
    def _write_count(self, value: int) -> None:
        self._writes = int(value)

    def register_storage(self, storage: Any) -> None:
        """Attach the storage (one dimension: one item per slot)."""
        if storage.ndim > 1:
            raise ValueError(
                "RetentionWriter needs a storage of one dimension (ndim=1): retention picks "
                "one slot per item; flatten batches of trajectories with data.reshape(-1)"
            )
        super().register_storage(storage)

    def _columns(self, data: Any) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        if not isinstance(data, TensorDictBase):
            raise TypeError(f"RetentionWriter needs TensorDict data, got {type(data).__name__}")
        if data.batch_dims != 1:
            raise ValueError(f"expected a batch of items (B,), got batch_size {data.batch_size}")
        n = data.batch_size[0]
        columns = []
        for key in (self.observation_key, self.action_key):
            if key not in data.keys(include_nested=True):
                raise KeyError(f"RetentionWriter reads {key!r}, which the data does not hold")
            columns.append(data.get(key).detach().reshape(n, -1).to("cpu", torch.float32).numpy())
        if self.reward_key in data.keys(include_nested=True):
            reward = data.get(self.reward_key).detach().reshape(n, -1)[:, 0]
            reward = reward.to("cpu", torch.float32).numpy()
        else:
            reward = np.zeros(n, np.float32)
        return columns[0], columns[1], reward

    def _memory_for(self, observations: np.ndarray, actions: np.ndarray) -> ReplayMemory:
        if self.memory is None:
            capacity = self._storage.max_size
            self.memory = ReplayMemory(
                capacity,
                state_dim=observations.shape[1],
                action_dim=actions.shape[1],
                retention=self.retention,
                seed=self.seed,
            )
        return self.memory

    def add(self, data: Any) -> int:
        """Offer one item; returns its slot, or -1 if retention dropped it."""
        return int(self.extend(data.unsqueeze(0))[0])

    def extend(self, data: Any) -> torch.Tensor:
        """Offer a batch of items (B,), in order; returns the slot of each (-1: dropped), long
        (B,). Bad data (a missing key, NaN) raises before anything changes."""
        observations, actions, rewards = self._columns(data)
        memory = self._memory_for(observations, actions)
        # A host copy of the memory, restored if the storage refuses the data (numpy copies:
        # no compiled dispatch per leaf, half the time of a write otherwise).
        before = jax.tree.map(np.array, memory.state)
        slots = np.asarray(memory.add_batch(observations, actions, rewards, observations))
        try:
            # An item overwritten later in the same batch never reaches the storage.
            last = {int(s): i for i, s in enumerate(slots) if s >= 0}
            out = torch.full((len(slots),), -1, dtype=torch.long)
            if last:
                where = torch.as_tensor(list(last), dtype=torch.long)
                rows = torch.as_tensor(list(last.values()), dtype=torch.long)
                self._storage.set(where, data[rows])
                out[rows] = where
                for entity in self._storage._attached_entities_iter():
                    entity.mark_update(where)
            self._writes += len(last)
        except Exception:
            with jax.enable_x64(True):  # float64 KDE state stays float64
                memory.replace_state(jax.tree.map(jnp.asarray, before))  # both unchanged
            raise
        return out

    def _empty(self, empty_write_count: bool = True) -> None:
        self.memory = None  # a fresh memory at the next write
        if empty_write_count:
            self._writes = 0

    def state_dict(self) -> dict[str, Any]:
        """The writer's state: the retain memory (as its checksummed file's bytes) and counts."""
        payload = None if self.memory is None else self.memory.to_bytes()
        return {"memory": payload, "write_count": self._writes}

    def load_state_dict(self, state_dict: dict[str, Any]) -> None:
        """Restore :meth:`state_dict`'s state (a damaged memory is refused, naming it)."""
        payload = state_dict["memory"]
        self.memory = None if payload is None else ReplayMemory.from_bytes(payload, "the writer")
        self._writes = int(state_dict.get("write_count", 0))

    def dumps(self, path: Any) -> None:
        """Write the state into directory ``path`` (TorchRL's ``ReplayBuffer.dumps`` calls it)."""
        path = Path(path).absolute()
        path.mkdir(parents=True, exist_ok=True)
        if self.memory is not None:
            self.memory.save(path / "memory.npz")
        (path / "metadata.json").write_text(
            json.dumps({"write_count": self._writes, "memory": self.memory is not None})
        )

    def loads(self, path: Any) -> None:
        """Read the state :meth:`dumps` wrote into ``path``."""
        path = Path(path).absolute()
        metadata = json.loads((path / "metadata.json").read_text())
        self.memory = ReplayMemory.load(path / "memory.npz") if metadata["memory"] else None
        self._writes = int(metadata["write_count"])

    def __repr__(self) -> str:
        size = 0 if self.memory is None else len(self.memory)
        return f"{type(self).__name__}({self.retention!r}, size={size})"


class DualReplayBuffer:
    """Two TorchRL buffers fed the same data: ``recent`` (round robin) and ``retained`` (a
    :class:`RetentionWriter`); each sampled element comes from ``retained`` with probability
    ``beta`` (retain's mixture, :func:`~retain.memory.mixture.draw_sources`)."""

    def __init__(self, recent: ReplayBuffer, retained: ReplayBuffer, beta: float, seed: int):
        self.recent, self.retained = recent, retained
        self.beta = require_number("beta", beta, 0.0, 1.0)
        self._seed, self._draws = require_int("seed", seed, 0), 0

    def extend(self, data: Any) -> None:
        """Offer ``data`` (B,) to both buffers."""
        self.retained.extend(data)
        self.recent.extend(data)

    def __len__(self) -> int:
        return len(self.recent)

    def sample(self, batch_size: int) -> Any:
        """``batch_size`` items, each from the retained buffer with probability β (while it
        holds any), else from the recent one, in the order drawn; the entry ``"source"`` says
        which (1 = retained)."""
        require_int("batch_size", batch_size, 1)
        if len(self.recent) == 0:
            raise ValueError("cannot sample from an empty buffer; extend it first")
        source = draw_sources(
            (len(self.recent), len(self.retained)),
            (1.0 - self.beta, self.beta),
            self._seed,
            self._draws,
            batch_size,
        )
        self._draws += 1
        k = int(source.sum())
        parts = []
        if batch_size - k:
            part = self.recent.sample(batch_size - k)
            part["source"] = torch.zeros(batch_size - k, dtype=torch.long)
            parts.append(part)
        if k:
            part = self.retained.sample(k)
            part["source"] = torch.ones(k, dtype=torch.long)
            parts.append(part)
        joined = torch.cat(parts) if len(parts) > 1 else parts[0]
        # the parts hold the recent elements, then the retained: each back to its place
        return joined[torch.as_tensor(source_order(source))]


def dual_buffer(
    retention: RetentionPolicy,
    size: int,
    *,
    beta: float = 0.25,
    recent_size: int | None = None,
    seed: int = 0,
    **writer_keys: Any,
) -> DualReplayBuffer:
    """The paper's pair over ``LazyTensorStorage``: a round-robin buffer of ``recent_size``
    (default ``size``) and a ``retention`` buffer of ``size``, mixed by β. ``writer_keys``:
    :class:`RetentionWriter`'s keys. ValueError for sizes < 1 or β outside [0, 1]."""
    from torchrl.data import LazyTensorStorage, TensorDictReplayBuffer

    size = require_int("size", size, 1)
    recent_size = size if recent_size is None else require_int("recent_size", recent_size, 1)
    writer = RetentionWriter(retention, seed=seed, **writer_keys)
    # Each buffer samples from its own generator, derived from the seed (not torch's global).
    recent = TensorDictReplayBuffer(
        storage=LazyTensorStorage(recent_size), generator=torch.Generator().manual_seed(seed)
    )
    retained = TensorDictReplayBuffer(
        storage=LazyTensorStorage(size),
        writer=writer,
        generator=torch.Generator().manual_seed(seed + 1),
    )
    return DualReplayBuffer(recent, retained, beta, seed)
