"""``retain report``: re-render a results directory, or compare several ``retain train`` runs."""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Literal

import tyro

from retain.cli._common import (
    Imports,
    _print_report,
    import_policies,
)


@dataclasses.dataclass(frozen=True)
class ReportCommand:
    """Re-render the figures and report.md of a reproduction directory from stored results (or
    benchmark.md of a `retain benchmark` directory, study.md of a `retain study` one, the
    selection table of a `retain reproduce selection` one), or draw one `retain train --out`
    run's learning curves and summary. Given several `retain train --out` runs of one task,
    draw them in one figure and test each one's final scores against the first's."""

    dirs: tyro.conf.Positional[tuple[Path, ...]]
    """The directory a `retain reproduce`, `retain study`, `retain benchmark` or `retain train
    --out` wrote; or several `retain train --out` directories to compare (the first is the
    baseline)."""
    band: Literal["t", "iqm"] = "t"
    """Confidence bands: mean and 90% t-interval, or IQM and a 90% bootstrap interval."""
    to: Path = Path("comparison")
    """Where a comparison of several runs writes comparison.md and comparison.png."""
    imports: Imports = ()
    """Modules that register your own policies, imported before the results are read."""

    @property
    def out(self) -> Path:
        """The one directory to re-render."""
        return self.dirs[0]


def report(command: ReportCommand) -> None:
    """Run ``retain report``."""
    from retain.experiments.report import (
        is_result_directory,
        render,
        render_comparison,
        render_result,
        verdict,
    )

    import_policies(command.imports)
    if not command.dirs:
        raise ValueError(
            "give the directory to re-render, or several `retain train --out` directories to "
            "compare"
        )
    if len(command.dirs) > 1:  # runs to compare
        path, rows = render_comparison(list(command.dirs), command.to, band=command.band)
        print(f"\n{'run':<24}{'trials':>7}{'final task':>22}{'final generalization':>24}")
        for row in rows:
            print(f"{row.name:<24}{row.trials:>7}{row.task:>22}{row.generalization:>24}")
        baseline = rows[0].name
        for row in rows[1:]:
            (dt, pt), (dg, pg) = row.task_difference, row.generalization_difference
            print(
                f"{row.name} against {baseline}: task {dt:+.3f}, {verdict(dt, pt)}; "
                f"generalization {dg:+.3f}, {verdict(dg, pg)}"
            )
        print(f"\nreport: {path} (learning curves: {path.with_name('comparison.png')})")
        return
    if (command.out / "benchmark.json").exists():  # a `retain benchmark` directory
        from retain.experiments.benchmark_report import render_benchmark

        print(f"benchmark report: {render_benchmark(command.out)}")
        return
    if (command.out / "study.json").exists():  # a `retain study` directory
        from retain.experiments.study_report import render_study

        print(f"study report: {render_study(command.out)}")
        return
    if (command.out / "selection.json").exists():  # a `retain reproduce selection` directory
        from retain.experiments.selection import render_selection, stored_selection

        print(f"selection report: {render_selection(command.out, *stored_selection(command.out))}")
        return
    if is_result_directory(command.out):  # one `retain train --out` run
        path, table = render_result(command.out, band=command.band)
        print(f"\n{'':<20}{'task':>20}{'generalization':>24}")
        for what, task, general in table:
            print(f"{what:<20}{task:>20}{general:>24}")
        print(f"\nreport: {path} (learning curves: {path.with_name('learning_curves.png')})")
        return
    _print_report(*render(command.out, band=command.band))
