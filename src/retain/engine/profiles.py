"""Config overrides, the choices the paper leaves open, and named profiles.

An override is a flat dict of config paths, ``{"coil_origin": 0.0, "exploration.process":
"random_walk"}`` (nested tables are flattened). :data:`FACTORS` lists every choice the paper's
text leaves open where the authors' code (or a reader) would choose differently
(docs/protocol.md); :data:`PROFILES` names sets of them: ``paper-text`` (the defaults),
``authors-code`` (every factor the authors' own code uses, together) and ``updates-400`` (the
variant that supported the most claims at confirm scale).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Mapping
from typing import Any, Literal

from retain._checks import reset_unread
from retain.agents.learner import LEARNER_FIELDS
from retain.engine.config import (
    AGENT_GROUPS,
    OPTION_GROUPS,
    READ_WHEN,
    TrainConfig,
    paper_learner,
)
from retain.engine.exploration import EXPLORATION_READ_WHEN, ExplorationConfig

#: Fields an override may not set: a run's scale and seed own them.
RESERVED: frozenset[str] = frozenset({"trials", "seed", "episodes", "eval_every"})


@dataclasses.dataclass(frozen=True)
class Factor:
    """One choice the paper leaves open: what it is, and the overrides of its alternative."""

    name: str
    description: str
    overrides: Mapping[str, Any]
    authors_code: bool
    """Whether the alternative is what the authors' own code does (part of that profile)."""


#: The factors of the open-choices study, in the order of docs/protocol.md.
FACTORS: tuple[Factor, ...] = (
    Factor("coils", "coil 1 at 0.0 m, under the start (not 0.025 m)", {"coil_origin": 0.0}, True),
    Factor(
        "rail",
        "rail ends bounce inward at 0.001 m/s and cost 1 (their scale)",
        {"rail_bounce": 0.001, "rail_penalty": 10.0},
        True,
    ),
    Factor("reward", "reward = eq. 10 / 10", {"reward_scale": 0.1}, True),
    Factor(
        "noise",
        "clipped random-walk noise, never reset",
        {"exploration.process": "random_walk"},
        True,
    ),
    Factor(
        "schedule",
        "ε linear to a floor of 0.1 at episode 500",
        {"exploration.schedule": "linear"},
        True,
    ),
    Factor("init", "fan-in init on the output layers", {"ddpg.last_layer_init": "fan_in"}, True),
    Factor(
        "batches", "an episode's batches drawn without replacement", {"replacement": False}, True
    ),
    Factor("decay-0.995", "ε = 0.995^k (0.05 by episode 600)", {"exploration.decay": 0.995}, False),
    Factor("stop-1000", "ε = 0 from episode 1000 on", {"exploration.stop_episode": 1000}, False),
    Factor("fifo-1000", "FIFO capacity 1000", {"capacity": 1000}, False),
    Factor("fifo-4000", "FIFO capacity 4000", {"capacity": 4000}, False),
    Factor("updates-400", "400 updates per episode", {"ddpg.updates_per_episode": 400}, False),
)


def _paper_learner(agent: str) -> dict[str, Any]:
    """The overrides that give agent ``agent`` the 2016 paper's learner settings."""
    ((group, settings),) = paper_learner(agent).items()
    return {f"{group}.{name}": getattr(settings, name) for name in LEARNER_FIELDS}


#: Named sets of overrides applied under every run: the paper's text (the defaults), the
#: authors' own code (every factor marked ``authors_code`` together), the variant that
#: supported the most of the paper's claims at confirm scale (4 of 6: 400 updates per episode;
#: docs/study.md), or any agent with the paper's DDPG learner settings (networks, rates, γ, τ,
#: batch 16, 100 updates per episode, no warm-up: what the 2016-settings benchmark ran). A
#: profile is a dict of overrides, or a function of the agent's name that returns one.
PROFILES: dict[str, dict[str, Any] | Callable[[str], dict[str, Any]]] = {
    "paper-text": {},
    "authors-code": {k: v for f in FACTORS if f.authors_code for k, v in f.overrides.items()},
    "updates-400": {"ddpg.updates_per_episode": 400},
    "paper-learner": _paper_learner,
}

#: The profile names, for command-line choices (equal to PROFILES' keys, tested).
ProfileName = Literal["paper-text", "authors-code", "updates-400", "paper-learner"]


def profile_overrides(profile: str, agent: str) -> dict[str, Any]:
    """The overrides of profile ``profile`` for a config of agent ``agent``."""
    if profile not in PROFILES:
        raise ValueError(f"unknown profile {profile!r}; choose from {sorted(PROFILES)}")
    overrides = PROFILES[profile]
    return dict(overrides(agent) if callable(overrides) else overrides)


def flatten(overrides: Mapping[str, Any], prefix: str = "") -> dict[str, Any]:
    """Nested tables to dotted paths: {"exploration": {"decay": 0.99}} -> {"exploration.decay"}."""
    flat: dict[str, Any] = {}
    for key, value in overrides.items():
        if not isinstance(key, str):
            raise ValueError(f"override keys must be strings, got {key!r}")
        path = f"{prefix}{key}"
        if isinstance(value, Mapping):
            flat.update(flatten(value, f"{path}."))
        else:
            flat[path] = value
    return flat


_NESTED = OPTION_GROUPS


def apply_overrides(
    config: TrainConfig,
    overrides: Mapping[str, Any],
    what: str,
    reserved: frozenset[str] | None = None,
) -> TrainConfig:
    """``config`` with ``overrides`` (dotted paths) set; ValueError naming ``what`` and the
    path on an unknown field, a ``reserved`` one (default :data:`RESERVED`), or a value the
    config refuses."""
    reserved = RESERVED if reserved is None else reserved
    data = config.to_dict()
    top = {f.name for f in dataclasses.fields(TrainConfig)}
    flat = flatten(overrides)
    given = set(flat)
    groups_given = {path.split(".")[0] for path in given}
    if "agent" in given:
        # another agent: its own options, settings groups and exploration from their defaults
        # (a scale's learner settings are the base agent's)
        data["agent_options"] = None
        for group in set(AGENT_GROUPS) - groups_given:
            data.pop(group, None)
        if "exploration" not in groups_given:
            data["exploration"] = None
    for path, value in flat.items():
        parts = path.split(".")
        if parts[0] in reserved:
            raise ValueError(f"{what}: {path!r} is set by the scale or --seed, not by a study")
        if parts[0] == "agent_options" and len(parts) == 2:
            data["agent_options"] = {**(data.get("agent_options") or {}), parts[1]: value}
            continue  # its fields are checked by the agent's options class
        if parts[0] not in top or (len(parts) > 1 and parts[0] not in _NESTED):
            raise ValueError(f"{what}: unknown config field {path!r}")
        if parts[0] in _NESTED and len(parts) == 1:
            raise ValueError(f"{what}: {path!r} is a group; set one of its fields")
        if parts[0] in _NESTED:
            fields = {f.name for f in dataclasses.fields(_NESTED[parts[0]])}
            if len(parts) != 2 or parts[1] not in fields:
                raise ValueError(
                    f"{what}: unknown config field {path!r}; {parts[0]} has {sorted(fields)}"
                )
            data[parts[0]][parts[1]] = value
        else:
            data[parts[0]] = value
    # what the base set for a choice the overrides replaced goes back to its default (a quick
    # scale's ε decay under a linear schedule); what the overrides set themselves is checked
    data["exploration"] = data["exploration"] and reset_unread(
        data["exploration"],
        EXPLORATION_READ_WHEN,
        {f.name: f.default for f in dataclasses.fields(ExplorationConfig)},
        {p.split(".", 1)[1] for p in given if p.startswith("exploration.")},
    )
    data = reset_unread(
        data, READ_WHEN, {f.name: f.default for f in dataclasses.fields(TrainConfig)}, given
    )
    try:
        return TrainConfig.from_dict(data)
    except (TypeError, ValueError) as error:
        raise ValueError(f"{what}: {error}") from error


def profile_config(config: TrainConfig, profile: str) -> TrainConfig:
    """``config`` under a named profile (see :data:`PROFILES`)."""
    overrides = profile_overrides(profile, config.agent)
    return apply_overrides(config, overrides, f"profile {profile!r}")
