"""The ``retain`` command line.

    retain train --memory dual --beta 0.25 --trials 30 --episodes 2000 --seed 0 --out runs/dual
    retain rollout --episodes 5

Each subcommand is a documented config dataclass that tyro turns into flags.

One module per subcommand (:mod:`retain.cli.train`, ...); this one parses and dispatches.
"""

from __future__ import annotations

import re
import sys
from collections.abc import Callable
from typing import Any

import tyro

# each subcommand's module (its config class and the function that runs it); the functions are
# reached through their modules, so that no name of this package hides a module of that name
from retain.cli import (
    benchmark,
    export,
    info,
    optimal,
    report,
    reproduce,
    rollout,
    study,
    train,
    verify,
)
from retain.cli._common import Imports, import_policies
from retain.cli.benchmark import BenchmarkCommand
from retain.cli.export import ExportCommand
from retain.cli.info import InfoCommand
from retain.cli.optimal import OptimalCommand
from retain.cli.report import ReportCommand
from retain.cli.reproduce import ReproduceCommand
from retain.cli.rollout import RolloutConfig
from retain.cli.study import StudyCommand
from retain.cli.train import (
    TRAIN_GROUPS,
    TrainCommand,
    agent_options_of,
    train_command,
    train_config,
    train_defaults,
)
from retain.cli.verify import VerifyCommand
from retain.compile_cache import enable_compile_cache
from retain.persist import OutputError

__all__ = [
    "COMMANDS",
    "TRAIN_GROUPS",
    "BenchmarkCommand",
    "ExportCommand",
    "Imports",
    "InfoCommand",
    "OptimalCommand",
    "ReportCommand",
    "ReproduceCommand",
    "RolloutConfig",
    "StudyCommand",
    "TrainCommand",
    "VerifyCommand",
    "agent_options_of",
    "import_policies",
    "main",
    "train_command",
    "train_config",
    "train_defaults",
]


#: Subcommand name -> (config dataclass, function that runs it).
COMMANDS: dict[str, tuple[type, Callable[[Any], object]]] = {
    "train": (TrainCommand, train.train),
    "reproduce": (ReproduceCommand, reproduce.reproduce),
    "report": (ReportCommand, report.report),
    "study": (StudyCommand, study.study),
    "benchmark": (BenchmarkCommand, benchmark.benchmark),
    "optimal": (OptimalCommand, optimal.optimal),
    "export": (ExportCommand, export.export),
    "rollout": (RolloutConfig, rollout.rollout),
    "verify": (VerifyCommand, verify.verify),
    "info": (InfoCommand, info.info),
}


def _box_sections(box: str) -> list[str]:
    """The text of each section of one of tyro's error boxes (title first), each section's
    wrapped lines joined again. tyro draws the box in UTF-8 or, where stdout is not UTF-8, as
    a title over a rule of dashes; colours are ANSI codes."""
    sections: list[list[str]] = [[]]
    for raw in re.sub(r"\x1b\[[0-9;]*m", "", box).splitlines():
        text = raw.strip().strip("│╭╮╰╯").strip()
        if not text:
            continue
        if not text.strip("─-"):  # a rule between sections (or the box's bottom)
            sections.append([])
        elif raw.strip().startswith("╭"):  # the title, drawn into the top of the box
            sections[-1].append(text.strip("─ "))
            sections.append([])
        else:
            sections[-1].append(text)
    return [" ".join(lines) for lines in sections if lines]


def _usage_error(box: str, command: str) -> str:
    """tyro's multi-line error box as the house style: ``retain <command>: <what is wrong>``,
    then one hint line (the closest option, or the subcommands) pointing to ``--help``."""
    sections = _box_sections(box)
    if len(sections) < 2:
        return box.rstrip()  # not a box: as tyro printed it
    what = sections[1]
    head, sep, rest = what.partition(": ")
    if sep and head.startswith("Error parsing ") and " --" not in head:
        what = rest  # "Error parsing TrainCommand: ...": the config refused a value
    hint = ""
    for section in sections[2:]:
        if section.startswith("Perhaps you meant:"):
            options = [w for w in section.split() if w.startswith("--")]
            hint = f"did you mean {options[0]}? " if options else ""
            break
        if section.startswith("Available subcommands:"):
            hint = f"{section[:1].lower()}{section[1:]}; "
            break
    prog = f"retain {command}" if command else "retain"
    return f"{prog}: {what}\n  {hint}see {prog} --help"


def _parse(args: list[str]) -> Any:
    """The command's config from ``args`` (tyro), a usage error as one line and a hint (exit
    2) rather than tyro's box; --help as tyro prints it."""
    import contextlib
    import io

    command = args[0] if args and args[0] in COMMANDS else ""
    captured = io.StringIO()
    try:
        with contextlib.redirect_stderr(captured):
            return _tyro_parse(args)
    except SystemExit as stop:
        if stop.code in (0, None):
            sys.stderr.write(captured.getvalue())
            raise
        print(_usage_error(captured.getvalue(), command), file=sys.stderr)
        raise SystemExit(2) from None


def _tyro_parse(args: list[str]) -> Any:
    if args[:1] == ["train"]:
        # the agent's defaults, its tuned entry on the task and --profile's values become the
        # defaults, so explicit flags still win
        default = train_command(train_defaults(args[1:]))
        return tyro.cli(
            TrainCommand, args=args[1:], default=default, prog="retain train", description=None
        )
    return tyro.extras.subcommand_cli_from_dict(
        {name: config_type for name, (config_type, _) in COMMANDS.items()},
        args=args,
        prog="retain",
        description="retain: experience retention for deep RL (de Bruin et al., IROS 2016).",
    )


def main(argv: list[str] | None = None) -> None:
    """Entry point of the ``retain`` command."""
    args = sys.argv[1:] if argv is None else argv
    if args in (["--version"], ["-V"]):
        info.info()
        return
    config = _parse(list(args))
    name, run = next(
        (name, run) for name, (kind, run) in COMMANDS.items() if isinstance(config, kind)
    )
    try:
        enable_compile_cache()  # each program compiles once per machine (RETAIN_COMPILE_CACHE)
        run(config)
    except OutputError as error:  # no room or no permission: one line, no traceback
        print(f"retain {name}: {error}", file=sys.stderr)
        raise SystemExit(1) from None
    except (ValueError, MemoryError) as error:  # found past parsing, or a config refused
        print(f"retain {name}: {error}\n  see retain {name} --help", file=sys.stderr)
        raise SystemExit(2) from error
    except KeyboardInterrupt:  # Ctrl-C: a message and the shell's code, not a traceback
        print(
            "retain: interrupted; results already written are kept (reproduce, study, "
            "benchmark and selection resume where they stopped when run again)",
            file=sys.stderr,
        )
        raise SystemExit(130) from None
