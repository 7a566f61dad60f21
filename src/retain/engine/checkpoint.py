"""Checkpoints of one run in progress, so that a killed ``retain train`` resumes where it stopped.

A checkpoint holds a run's trial state after a block of episodes (every network, optimizer,
memory and key; :class:`~retain.engine.training.TrialState`) and the metrics of the blocks done.
The state is the same pytree the next block starts from, so a resumed run gives the bits of an
uninterrupted one (tested). It is written atomically (:func:`retain.persist.write_atomic_dir`),
with the config it belongs to and a checksum; one that is damaged, or of another run, is refused
by name rather than resumed from.
"""

from __future__ import annotations

import io
import json
import os
from pathlib import Path
from typing import Any

import jax
import numpy as np

from retain.engine.config import TrainConfig
from retain.persist import check_record, sha256, write_atomic_dir

__all__ = [
    "CHECKPOINT_FORMAT",
    "CHECKPOINT_SECONDS",
    "CHECKPOINT_VERSION",
    "Checkpoint",
    "read_checkpoint",
]

CHECKPOINT_FORMAT = "retain.train-checkpoint"
CHECKPOINT_VERSION = 1
#: Seconds between a run's checkpoints by default: a write of a wide agent's state and a
#: memory of 1e6 experiences takes a few seconds.
CHECKPOINT_SECONDS = 120.0


def _is_key(leaf: Any) -> bool:
    return hasattr(leaf, "dtype") and jax.dtypes.issubdtype(leaf.dtype, jax.dtypes.prng_key)


class Checkpoint:
    """What a run in progress writes after each block: its trial state and metrics so far."""

    def __init__(self, path: str | os.PathLike, config: TrainConfig, trials: tuple[int, int]):
        self.path = Path(path)
        # as JSON reads it back (tuples as lists), so a stored identity compares equal
        self._identity = json.loads(json.dumps({"config": config.to_dict(), "trials": trials}))

    def write(self, trial: Any, blocks: int, metrics: dict[str, list[np.ndarray]]) -> None:
        """Replace the checkpoint with ``trial`` (the state after ``blocks`` blocks) and the
        metrics of those blocks (name -> one array per evaluation or block, as the driver
        collects them)."""
        leaves = jax.tree_util.tree_leaves(trial)
        arrays = {
            f"leaf_{i}": np.asarray(jax.random.key_data(x) if _is_key(x) else x)
            for i, x in enumerate(leaves)
        }
        for name, values in metrics.items():
            for i, value in enumerate(values):
                arrays[f"metric_{name}_{i}"] = np.asarray(value)
        buffer = io.BytesIO()
        np.savez(buffer, **arrays)
        payload = buffer.getvalue()
        record = {
            "format": CHECKPOINT_FORMAT,
            "version": CHECKPOINT_VERSION,
            **self._identity,
            "blocks": blocks,
            "leaves": len(leaves),
            "metrics": {name: len(values) for name, values in metrics.items()},
            "state.npz": sha256(payload),
        }
        write_atomic_dir(
            self.path, {"checkpoint.json": json.dumps(record).encode(), "state.npz": payload}
        )

    def read(self, template: Any) -> tuple[Any, int, dict[str, list[np.ndarray]]] | None:
        """(trial state, blocks done, metrics) from the checkpoint, with ``template``'s pytree
        structure and key types (a freshly initialized trial of this run); None if there is no
        checkpoint. ValueError naming the checkpoint if it is damaged or of another run."""
        if not self.path.exists():
            return None
        record, arrays = read_checkpoint(self.path)
        if {k: record.get(k) for k in self._identity} != self._identity:
            raise ValueError(
                f"{self.path} is a checkpoint of another run (another config or trials); "
                "remove it to start this one afresh"
            )
        leaves, structure = jax.tree_util.tree_flatten(template)
        if record.get("leaves") != len(leaves):
            raise ValueError(f"{self.path} does not match this run's state; remove it")
        restored = []
        for i, like in enumerate(leaves):
            held = arrays[f"leaf_{i}"]
            if _is_key(like):
                value = jax.random.wrap_key_data(held, impl=jax.random.key_impl(like))
            else:
                value = jax.numpy.asarray(held, like.dtype)
            if value.shape != like.shape:
                raise ValueError(f"{self.path} does not match this run's state; remove it")
            restored.append(value)
        metrics = {
            name: [arrays[f"metric_{name}_{i}"] for i in range(count)]
            for name, count in record["metrics"].items()
        }
        return jax.tree_util.tree_unflatten(structure, restored), int(record["blocks"]), metrics


def read_checkpoint(path: str | os.PathLike) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
    """A checkpoint directory's record and arrays; ValueError if it is incomplete or damaged."""
    path = Path(path)
    try:
        record = json.loads((path / "checkpoint.json").read_text())
        payload = (path / "state.npz").read_bytes()
    except (OSError, ValueError) as error:
        raise ValueError(f"{path} is not a complete checkpoint ({error}); remove it") from error
    check_record(record, str(path), CHECKPOINT_FORMAT, CHECKPOINT_VERSION, "checkpoint")
    if record.get("state.npz") != sha256(payload):
        raise ValueError(f"{path}/state.npz is corrupted: its checksum does not match; remove it")
    with np.load(io.BytesIO(payload), allow_pickle=False) as data:
        return record, {k: data[k] for k in data.files}
