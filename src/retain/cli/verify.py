"""``retain verify``: re-run a sample of a stored sweep's jobs here and compare."""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Literal

import tyro

from retain.cli._common import Imports, import_policies


@dataclasses.dataclass(frozen=True)
class VerifyCommand:
    """Re-run a sample of a stored reproduction's or study's jobs on this machine and compare:
    bit for bit where the numerics fingerprint is the one that made them, else their
    distributions (Welch tests against the stored trials) and the claims' verdicts. Exit code
    1 where a job disagrees (this machine's trials differ), 2 where every job agrees but a
    fragile verdict moved."""

    dir: tyro.conf.Positional[Path]
    """A directory `retain reproduce` or `retain study` wrote (e.g. studies/...)."""
    jobs: int = 3
    """How many jobs to re-run (one per configuration, chosen with --sample-seed)."""
    sample_seed: int = 0
    """Seed of the choice of jobs."""
    workers: int | Literal["auto"] = 1
    """Jobs run at once, each in its own process pinned to its own cores; auto = one per core."""
    keep: Path | None = None
    """Keep the re-run copy of the directory here (default: a temporary directory, removed)."""
    progress: bool = True
    """Show progress bars."""
    imports: Imports = ()
    """Modules that register your own policies or agents, imported before the jobs are read."""


def verify(command: VerifyCommand) -> None:
    """Run ``retain verify``: print the table; exit 1 where a job disagrees, 2 where only a
    verdict moved."""
    from retain.experiments.verify import verify as verify_directory

    import_policies(command.imports)
    found = verify_directory(
        command.dir,
        jobs=command.jobs,
        seed=command.sample_seed,
        workers=command.workers,
        progress=command.progress,
        keep=command.keep,
    )
    print(found.table())
    if found.outcome != "agrees":
        raise SystemExit(1 if found.outcome == "differs" else 2)
