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
from retain._files import fsync_directory, pid_alive
from retain._resources import require_fits, tree_bytes
from retain.engine.config import TrainConfig
from retain.engine.train import (
    PASSIVE,
    Metrics,
    block,
    evaluate,
    init_trial,
    knobs,
    structural,
    trial_keys,
)
from retain.envs import GENERALIZATION_STARTS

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
    first_trial: int = 0
    """Index of the first trial held (a sweep job holds trials first_trial.. of the config)."""
    passive: dict[str, np.ndarray] = dataclasses.field(default_factory=dict)
    """With ``config.passive``: the final states held by each passive memory (Fig. 4), by name
    ("fifo", "tde", "kde"), shape (trials, filled slots, 2)."""
    saturation: np.ndarray | None = None
    """(trials, evaluations): fraction of saturated actor outputs over the state grid (see
    :func:`~retain.engine.train.saturation`); None in results written before it was recorded."""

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
            f"{self.task.shape[0]} trials x {self.config.episodes} episodes in {self.seconds:.0f} s"
        )


def compiled(config: TrainConfig, vmapped: bool = True):
    """(init(keys, knobs), evaluate, block) for ``config``, jitted, over trials if ``vmapped``.

    Configs that differ only in traced values (α, β) share one compiled program.
    """
    return _compiled(structural(config), vmapped)


@functools.cache
def _compiled(config: TrainConfig, vmapped: bool):
    init = functools.partial(init_trial, config)
    ev = lambda trial: evaluate(config, trial.agent.actor)  # noqa: E731
    step = functools.partial(block, config)
    if vmapped:
        init, ev, step = jax.vmap(init, in_axes=(0, None)), jax.vmap(ev), jax.vmap(step)
    return jax.jit(init), jax.jit(ev), jax.jit(step, donate_argnums=0)


def estimate_bytes(config: TrainConfig, trials: int | None = None) -> int:
    """RAM that training ``trials`` trials of ``config`` at once needs: the trial states (networks,
    optimizers, every memory) and the metrics, computed from shapes without allocating."""
    trials = config.trials if trials is None else trials
    with jax.enable_x64(True):
        one = jax.eval_shape(
            functools.partial(init_trial, structural(config)), jax.random.key(0), knobs(config)
        )
    evaluations = config.episodes // config.eval_every + 1
    metrics = 4 * (config.episodes + 2 * evaluations * (1 + len(GENERALIZATION_STARTS)))
    return trials * (tree_bytes(one) + metrics)


def require_fits_in_memory(config: TrainConfig, trials: int | None = None) -> None:
    """MemoryError with the estimate if training these trials at once would not fit in RAM."""
    trials = config.trials if trials is None else trials
    require_fits(
        f"training {trials} trials of memory={config.memory!r} (capacity {config.capacity})",
        estimate_bytes(config, trials),
    )


def run(
    config: TrainConfig,
    progress: bool = True,
    vmapped: bool = True,
    trials: tuple[int, int] | None = None,
) -> RunResult:
    """Train the trials of ``config`` with a progress bar; returns numpy metrics.

    ``trials=(i0, i1)`` trains only trials i0..i1-1 (with the keys they have in the full run),
    so a sweep can split a configuration into jobs. ``vmapped=False`` runs the trials one after
    the other (the per-trial loop the benchmark compares against).
    """
    i0, i1 = (0, config.trials) if trials is None else trials
    if not 0 <= i0 < i1 <= config.trials:
        raise ValueError(f"trials must be a range within [0, {config.trials}], got {trials}")
    require_fits_in_memory(config, (i1 - i0) if vmapped else 1)
    began = time.perf_counter()
    blocks = config.episodes // config.eval_every
    with jax.enable_x64(True):
        keys = trial_keys(config)[i0:i1]
        init, ev, step = compiled(config, vmapped)
        bar = tqdm(
            total=config.episodes * (i1 - i0),
            desc=f"train {config.memory} ({i1 - i0} trials)",
            unit="ep",
            disable=not progress,
            unit_scale=True,
        )
        batches = [keys] if vmapped else [keys[i : i + 1] for i in range(i1 - i0)]
        parts: list[Metrics] = []
        passive: list[list[np.ndarray]] = [[] for _ in (PASSIVE if config.passive else ())]
        for batch_keys in batches:
            trial = (
                init(batch_keys, knobs(config)) if vmapped else init(batch_keys[0], knobs(config))
            )
            task0, general0, saturation0 = ev(trial)
            task, general, rewards, saturated = [task0], [general0], [], [saturation0]
            for _ in range(blocks):
                trial, (t, g, r, sat) = step(trial)
                task.append(t)
                general.append(g)
                rewards.append(r)
                saturated.append(sat)
                bar.update(config.eval_every * len(batch_keys))
                bar.set_postfix(task=f"{float(jnp.mean(t)):.2f}", gen=f"{float(jnp.mean(g)):.2f}")
            for i, mem in enumerate(trial.passive):
                states = np.asarray(mem.storage.state)
                sizes = np.atleast_1d(np.asarray(mem.size))
                states = states.reshape(-1, *states.shape[-2:])[:, : int(sizes.min())]
                passive[i].append(states)
            stack = lambda xs: np.atleast_2d(np.stack([np.asarray(x) for x in xs], axis=-1))  # noqa: E731
            parts.append(
                Metrics(
                    task=stack(task),
                    generalization=stack(general),
                    train_reward=np.atleast_2d(
                        np.concatenate([np.asarray(r) for r in rewards], axis=-1)
                    ),
                    saturation=stack(saturated),
                )
            )
        bar.close()
    merged = Metrics(*(np.concatenate(fields, axis=0) for fields in zip(*parts, strict=True)))
    return RunResult(
        config=config,
        task=merged.task,
        generalization=merged.generalization,
        train_reward=merged.train_reward,
        saturation=merged.saturation,
        seconds=time.perf_counter() - began,
        first_trial=i0,
        passive={
            name: np.concatenate(parts_i, axis=0)
            for name, parts_i in zip(PASSIVE, passive, strict=False)
        },
    )


# ------------------------------------------------------------------------------ storage


def _sha256(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()


def remove_stale_staging(folder: str | os.PathLike) -> list[Path]:
    """Delete the staging/retired directories that killed writers left in ``folder``.

    :func:`write_result` stages into ``.NAME.tmp-PID`` and retires replaced results to
    ``.NAME.old-PID``; a SIGKILL can leave either behind. Those of live processes are kept.
    Returns what was removed.
    """
    removed = []
    for path in Path(folder).glob(".*.*-*"):
        kind, _, pid = path.name.rpartition("-")
        stale = kind.endswith((".tmp", ".old")) and pid.isdigit() and not pid_alive(int(pid))
        if stale and path.is_dir():
            shutil.rmtree(path, ignore_errors=True)
            removed.append(path)
    return removed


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
            **({} if result.saturation is None else {"saturation": result.saturation}),
            **{f"passive_{name}": states for name, states in result.passive.items()},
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
            "trials": [result.first_trial, result.first_trial + result.task.shape[0]],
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
        fsync_directory(out.parent)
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
    if not isinstance(manifest, dict) or manifest.get("format") != RESULT_FORMAT:
        raise ValueError(f"{path} is not a retain result (no retain manifest)")
    if manifest.get("version") != RESULT_VERSION:
        raise ValueError(
            f"{path} has result format version {manifest.get('version')!r}; "
            f"this retain reads {RESULT_VERSION}"
        )
    checksums = manifest.get("files")
    if not isinstance(checksums, dict):
        raise ValueError(f"{path}/manifest.json is damaged: it lists no checksums")
    for name, data in raw.items():
        if checksums.get(name) != _sha256(data):
            raise ValueError(f"{path / name} is corrupted: its checksum does not match")
    try:
        config = TrainConfig.from_dict(json.loads(raw["config.json"]))
        with np.load(io.BytesIO(raw["metrics.npz"]), allow_pickle=False) as data:
            arrays: dict[str, Any] = {k: data[k] for k in data.files}
        seconds, first_trial = float(manifest["seconds"]), int(manifest["trials"][0])
        expected = (config.trials, config.episodes // config.eval_every + 1)
        if not all(k in arrays for k in ("task", "generalization", "train_reward")):
            raise ValueError("metrics.npz lacks task, generalization or train_reward")
    except (KeyError, IndexError, TypeError, ValueError) as error:
        raise ValueError(f"{path} is damaged: {error}") from error
    if not 1 <= arrays["task"].shape[0] <= expected[0] or arrays["task"].shape[1:] != expected[1:]:
        raise ValueError(f"{path} is damaged: its metrics do not match its config")
    if "saturation" in arrays and arrays["saturation"].shape != arrays["task"].shape:
        raise ValueError(f"{path} is damaged: its saturation does not match its metrics")
    return RunResult(
        config=config,
        task=arrays["task"],
        generalization=arrays["generalization"],
        train_reward=arrays["train_reward"],
        seconds=seconds,
        first_trial=first_trial,
        passive={k[len("passive_") :]: v for k, v in arrays.items() if k.startswith("passive_")},
        saturation=arrays.get("saturation"),
    )
