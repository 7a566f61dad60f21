"""Tuned settings per (task, agent), as data (``tuned.toml`` beside this module), in the
manner of rl-baselines3-zoo's ``hyperparams/*.yml``: each entry names its source and sets
TrainConfig fields as overrides (:func:`~retain.engine.profiles.apply_overrides`).
"""

from __future__ import annotations

import dataclasses
import functools
import tomllib
from pathlib import Path
from typing import Any

from retain.engine.config import TrainConfig
from retain.engine.profiles import apply_overrides

__all__ = ["Tuned", "describe", "tuned", "tuned_config", "tuned_entries"]

#: The data file of the tuned entries.
TUNED_FILE = Path(__file__).with_name("tuned.toml")


@dataclasses.dataclass(frozen=True)
class Tuned:
    """One tuned entry: its (task, agent), where its values come from, and the overrides."""

    task: str
    agent: str
    source: str
    overrides: dict[str, Any]


@functools.cache
def tuned_entries(path: Path | None = None) -> dict[tuple[str, str], Tuned]:
    """Every entry of the tuned-settings file ``path`` (default: ``tuned.toml`` beside this
    module), by (task, agent). ValueError naming the entry if one lacks its source or is not
    a table of values."""
    path = TUNED_FILE if path is None else path
    with open(path, "rb") as handle:
        data = tomllib.load(handle)
    entries = {}
    for task, agents in data.items():
        if not isinstance(agents, dict):
            raise ValueError(f"{path}: {task!r} must be a table of agents")
        for agent, values in agents.items():
            where = f"{path}: [{task!r}.{agent}]"
            if not isinstance(values, dict) or not isinstance(values.get("source"), str):
                raise ValueError(f"{where} needs a source (a string saying where it comes from)")
            overrides = {
                key: tuple(value) if isinstance(value, list) else value
                for key, value in values.items()
                if key != "source"
            }
            entries[task, agent] = Tuned(task, agent, values["source"], overrides)
    return entries


def tuned(task: str, agent: str) -> Tuned | None:
    """The tuned entry of (``task``, ``agent``), or None if the pair has none."""
    return tuned_entries().get((task, agent))


def describe(config: TrainConfig) -> str:
    """A line saying what ``config``'s (task, agent) starts from: its tuned entry and the
    entry's source, or the agent's defaults for an untuned pair."""
    entry = tuned(config.task, config.agent)
    if entry is None:
        return (
            f"{config.agent} on {config.task}: no tuned entry, the agent's defaults "
            f"({TUNED_FILE.name} lists the tuned pairs)"
        )
    return f"{config.agent} on {config.task}: tuned settings ({entry.source})"


def tuned_config(config: TrainConfig) -> tuple[TrainConfig, str]:
    """``config`` with its (task, agent)'s tuned entry laid over it (unchanged for an untuned
    pair), and :func:`describe`'s line."""
    entry = tuned(config.task, config.agent)
    if entry is not None:
        where = f"the tuned entry [{config.task!r}.{config.agent}]"
        # an entry sets the run's length (the zoo's n_timesteps), not its trials or seed
        reserved = frozenset({"trials", "seed"})
        config = apply_overrides(config, entry.overrides, where, reserved=reserved)
    return config, describe(config)
