"""``retain export``: every result under a directory as one tidy table (CSV or Parquet), or
as TensorBoard scalars.

One row per (run, trial, episode, metric): ``run`` names the configuration (the results
directory relative to the exported one, without its ``trials-XXX-YYY`` part, so that the jobs
of one configuration share a name), then the columns of
:func:`retain.engine.results.tidy_columns`. Read it with ``pandas.read_csv`` /
``read_parquet`` and plot with seaborn, e.g. ``sns.lineplot(data[data.metric == "task"],
x="episode", y="value", hue="run")``.

TensorBoard (``pip install "retain[tb]"``): one TensorBoard run per configuration and trial
(``RUN/trial-007``) and one for the mean over the configuration's trials (``RUN/mean``), each
with a scalar per metric (tag = metric, step = episode); ``tensorboard --logdir OUT``.
"""

from __future__ import annotations

import io
import json
import os
import re
import time
from pathlib import Path
from typing import Literal

import numpy as np

from retain.engine.results import (
    RESULT_FORMAT,
    TIDY_COLUMNS,
    csv_bytes,
    read_result,
    tidy_columns,
)
from retain.persist import require_room, write_atomic, write_atomic_dir

ExportFormat = Literal["csv", "parquet", "tensorboard"]

__all__ = ["export", "find_results", "run_name", "tensorboard_files"]

_TRIALS = re.compile(r"trials-\d+-\d+")


def find_results(root: str | os.PathLike) -> list[Path]:
    """Every results directory at or below ``root`` (those with a retain result manifest),
    sorted. ValueError if ``root`` is not a directory or holds none."""
    root = Path(root)
    if not root.is_dir():
        raise ValueError(f"{root} is not a directory")
    found = []
    for manifest in sorted(root.rglob("manifest.json")):
        if any(part.startswith(".") for part in manifest.relative_to(root).parts):
            continue  # a writer's staging directory
        try:
            if json.loads(manifest.read_text()).get("format") == RESULT_FORMAT:
                found.append(manifest.parent)
        except (OSError, ValueError, AttributeError):
            continue
    if not found:
        raise ValueError(f"{root} holds no retain results (no results directory below it)")
    return found


def run_name(result_dir: Path, root: Path) -> str:
    """The configuration's name: ``result_dir`` relative to ``root``, without a trailing
    ``trials-XXX-YYY`` (one job's share of the trials); "." for ``root`` itself."""
    relative = result_dir.relative_to(root)
    if relative.parts and _TRIALS.fullmatch(relative.parts[-1]):
        relative = relative.parent
    return relative.as_posix()


def export(
    root: str | os.PathLike, format: ExportFormat = "csv", out: str | os.PathLike | None = None
) -> Path:
    """Write every result under ``root`` as one tidy table, or as TensorBoard event files;
    returns what was written (default ``root/metrics.csv``, ``root/metrics.parquet`` or the
    directory ``root/tensorboard``). ValueError (and nothing written) if a result is damaged,
    the format is unknown, or the format's libraries are missing.
    """
    if format not in ("csv", "parquet", "tensorboard"):
        raise ValueError(f"format must be 'csv', 'parquet' or 'tensorboard', got {format!r}")
    root = Path(root)
    default = root / ("tensorboard" if format == "tensorboard" else f"metrics.{format}")
    out = default if out is None else Path(out)
    if format == "parquet":
        try:
            import pandas as pd  # optional: only Parquet needs it
            import pyarrow  # noqa: F401  (pandas writes Parquet through it)
        except ImportError as error:
            raise ValueError(
                "Parquet export needs pandas and pyarrow: pip install pandas pyarrow "
                "(or use --format csv)"
            ) from error
    if format == "tensorboard":
        _require_tensorboard()
    require_room(out.parent, 0, "the export")  # writable, before reading every result
    columns: dict[str, list[np.ndarray]] = {name: [] for name in ("run", *TIDY_COLUMNS)}
    for result_dir in find_results(root):
        table = tidy_columns(read_result(result_dir))
        columns["run"].append(np.full(len(table["value"]), run_name(result_dir, root)))
        for name in TIDY_COLUMNS:
            columns[name].append(table[name])
    merged = {name: np.concatenate(parts) for name, parts in columns.items()}
    if format == "parquet":
        buffer = io.BytesIO()
        pd.DataFrame(merged).to_parquet(buffer, index=False)
        payload = buffer.getvalue()
    elif format == "tensorboard":
        files = tensorboard_files(merged)
        require_room(out.parent, sum(map(len, files.values())), "the export")
        return write_atomic_dir(out, files)
    else:
        payload = csv_bytes(merged)
    require_room(out.parent, len(payload), "the export")
    return write_atomic(out, payload)


def _require_tensorboard() -> None:
    try:
        import tensorboard  # noqa: F401 - optional: only this export needs it
    except ImportError as error:
        raise ValueError(
            'TensorBoard export needs the tb extra: pip install "retain[tb]" (or use --format csv)'
        ) from error


def tensorboard_files(table: dict[str, np.ndarray]) -> dict[str, bytes]:
    """TensorBoard event files for a tidy table (columns run, trial, episode, metric, value):
    ``{"RUN/trial-007/events.out.tfevents.retain": bytes, "RUN/mean/...": bytes, ...}``, one
    scalar series per metric (tag = metric, step = episode); the mean over a configuration's
    trials at each (metric, episode). Needs ``tensorboard``."""
    from tensorboard.compat.proto.event_pb2 import Event
    from tensorboard.compat.proto.summary_pb2 import Summary
    from tensorboard.summary.writer.record_writer import RecordWriter

    def events(rows: list[tuple[str, int, float]]) -> bytes:
        buffer = io.BytesIO()
        writer = RecordWriter(buffer)
        wall_time = time.time()
        writer.write(Event(wall_time=wall_time, file_version="brain.Event:2").SerializeToString())
        for metric, episode, value in rows:
            summary = Summary(value=[Summary.Value(tag=metric, simple_value=value)])
            event = Event(wall_time=wall_time, step=int(episode), summary=summary)
            writer.write(event.SerializeToString())
        return buffer.getvalue()

    files = {}
    name = "events.out.tfevents.retain"  # TensorBoard reads files whose name holds "tfevents"
    for run in np.unique(table["run"]):
        here = {column: values[table["run"] == run] for column, values in table.items()}
        prefix = "" if run == "." else f"{run}/"
        metric, episode, value = here["metric"], here["episode"], here["value"]
        for trial in np.unique(here["trial"]):
            rows = here["trial"] == trial
            series = zip(
                metric[rows].tolist(), episode[rows].tolist(), value[rows].tolist(), strict=True
            )
            files[f"{prefix}trial-{int(trial):03d}/{name}"] = events(list(series))
        means = []
        for tag in np.unique(metric):
            rows = metric == tag
            episodes, which = np.unique(episode[rows], return_inverse=True)
            mean = np.bincount(which, value[rows]) / np.bincount(which)
            means += [
                (str(tag), e, m) for e, m in zip(episodes.tolist(), mean.tolist(), strict=True)
            ]
        files[f"{prefix}mean/{name}"] = events(means)
    return files
