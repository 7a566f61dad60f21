"""``retain export``: a results directory as CSV."""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Literal

import tyro

from retain.cli._common import (
    Imports,
    import_policies,
)


@dataclasses.dataclass(frozen=True)
class ExportCommand:
    """Write every result under DIR (a results, reproduction or study directory) as one tidy
    table (run, trial, episode, metric, value) or as TensorBoard scalars."""

    dir: tyro.conf.Positional[Path]
    """The directory to export (searched recursively for results)."""
    format: Literal["csv", "parquet", "tensorboard"] = "csv"
    """csv; parquet (needs pandas and pyarrow); tensorboard (event files, one run per
    configuration and trial plus the mean; needs the tb extra)."""
    out: Path | None = None
    """What to write; default DIR/metrics.csv, DIR/metrics.parquet or the directory
    DIR/tensorboard."""
    imports: Imports = ()
    """Modules that register your own policies, imported before the results are read."""


def export(command: ExportCommand) -> None:
    """Run ``retain export``."""
    from retain.experiments.export import export as export_table

    import_policies(command.imports)

    path = export_table(command.dir, command.format, command.out)
    print(f"written to {path}")
