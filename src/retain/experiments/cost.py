"""The cost model behind a benchmark's estimate, as data: the packaged default
(``cost_model.toml`` beside this module, measured on the project's machine) or this machine's own,
measured by ``benchmarks/cost_model.py`` into :func:`user_cost_model_path`.
"""

from __future__ import annotations

import dataclasses
import functools
import json
import os
import tomllib
from pathlib import Path
from typing import Any

__all__ = ["DEFAULT_COST_MODEL", "CostModel", "cost_model", "user_cost_model_path"]

#: The packaged default cost model.
DEFAULT_COST_MODEL = Path(__file__).with_name("cost_model.toml")
_TABLES = ("seconds_per_step", "seconds_per_update", "seconds_per_row_weight", "compile_seconds")


@dataclasses.dataclass(frozen=True)
class CostModel:
    """Seconds per trial and environment step (by task family: brax, other), per trial and
    update at small settings (by agent), per trial, update, batch row and weight at large ones
    (by agent), to compile one program set (by family), and a KDE memory's factor; with where
    and when it was measured."""

    machine: str
    measured: str
    source: str
    seconds_per_step: dict[str, float]
    seconds_per_update: dict[str, float]
    seconds_per_row_weight: dict[str, float]
    compile_seconds: dict[str, float]
    kde_factor: float
    path: Path
    stage_compile_seconds: dict[str, float] = dataclasses.field(default_factory=dict)
    """The scheduler's: seconds to compile each kind of stage program (``program_keys``'
    kinds, and "side" for a report's reference); a file without them: the default's."""
    seconds_per_cost: float = 0.0
    """The scheduler's: seconds per trial and unit of ``relative_cost``; a file without it:
    the default's."""

    @property
    def is_default(self) -> bool:
        """Whether this is the packaged default rather than this machine's own."""
        return self.path == DEFAULT_COST_MODEL

    def describe(self) -> str:
        """Where the model comes from, for the estimate's line."""
        if self.is_default:
            return (
                f"the default cost model, measured on {self.machine} (python "
                "benchmarks/cost_model.py measures this machine's)"
            )
        return f"the cost model measured on {self.machine}, {self.measured} ({self.path})"

    def to_toml(self) -> str:
        """The model as the TOML :func:`read_cost_model` reads."""
        text = json.dumps  # a JSON string is a TOML basic string
        lines = [f"machine = {text(self.machine)}", f"measured = {text(self.measured)}"]
        lines.append(f"source = {text(self.source)}")
        for table in _TABLES:
            lines += ["", f"[{table}]"]
            lines += [f"{key} = {float(value)!r}" for key, value in getattr(self, table).items()]
        lines += ["", "[factors]", f"kde = {float(self.kde_factor)!r}"]
        lines += ["", "[scheduler]", f"seconds_per_cost = {float(self.seconds_per_cost)!r}"]
        lines += ["", "[scheduler.stage_compile_seconds]"]
        lines += [f"{k} = {float(v)!r}" for k, v in self.stage_compile_seconds.items()]
        return "\n".join([*lines, ""])


def read_cost_model(path: str | os.PathLike) -> CostModel:
    """The cost model in the TOML file ``path``; ValueError naming the file and what is wrong."""
    path = Path(path)
    try:
        with open(path, "rb") as handle:
            data: dict[str, Any] = tomllib.load(handle)
        tables = {table: {str(k): float(v) for k, v in data[table].items()} for table in _TABLES}
        for table in ("seconds_per_step", "compile_seconds"):
            missing = {"brax", "other"} - set(tables[table])
            if missing:
                raise KeyError(f"{table}.{sorted(missing)[0]}")
        if (
            "ddpg" not in tables["seconds_per_update"]
            or "ddpg" not in tables["seconds_per_row_weight"]
        ):
            raise KeyError("ddpg (the fallback agent)")
        scheduler = data.get("scheduler")
        if scheduler is None:  # a machine's file written before the scheduler's figures
            if path == DEFAULT_COST_MODEL:
                raise KeyError("scheduler")
            default = read_cost_model(DEFAULT_COST_MODEL)
            stages, per_cost = default.stage_compile_seconds, default.seconds_per_cost
        else:
            per_cost = float(scheduler["seconds_per_cost"])
            stages = {str(k): float(v) for k, v in scheduler["stage_compile_seconds"].items()}
        model = CostModel(
            machine=str(data["machine"]),
            measured=str(data["measured"]),
            source=str(data.get("source", "")),
            kde_factor=float(data["factors"]["kde"]),
            path=path,
            stage_compile_seconds=stages,
            seconds_per_cost=per_cost,
            **tables,
        )
    except (OSError, tomllib.TOMLDecodeError, KeyError, TypeError, ValueError) as error:
        raise ValueError(f"{path} is not a retain cost model: {error!r}") from None
    return model


def user_cost_model_path() -> Path:
    """Where this machine's own cost model lives: ``$XDG_CACHE_HOME/retain/cost_model.toml``
    (default ``~/.cache/retain/cost_model.toml``)."""
    base = os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache"
    return Path(base) / "retain" / "cost_model.toml"


@functools.cache
def _cached(path: Path, mtime: float) -> CostModel:
    return read_cost_model(path)


def cost_model() -> CostModel:
    """This machine's cost model if ``benchmarks/cost_model.py`` wrote one, else the default."""
    path = user_cost_model_path()
    chosen = path if path.exists() else DEFAULT_COST_MODEL
    return _cached(chosen, chosen.stat().st_mtime)
