"""``retain train``: its flags, built from :class:`~retain.engine.config.TrainConfig`'s own
fields, types and docstrings, and the run."""

from __future__ import annotations

import dataclasses
import itertools
import shutil
import typing
from pathlib import Path
from typing import Annotated, Any

import tyro

from retain._checks import require_number
from retain.cli._common import (
    _argument,
    _imports_argument,
    import_policies,
)
from retain.engine.checkpoint import CHECKPOINT_SECONDS
from retain.engine.config import TrainConfig
from retain.engine.profiles import PROFILES, ProfileName, profile_config
from retain.persist import OutputError, require_room


def _field_docs(cls: type) -> dict[str, str]:
    """The docstring under each field of the dataclass ``cls``, read from its source (what
    tyro shows for a field of a class it reads itself)."""
    import ast
    import inspect
    import textwrap

    body = ast.parse(textwrap.dedent(inspect.getsource(cls))).body[0].body
    docs = {}
    for field, doc in itertools.pairwise(body):
        if (
            isinstance(field, ast.AnnAssign)
            and isinstance(field.target, ast.Name)
            and isinstance(doc, ast.Expr)
            and isinstance(doc.value, ast.Constant)
            and isinstance(doc.value.value, str)
        ):
            docs[field.target.id] = inspect.cleandoc(doc.value.value)
    return docs


#: ``retain train --help`` shows the common options first, then these groups; every flag keeps
#: its name (``--rank-alpha``, not ``--jmlr.rank-alpha``).
TRAIN_GROUPS: dict[str, tuple[str, tuple[str, ...]]] = {
    "jmlr": (
        "The authors' 2018 study (JMLR): stochastic-rank retention (expl, tde-rank), rank-based "
        "and FIS sampling, the parts of a synthetic experience.",
        ("rank_alpha", "per_rank_alpha", "is_beta", "is_beta_final", "fis_reuse", "synthetic"),
    ),
    "advanced": (
        "Advanced: the KDE kernel, a rising β, prioritized sampling, passive memories, and the "
        "simulator's open choices (docs/protocol.md).",
        (
            "kde_c",
            "beta_final",
            "beta_ramp_episodes",
            "per_alpha",
            "per_beta",
            "passive",
            "replacement",
            "substeps",
            "coil_origin",
            "rail_bounce",
            "rail_penalty",
            "reward_scale",
        ),
    ),
}


#: TrainConfig fields the command line does not set (a MemoryLayout and a task's params object
#: are Python API only).
_NOT_ON_THE_COMMAND_LINE = ("memories", "task_params", "agent_options")


def _option(hints: dict, docs: dict, name: str, default: Any) -> tuple:
    """A make_dataclass field for TrainConfig's ``name``: its type, help and ``default``."""
    kind = Annotated[hints[name], tyro.conf.arg(help=docs.get(name))]
    if dataclasses.is_dataclass(default):  # a group (exploration: the agent's, resolved)
        return name, type(default), dataclasses.field(default_factory=lambda: default)
    return name, kind, dataclasses.field(default=default)


def _train_command_class() -> type:
    """TrainCommand, built from TrainConfig's own fields, types and docstrings (nothing copied
    by hand): the common options, the groups of :data:`TRAIN_GROUPS`, and out, progress,
    profile."""
    hints = typing.get_type_hints(TrainConfig)
    docs = _field_docs(TrainConfig)
    defaults = TrainConfig()
    grouped = {name for _, names in TRAIN_GROUPS.values() for name in names}
    fields = [
        _option(hints, docs, f.name, getattr(defaults, f.name))
        for f in dataclasses.fields(TrainConfig)
        if f.name not in grouped and f.name not in _NOT_ON_THE_COMMAND_LINE
    ]
    for group, (doc, names) in TRAIN_GROUPS.items():
        options = dataclasses.make_dataclass(
            f"{group.capitalize()}Options",
            [_option(hints, docs, n, getattr(defaults, n)) for n in names],
            frozen=True,
        )
        options.__module__ = __name__
        options.__doc__ = doc
        kind = Annotated[options, tyro.conf.OmitArgPrefixes]
        fields.append((group, kind, dataclasses.field(default_factory=options)))
    for name, kind, default in (
        ("out", Path | None, None),
        ("checkpoint_seconds", float, CHECKPOINT_SECONDS),
        ("progress", bool, True),
        ("profile", ProfileName, "paper-text"),
    ):
        option = Annotated[kind, tyro.conf.arg(help=_TRAIN_EXTRAS[name])]
        fields.append((name, option, dataclasses.field(default=default)))
    imports = tyro.conf.arg(name="import", metavar="MODULE", help=_TRAIN_EXTRAS["imports"])
    fields.append(("imports", Annotated[tuple[str, ...], imports], dataclasses.field(default=())))
    option = tyro.conf.arg(metavar="FIELD=VALUE", help=_TRAIN_EXTRAS["agent_option"])
    fields.append(
        ("agent_option", Annotated[tuple[str, ...], option], dataclasses.field(default=()))
    )
    command = dataclasses.make_dataclass("TrainCommand", fields, frozen=True)
    command.__module__ = __name__
    command.__doc__ = (
        "Train an agent (DDPG, TD3, SAC, or yours) on a task (the magnetic manipulator, the "
        "pendulum swing-up, gymnax, Brax, or yours): all trials of one configuration, vmapped."
    )
    return command


_TRAIN_EXTRAS = {
    "out": "Results directory (config.json, metrics.npz, metrics.csv.gz, manifest.json); "
    "written atomically. While training, the run's state is checkpointed beside it in "
    "OUT.checkpoint: the same command run again after a kill resumes there, bit for bit.",
    "checkpoint_seconds": "With --out: seconds between checkpoints of the run's state.",
    "progress": "Show a progress bar.",
    "profile": "Start from this profile's values (docs/protocol.md); flags given explicitly win.",
    "imports": "Import these modules first, so that the agents (and memory policies) they "
    "register are names of --agent.",
    "agent_option": "A registered agent's own option (its options class's field), e.g. "
    "--agent-option delta=2.0; values are read as JSON, else as text.",
}


def agent_options_of(agent: str, assignments: tuple[str, ...]) -> Any:
    """The options of agent ``agent`` with ``assignments`` ("FIELD=VALUE", the value read as
    JSON, else as text) set, or None if there are none; ValueError naming a bad one."""
    import json

    from retain.agents.registry import agent_options

    if not assignments:
        return None
    kind = agent_options(agent)
    if kind is None:
        raise ValueError(f"--agent-option: agent {agent!r} has no options of its own")
    fields = {f.name for f in dataclasses.fields(kind)}
    values = {}
    for assignment in assignments:
        name, sep, text = assignment.partition("=")
        if not sep or name not in fields:
            raise ValueError(
                f"--agent-option {assignment!r}: give FIELD=VALUE with FIELD one of "
                f"{sorted(fields)} ({kind.__name__})"
            )
        try:
            value = json.loads(text)
        except json.JSONDecodeError:
            value = text
        values[name] = tuple(value) if isinstance(value, list) else value
    return kind(**values)


TrainCommand = _train_command_class()


def train_config(command: Any) -> TrainConfig:
    """The TrainConfig a :data:`TrainCommand` asks for (ValueError if it refuses a value)."""
    values = {
        f.name: getattr(command, f.name)
        for f in dataclasses.fields(TrainConfig)
        if hasattr(command, f.name)
    }
    for group in TRAIN_GROUPS:
        options = getattr(command, group)
        values.update({f.name: getattr(options, f.name) for f in dataclasses.fields(options)})
    return TrainConfig(
        **values, agent_options=agent_options_of(command.agent, command.agent_option)
    )


def train_command(config: TrainConfig) -> Any:
    """The :data:`TrainCommand` whose options are ``config``'s (its defaults for a profile)."""
    fields = {f.name: f for f in dataclasses.fields(TrainCommand)}
    values = {name: getattr(config, name) for name in fields if hasattr(config, name)}
    for group, (_, names) in TRAIN_GROUPS.items():
        options = fields[group].default_factory  # the group's dataclass
        values[group] = options(**{n: getattr(config, n) for n in names})
    return TrainCommand(**values)


def train(command: Any) -> None:
    """Run ``retain train`` (a :data:`TrainCommand`): train, print a one-line summary, write
    the results directory."""
    from retain.engine.tuned import describe

    import_policies(command.imports)  # before the config: it may name an agent they register
    config = train_config(command)
    print(f"{describe(config)}; flags given explicitly win")
    from retain.engine.driver import estimate_bytes, run
    from retain.engine.results import estimate_result_bytes, write_result

    checkpoint = None
    if command.out is not None:  # refused before training, not after it
        # a killed run resumes from here when the same command runs again
        checkpoint = Path(f"{command.out}.checkpoint")
        need = estimate_result_bytes(config) + estimate_bytes(config)
        require_room(command.out, need, "the results and the run's checkpoint")
    result = run(
        config,
        progress=command.progress,
        checkpoint=checkpoint,
        checkpoint_seconds=require_number("checkpoint_seconds", command.checkpoint_seconds, 0.0),
    )
    print(result.summary())
    if command.out is not None:
        try:
            print(f"results written to {write_result(result, command.out)}")
        except OutputError as error:  # the disk filled while training: keep the trained run
            raise OutputError(f"{error}; {_rescue(result)}") from error
        shutil.rmtree(checkpoint, ignore_errors=True)  # the results are kept


def _rescue(result: Any) -> str:
    """Write a result that could not be written where asked to the temporary directory, and
    say where it went (or that it could not be kept)."""
    import tempfile

    from retain.engine.results import write_result

    try:
        kept = write_result(result, Path(tempfile.mkdtemp(prefix="retain-unsaved-")) / "result")
    except OSError as error:
        return f"the trained result could not be kept anywhere ({error})"
    return f"the trained result was written to {kept} instead: move it once there is room"


def train_defaults(args: list[str]) -> TrainConfig:
    """The config whose values ``retain train ARGS`` starts from (flags given explicitly win):
    the agent's defaults on the task, its tuned entry if the pair has one
    (:mod:`retain.engine.tuned`), then ``--profile``'s values. ``args`` are the train
    command's; an agent or task that is not a name gives the plain defaults (the parse then
    names the problem)."""
    from retain.engine.tuned import tuned_config

    try:
        import_policies(_imports_argument(args))
        base = TrainConfig(
            agent=_argument(args, "--agent") or "ddpg", task=_argument(args, "--task") or "magman"
        )
    except ValueError:
        base = TrainConfig()
    base, _ = tuned_config(base)
    profile = _argument(args, "--profile")
    return profile_config(base, profile) if profile in PROFILES else base
