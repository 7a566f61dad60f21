"""What several ``retain`` subcommands share: ``--import``, the done and claims lines, a
flag's value read from raw arguments."""

from __future__ import annotations

import itertools
import sys
from pathlib import Path
from typing import Annotated, Any

import tyro

#: ``--import MODULE ...``: modules that register one's own policies (``register_retention``),
#: imported before results holding them are read. A package can declare them instead, in the
#: ``retain.policies`` entry-point group, and nothing need be passed.
Imports = Annotated[tuple[str, ...], tyro.conf.arg(name="import", metavar="MODULE")]


def import_policies(modules: tuple[str, ...]) -> None:
    """Import each module of ``--import`` (so the policies it registers are known);
    ValueError naming the module if it cannot be imported."""
    import importlib
    import os

    if modules and "" not in sys.path and os.getcwd() not in sys.path:
        sys.path.insert(0, os.getcwd())  # as `python -m` does: a module beside the user's files
    for module in modules:
        try:
            importlib.import_module(module)
        except ImportError as error:
            raise ValueError(f"--import {module}: {error}") from error


def _print_done(done: dict[str, float]) -> None:
    print(
        f"{done['ran']} job(s) run, {done['done']} already done, in {done['seconds'] / 60:.1f} min"
    )


def _print_report(path: Path, claims: list, table: list[tuple[str, str, str]]) -> None:
    print(f"\n{'configuration':<34}{'final task':>18}{'final generalization':>24}")
    for label, task, general in table:
        print(f"{label:<34}{task:>18}{general:>24}")
    print(f"\n{'claim':<100} verdict")
    for claim in claims:
        print(f"{claim.statement[:99]:<100} {'supported' if claim.supported else 'not supported'}")
    print(f"\nreport: {path}")


def _argument(args: list[str], flag: str) -> str | None:
    """The value of ``flag`` (e.g. ``--profile``) in ``args`` (last one wins), or None."""
    value = None
    for i, arg in enumerate(args):
        if arg == flag and i + 1 < len(args):
            value = args[i + 1]
        elif arg.startswith(f"{flag}="):
            value = arg.partition("=")[2]
    return value


def _imports_argument(args: list[str]) -> tuple[str, ...]:
    """The modules of ``--import`` in ``args`` (the values up to the next flag)."""
    modules: list[str] = []
    for i, arg in enumerate(args):
        if arg == "--import":
            modules.extend(itertools.takewhile(lambda a: not a.startswith("-"), args[i + 1 :]))
        elif arg.startswith("--import="):
            modules.append(arg.partition("=")[2])
    return tuple(modules)


def sweep_options(command: Any) -> dict[str, Any]:
    """The options every sweep command (reproduce, study, benchmark) passes on to its run:
    ``seed``, ``backend``, ``progress``, ``address`` and ``workers``, as keywords."""
    names = ("seed", "backend", "progress", "address", "workers")
    return {name: getattr(command, name) for name in names}
