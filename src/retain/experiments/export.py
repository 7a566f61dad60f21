"""``retain export``: every result under a directory as one tidy table (CSV or Parquet).

One row per (run, trial, episode, metric): ``run`` names the configuration (the results
directory relative to the exported one, without its ``trials-XXX-YYY`` part, so that the jobs
of one configuration share a name), then the columns of
:func:`retain.engine.results.tidy_columns`. Read it with ``pandas.read_csv`` /
``read_parquet`` and plot with seaborn, e.g. ``sns.lineplot(data[data.metric == "task"],
x="episode", y="value", hue="run")``.
"""

from __future__ import annotations

import io
import json
import os
import re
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
from retain.persist import write_atomic

ExportFormat = Literal["csv", "parquet"]

__all__ = ["export", "find_results", "run_name"]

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
    """Write every result under ``root`` as one tidy table; returns the file written
    (default ``root/metrics.csv`` or ``root/metrics.parquet``). ValueError (and nothing
    written) if a result is damaged, the format is unknown, or Parquet's libraries are missing.
    """
    if format not in ("csv", "parquet"):
        raise ValueError(f"format must be 'csv' or 'parquet', got {format!r}")
    root = Path(root)
    out = root / f"metrics.{format}" if out is None else Path(out)
    if format == "parquet":
        try:
            import pandas as pd  # optional: only Parquet needs it
        except ImportError as error:
            raise ValueError(
                "Parquet export needs pandas and pyarrow: pip install pandas pyarrow "
                "(or use --format csv)"
            ) from error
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
        return write_atomic(out, buffer.getvalue())
    return write_atomic(out, csv_bytes(merged))
