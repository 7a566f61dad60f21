"""Results directories: written atomically, read back with their checksums verified.

A results directory holds ``config.json`` (the full config), ``metrics.npz`` (per-trial,
per-evaluation arrays), ``metrics.csv.gz`` (the same as a tidy long table: trial, episode,
metric, value) and ``manifest.json`` (format, version, what, when, how long, the versions that
made it, the numerics fingerprint of :mod:`retain.numerics`, and a checksum of each file). It
is staged in a sibling and renamed into place (:func:`retain.persist.write_atomic_dir`), so a
reader never sees half a result.
"""

from __future__ import annotations

import contextlib
import dataclasses
import gzip
import importlib.metadata
import io
import json
import os
import platform
import time
import warnings
from pathlib import Path
from typing import Any

import jax
import numpy as np

import retain
from retain.engine.config import TrainConfig
from retain.envs.task import evaluation_sets, score_unit
from retain.intervals import LEVEL, mean_ci
from retain.memory.diagnostics import KernelHealth
from retain.memory.policy import UnknownPolicyError
from retain.numerics import fingerprint
from retain.persist import check_record, remove_stale_staging, sha256, write_atomic_dir

RESULT_FORMAT = "retain.train-result"
RESULT_VERSION = 1

#: The distributions whose versions a manifest records (when installed).
RECORDED_PACKAGES = (
    "jax",
    "jaxlib",
    "numpy",
    "optax",
    "gymnasium",
    "torch",
    "stable-baselines3",
    "ray",
)


def installed_versions() -> dict[str, str]:
    """Python's version and the installed version of each of :data:`RECORDED_PACKAGES`."""
    versions = {"python": platform.python_version()}
    for name in RECORDED_PACKAGES:
        with contextlib.suppress(importlib.metadata.PackageNotFoundError):  # an absent extra
            versions[name] = importlib.metadata.version(name)
    return versions


__all__ = [
    "RESULT_FORMAT",
    "RESULT_VERSION",
    "TIDY_COLUMNS",
    "RunResult",
    "csv_bytes",
    "estimate_result_bytes",
    "installed_versions",
    "join_named",
    "read_result",
    "remove_stale_staging",
    "tidy_columns",
    "tidy_csv",
    "write_result",
]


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
    :func:`~retain.engine.training.saturation`); None in results written before it was recorded."""
    numerics: dict[str, Any] | None = None
    """The numerics fingerprint recorded with a result read back (:mod:`retain.numerics`); None
    for results written before fingerprints were recorded, and for a result not yet written."""
    kernel: dict[str, np.ndarray] = dataclasses.field(default_factory=dict)
    """At the end of training, each density-keeping memory's kernel health
    (:func:`~retain.memory.diagnostics.kernel_health`) by name ("memory-1-kde": the layout's
    second memory; "passive-kde"): (trials, 3) of (median neighbours' kernel mass, share of
    isolated experiences, the kernel constant C; NaN where not recorded). Empty in results
    written before it was recorded."""
    filled: dict[str, np.ndarray] = dataclasses.field(default_factory=dict)
    """At the end of training, the share of its slots each learning memory holds, by the same
    names: (trials,). Below 1 the memory never filled, so its retention never chose what to
    overwrite. Empty in results written before it was recorded."""

    @property
    def eval_episodes(self) -> np.ndarray:
        """Episode at which each evaluation was taken, (evaluations,)."""
        return np.arange(self.config.evaluations) * self.config.eval_every

    def summary(self) -> str:
        """One line: final task / generalization performance over trials in the task's unit
        (:func:`~retain.envs.task.score_unit`), what each evaluation ran, and the time."""
        last = max(1, round(0.1 * self.task.shape[1]))
        unit, factor = score_unit(self.config.params, self.config.steps)
        task = mean_ci(factor * self.task[:, -last:].mean(axis=1))
        general = mean_ci(factor * self.generalization[:, -last:].mean(axis=1))
        on_task, on_general = evaluation_sets(self.config.params)
        digits = 3 if factor == 1.0 else 1
        trials = self.task.shape[0]

        def shown(value: tuple[float, float]) -> str:  # one trial has no interval
            return f"{value[0]:.{digits}f}" + (f" ± {value[1]:.{digits}f}" if trials > 1 else "")

        over = f"mean ± {LEVEL:.0%} t-interval over {trials} trials" if trials > 1 else "one trial"
        return (
            f"{self.config.label(self.config.memory)}: "
            f"final task {shown(task)} ({on_task}), generalization {shown(general)} "
            f"({on_general}); {unit}, {over}, last {last} "
            f"evaluation{'s' if last > 1 else ''}; "
            f"{trials} trials x {self.config.episodes} episodes in {self.seconds:.0f} s"
            + "".join(
                f"; kernel of {name}: {self.kernel_health(name).describe()}" for name in self.kernel
            )
            + "".join(
                f"; {name} never filled (it held {share.mean():.0%} of its slots at the end): its "
                "retention never chose what to overwrite"
                for name, share in self.filled.items()
                if np.all(share < 1.0)
            )
        )

    def kernel_health(self, name: str) -> KernelHealth:
        """Memory ``name``'s kernel health over the trials (:attr:`kernel`): the median of the
        trials' neighbours' mass, the mean of their isolated shares, the median of their C."""
        held = self.kernel[name]
        with warnings.catch_warnings():  # a column of NaN (not recorded) stays NaN
            warnings.simplefilter("ignore", RuntimeWarning)
            return KernelHealth(
                float(np.nanmedian(held[:, 0])),
                float(np.nanmean(held[:, 1])),
                float(np.nanmedian(held[:, 2])),
            )


def join_named(parts: list[dict[str, np.ndarray]]) -> dict[str, np.ndarray]:
    """Per-name arrays of several parts of one run (trial batches, jobs) joined along their
    leading trials axis: the names every part holds, in the first part's order."""
    if not parts:
        return {}
    return {
        name: np.concatenate([part[name] for part in parts], axis=0)
        for name in parts[0]
        if all(name in part for part in parts)
    }


#: Column names of the tidy table (:func:`tidy_columns`).
TIDY_COLUMNS = ("trial", "episode", "metric", "value")


def tidy_columns(result: RunResult) -> dict[str, np.ndarray]:
    """The result as a tidy long-format table, one row per (trial, episode, metric):

    * ``trial``: the trial's index in its configuration (``first_trial`` + row of the arrays);
    * ``episode``: for ``task``, ``generalization``, ``saturation``, the training episodes done
      before that evaluation (0, eval_every, ...); for ``train_reward``, the training episode
      (0-based);
    * ``metric``: ``task`` | ``generalization`` | ``saturation`` | ``train_reward``;
    * ``value``: eq. 10 reward per step (``saturation``: a fraction).

    Returns the four columns as numpy arrays of equal length.
    """
    parts = []
    evaluations = {"task": result.task, "generalization": result.generalization}
    if result.saturation is not None:
        evaluations["saturation"] = result.saturation
    for metric, values in [*evaluations.items(), ("train_reward", result.train_reward)]:
        trials, points = values.shape
        episodes = result.eval_episodes if metric != "train_reward" else np.arange(points)
        parts.append(
            (
                np.repeat(np.arange(trials) + result.first_trial, points),
                np.tile(episodes, trials),
                np.full(trials * points, metric),
                values.reshape(-1).astype(np.float64),
            )
        )
    return {
        name: np.concatenate([part[i] for part in parts]) for i, name in enumerate(TIDY_COLUMNS)
    }


def csv_bytes(columns: dict[str, np.ndarray]) -> bytes:
    """Equally long columns as CSV text, header first, in the columns' order. The last column
    holds the values, written with 9 significant digits: read back as float32, each is exactly
    the stored one."""
    lines = [",".join(columns)]
    for row in zip(*columns.values(), strict=True):
        lines.append(",".join([*(str(v) for v in row[:-1]), f"{row[-1]:.9g}"]))
    return ("\n".join(lines) + "\n").encode()


def tidy_csv(result: RunResult) -> bytes:
    """:func:`tidy_columns` as CSV text (see :func:`csv_bytes`)."""
    return csv_bytes(tidy_columns(result))


#: Bytes of a results directory beside its arrays: config.json, manifest.json, the npz's and the
#: gzip's headers (measured: under 12 KiB), with room to spare.
RESULT_OVERHEAD_BYTES = 64 * 1024
#: Bytes per row of metrics.csv.gz, an upper bound (measured: 7-9 after gzip; 40 uncompressed).
CSV_ROW_BYTES = 40


def estimate_result_bytes(config: TrainConfig, trials: int | None = None) -> int:
    """An upper bound of the disk space of a results directory of ``trials`` trials of
    ``config`` (default: all of them), checked before training
    (:func:`retain.persist.require_room`)."""
    trials = config.trials if trials is None else trials
    evaluations = config.evaluations
    per_trial_values = 3 * evaluations + config.episodes  # task, generalization, saturation
    passive = 3 * config.capacity * config.params.state_box.dim if config.passive else 0
    npz = 4 * trials * (per_trial_values + evaluations + passive)  # + eval_episodes, float32
    npz += 24 * trials * (len(config.layout.memories) + len(config.layout.observers))  # kernel
    return RESULT_OVERHEAD_BYTES + npz + CSV_ROW_BYTES * trials * per_trial_values


def write_result(result: RunResult, out: str | os.PathLike) -> Path:
    """Write ``result`` as a results directory at ``out`` (atomically; replaces an old one)."""
    buffer = io.BytesIO()
    np.savez(
        buffer,
        task=result.task,
        generalization=result.generalization,
        train_reward=result.train_reward,
        eval_episodes=result.eval_episodes,
        **({} if result.saturation is None else {"saturation": result.saturation}),
        **{f"passive_{name}": states for name, states in result.passive.items()},
        **{f"kernel_{name}": health for name, health in result.kernel.items()},
        **{f"filled_{name}": share for name, share in result.filled.items()},
    )
    files = {
        "config.json": json.dumps(result.config.to_dict(), indent=2).encode(),
        "metrics.npz": buffer.getvalue(),
        # for pandas / seaborn: pd.read_csv("metrics.csv.gz"); mtime 0 keeps the bytes reproducible
        "metrics.csv.gz": gzip.compress(tidy_csv(result), mtime=0),
    }
    manifest = {
        "format": RESULT_FORMAT,
        "version": RESULT_VERSION,
        "retain": retain.__version__,
        "jax": jax.__version__,
        "python": platform.python_version(),
        "versions": installed_versions(),
        "machine": platform.machine(),
        # what decides the bits (retain.numerics): results of equal fingerprints are comparable
        # bit for bit, others only statistically
        "numerics": fingerprint(),
        "created": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
        "seconds": result.seconds,
        "trials": [result.first_trial, result.first_trial + result.task.shape[0]],
        "episodes": result.config.episodes,
        "files": {name: sha256(data) for name, data in files.items()},
    }
    files["manifest.json"] = json.dumps(manifest, indent=2).encode()
    return write_atomic_dir(out, files)


def read_result(path: str | os.PathLike) -> RunResult:
    """Read a results directory; ValueError if it is incomplete, corrupted or foreign."""
    path = Path(path)
    try:
        manifest = json.loads((path / "manifest.json").read_text())
        raw = {name: (path / name).read_bytes() for name in ("config.json", "metrics.npz")}
        if (path / "metrics.csv.gz").exists():  # results written before it existed lack it
            raw["metrics.csv.gz"] = (path / "metrics.csv.gz").read_bytes()
    except (OSError, ValueError) as error:
        raise ValueError(f"{path} is not a complete retain result: {error}") from error
    check_record(manifest, str(path), RESULT_FORMAT, RESULT_VERSION, "result")
    checksums = manifest.get("files")
    if not isinstance(checksums, dict):
        raise ValueError(f"{path}/manifest.json is damaged: it lists no checksums")
    for name, data in raw.items():
        if checksums.get(name) != sha256(data):
            raise ValueError(f"{path / name} is corrupted: its checksum does not match")
    try:
        stored = json.loads(raw["config.json"])
        TrainConfig.require_known_policies(stored)  # an import missing, not damage
        config = TrainConfig.from_dict(stored)
        with np.load(io.BytesIO(raw["metrics.npz"]), allow_pickle=False) as data:
            arrays: dict[str, Any] = {k: data[k] for k in data.files}
        seconds, first_trial = float(manifest["seconds"]), int(manifest["trials"][0])
        expected = (config.trials, config.episodes // config.eval_every + 1)
        if not all(k in arrays for k in ("task", "generalization", "train_reward")):
            raise ValueError("metrics.npz lacks task, generalization or train_reward")
    except UnknownPolicyError as error:  # the file is fine: a module is not imported
        raise UnknownPolicyError(
            error.policy_kind, error.name, error.module, error.known, source=str(path)
        ) from None
    except (KeyError, IndexError, TypeError, ValueError) as error:
        raise ValueError(f"{path} is damaged: {error}") from error
    if not 1 <= arrays["task"].shape[0] <= expected[0] or arrays["task"].shape[1:] != expected[1:]:
        raise ValueError(f"{path} is damaged: its metrics do not match its config")
    if "saturation" in arrays and arrays["saturation"].shape != arrays["task"].shape:
        raise ValueError(f"{path} is damaged: its saturation does not match its metrics")

    def named(prefix: str) -> dict[str, np.ndarray]:  # the members "PREFIX_NAME" by NAME
        return {k[len(prefix) :]: v for k, v in arrays.items() if k.startswith(prefix)}

    kernel = named("kernel_")
    if any(v.shape not in {(arrays["task"].shape[0], k) for k in (2, 3)} for v in kernel.values()):
        raise ValueError(f"{path} is damaged: its kernel health does not match its metrics")
    # results written before the kernel constant was recorded: not known
    kernel = {
        name: v if v.shape[1] == 3 else np.pad(v, ((0, 0), (0, 1)), constant_values=np.nan)
        for name, v in kernel.items()
    }
    filled = named("filled_")
    if any(v.shape != arrays["task"].shape[:1] for v in filled.values()):
        raise ValueError(f"{path} is damaged: its memories' fill does not match its metrics")
    return RunResult(
        config=config,
        task=arrays["task"],
        generalization=arrays["generalization"],
        train_reward=arrays["train_reward"],
        seconds=seconds,
        first_trial=first_trial,
        passive=named("passive_"),
        saturation=arrays.get("saturation"),
        numerics=manifest.get("numerics"),
        kernel=kernel,
        filled=filled,
    )
