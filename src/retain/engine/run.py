"""Drive the engine with progress, and write results directories atomically.

:func:`run` calls the same compiled block function as :func:`~retain.engine.train.train`, one
block (``eval_every`` episodes of every trial) per call, so it can show progress; the results
are bit-identical to the pure, single-program ``train_trials``.

A results directory holds ``config.json`` (the full config), ``metrics.npz`` (per-trial,
per-evaluation arrays) and ``manifest.json`` (what, when, how long, checksums). It is written to
a temporary sibling and renamed into place, so a reader never sees half a result.
"""

from __future__ import annotations

import dataclasses
import functools
import hashlib
import io
import json
import os
import platform
import shutil
import time
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from tqdm.auto import tqdm

import retain
from retain.engine.config import TrainConfig
from retain.engine.train import Metrics, block, evaluate, init_trial, trial_keys

RESULT_FORMAT = "retain.train-result"
RESULT_VERSION = 1


@dataclasses.dataclass(frozen=True)
class RunResult:
    """Metrics of all trials (numpy, leading axis trials) and how long they took."""

    config: TrainConfig
    task: np.ndarray  # (trials, evaluations)
    generalization: np.ndarray  # (trials, evaluations)
    train_reward: np.ndarray  # (trials, episodes)
    seconds: float

    @property
    def eval_episodes(self) -> np.ndarray:
        """Episode at which each evaluation was taken, (evaluations,)."""
        return np.arange(self.config.evaluations) * self.config.eval_every

    def summary(self) -> str:
        """One line: final task / generalization performance over trials, and the time."""
        last = max(1, round(0.1 * self.task.shape[1]))
        task = self.task[:, -last:].mean(axis=1)
        general = self.generalization[:, -last:].mean(axis=1)
        return (
            f"{self.config.memory}: final task {task.mean():.3f} ± {task.std():.3f}, "
            f"generalization {general.mean():.3f} ± {general.std():.3f} "
            f"(mean ± sd over {self.task.shape[0]} trials, last {last} evaluation"
            f"{'s' if last > 1 else ''}); "
            f"{self.config.trials} trials x {self.config.episodes} episodes in {self.seconds:.0f} s"
        )


@functools.cache
def compiled(config: TrainConfig, vmapped: bool = True):
    """(init, evaluate, block) functions for ``config``, jitted, over trials if ``vmapped``."""
    init = functools.partial(init_trial, config)
    ev = lambda trial: evaluate(config, trial.agent.actor)  # noqa: E731
    step = functools.partial(block, config)
    if vmapped:
        init, ev, step = jax.vmap(init), jax.vmap(ev), jax.vmap(step)
    return jax.jit(init), jax.jit(ev), jax.jit(step, donate_argnums=0)


def run(config: TrainConfig, progress: bool = True, vmapped: bool = True) -> RunResult:
    """Train every trial of ``config`` with a progress bar; returns numpy metrics.

    ``vmapped=False`` runs the trials one after the other (the straightforward loop the
    benchmark compares against); the results are the same.
    """
    began = time.perf_counter()
    blocks = config.episodes // config.eval_every
    with jax.enable_x64(True):
        keys = trial_keys(config)
        init, ev, step = compiled(config, vmapped)
        bar = tqdm(
            total=config.episodes * config.trials,
            desc=f"train {config.memory} ({config.trials} trials)",
            unit="ep",
            disable=not progress,
            unit_scale=True,
        )
        batches = [keys] if vmapped else [keys[i : i + 1] for i in range(config.trials)]
        parts: list[Metrics] = []
        for batch_keys in batches:
            trial = init(batch_keys) if vmapped else init(batch_keys[0])
            task0, general0 = ev(trial)
            task, general, rewards = [task0], [general0], []
            for _ in range(blocks):
                trial, (t, g, r) = step(trial)
                task.append(t)
                general.append(g)
                rewards.append(r)
                bar.update(config.eval_every * len(batch_keys))
                bar.set_postfix(task=f"{float(jnp.mean(t)):.2f}", gen=f"{float(jnp.mean(g)):.2f}")
            stack = lambda xs: np.atleast_2d(np.stack([np.asarray(x) for x in xs], axis=-1))  # noqa: E731
            parts.append(
                Metrics(
                    task=stack(task),
                    generalization=stack(general),
                    train_reward=np.atleast_2d(
                        np.concatenate([np.asarray(r) for r in rewards], axis=-1)
                    ),
                )
            )
        bar.close()
    merged = Metrics(*(np.concatenate(fields, axis=0) for fields in zip(*parts, strict=True)))
    return RunResult(
        config=config,
        task=merged.task,
        generalization=merged.generalization,
        train_reward=merged.train_reward,
        seconds=time.perf_counter() - began,
    )


# ------------------------------------------------------------------------------ storage


def _sha256(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()


def write_result(result: RunResult, out: str | os.PathLike) -> Path:
    """Write ``result`` as a results directory at ``out`` (atomically; replaces an old one)."""
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    staging = out.with_name(f".{out.name}.tmp-{os.getpid()}")
    if staging.exists():
        shutil.rmtree(staging)
    staging.mkdir()
    try:
        buffer = io.BytesIO()
        np.savez(
            buffer,
            task=result.task,
            generalization=result.generalization,
            train_reward=result.train_reward,
            eval_episodes=result.eval_episodes,
        )
        files = {
            "config.json": json.dumps(result.config.to_dict(), indent=2).encode(),
            "metrics.npz": buffer.getvalue(),
        }
        manifest = {
            "format": RESULT_FORMAT,
            "version": RESULT_VERSION,
            "retain": retain.__version__,
            "jax": jax.__version__,
            "python": platform.python_version(),
            "machine": platform.machine(),
            "created": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
            "seconds": result.seconds,
            "trials": result.config.trials,
            "episodes": result.config.episodes,
            "files": {name: _sha256(data) for name, data in files.items()},
        }
        files["manifest.json"] = json.dumps(manifest, indent=2).encode()
        for name, data in files.items():
            with open(staging / name, "wb") as handle:
                handle.write(data)
                handle.flush()
                os.fsync(handle.fileno())
        if out.exists():
            retired = out.with_name(f".{out.name}.old-{os.getpid()}")
            os.replace(out, retired)
            os.replace(staging, out)
            shutil.rmtree(retired)
        else:
            os.replace(staging, out)
    finally:
        if staging.exists():
            shutil.rmtree(staging)
    return out


def read_result(path: str | os.PathLike) -> RunResult:
    """Read a results directory; ValueError if it is incomplete, corrupted or foreign."""
    path = Path(path)
    try:
        manifest = json.loads((path / "manifest.json").read_text())
        raw = {name: (path / name).read_bytes() for name in ("config.json", "metrics.npz")}
    except (OSError, ValueError) as error:
        raise ValueError(f"{path} is not a complete retain result: {error}") from error
    if manifest.get("format") != RESULT_FORMAT or manifest.get("version") != RESULT_VERSION:
        raise ValueError(f"{path} is not a retain result of version {RESULT_VERSION}")
    for name, data in raw.items():
        if manifest["files"].get(name) != _sha256(data):
            raise ValueError(f"{path / name} is corrupted: its checksum does not match")
    config = TrainConfig.from_dict(json.loads(raw["config.json"]))
    with np.load(io.BytesIO(raw["metrics.npz"]), allow_pickle=False) as data:
        arrays: dict[str, Any] = {k: data[k] for k in data.files}
    return RunResult(
        config=config,
        task=arrays["task"],
        generalization=arrays["generalization"],
        train_reward=arrays["train_reward"],
        seconds=float(manifest["seconds"]),
    )
