"""Agents by name: the one place that knows every agent.

An agent is registered as a builder: a function of the training config (any object with the
fields the builder reads; ``retain.engine.config.TrainConfig`` for the engine) that returns an
:class:`~retain.agents.protocol.Agent`, and the function that picks its learner settings
(a :class:`~retain.agents.learner.LearnerConfig`: the batch size, updates per episode and
warm-up the engine reads) out of that config. Each built-in agent reads its own group
(``config.ddpg``, ``config.td3``, ``config.sac``); a user's agent registers itself and is then a
name like them (``retain train --agent NAME``), reading the ``ddpg`` group, or options of its
own (a frozen dataclass the config holds as ``agent_options``)::

    register_agent("my-ddpg", lambda config: MyDDPG(config.ddpg))
    register_agent("huber", lambda config: Huber(config.agent_options), options=HuberConfig)
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from typing import Any

from retain.agents.ddpg import DDPG
from retain.agents.learner import LearnerConfig
from retain.agents.protocol import Agent
from retain.agents.sac import SAC
from retain.agents.td3 import TD3

__all__ = ["agent_names", "agent_options", "build_agent", "learner_settings", "register_agent"]

_AGENTS: dict[str, Callable[[Any], Agent]] = {}
_SETTINGS: dict[str, Callable[[Any], LearnerConfig]] = {}
_OPTIONS: dict[str, type | None] = {}


def _ddpg_group(config: Any) -> LearnerConfig:
    return config.ddpg


def _own_options(config: Any) -> LearnerConfig:
    return config.agent_options


def register_agent(
    name: str,
    build: Callable[[Any], Agent],
    settings: Callable[[Any], LearnerConfig] | None = None,
    options: type | None = None,
) -> None:
    """Register ``build(config) -> Agent`` under ``name``. ``options``: the agent's own
    options, a frozen dataclass whose instance a config holds as ``agent_options`` (None: the
    agent has none). ``settings(config)``: the learner settings the engine reads for it (its
    batch size, updates per episode, warm-up); default ``config.agent_options`` where
    ``options`` extends :class:`~retain.agents.learner.LearnerConfig`, else ``config.ddpg``.
    ValueError if ``name`` is not a non-empty str or is taken by another builder (registering
    the same one again is a no-op), or if ``options`` is not a frozen dataclass."""
    if not isinstance(name, str) or not name:
        raise ValueError(f"an agent needs a non-empty str name, got {name!r}")
    for what, function in (("build", build), ("settings", settings)):
        if function is not None and not callable(function):
            raise ValueError(
                f"agent {name!r}: {what} must be a function of the config, got {function!r}"
            )
    if options is not None and not (
        isinstance(options, type)
        and dataclasses.is_dataclass(options)
        and options.__dataclass_params__.frozen
    ):
        raise ValueError(f"agent {name!r}: options must be a frozen dataclass, got {options!r}")
    if _AGENTS.get(name, build) is not build:
        raise ValueError(f"agent name {name!r} is taken by {_AGENTS[name]!r}")
    if settings is None:
        own = isinstance(options, type) and issubclass(options, LearnerConfig)
        settings = _own_options if own else _ddpg_group
    _AGENTS[name] = build
    _SETTINGS[name] = settings
    _OPTIONS[name] = options


def agent_options(name: str) -> type | None:
    """The options class agent ``name`` registered (None: it has no options of its own)."""
    if name not in _AGENTS:
        raise ValueError(f"unknown agent {name!r}; choose one of {list(agent_names())}")
    return _OPTIONS[name]


def agent_names() -> tuple[str, ...]:
    """The registered agent names, sorted."""
    return tuple(sorted(_AGENTS))


def build_agent(name: str, config: Any) -> Agent:
    """The agent registered as ``name``, built from ``config``. ValueError naming the
    registered names if there is none, or if the builder returns no Agent."""
    if name not in _AGENTS:
        raise ValueError(f"unknown agent {name!r}; choose one of {list(agent_names())}")
    agent = _AGENTS[name](config)
    if not isinstance(agent, Agent):
        raise ValueError(
            f"agent {name!r}'s builder returned {type(agent).__name__}, which lacks the Agent "
            "protocol's methods (retain.agents.protocol.Agent)"
        )
    return agent


def learner_settings(name: str, config: Any) -> LearnerConfig:
    """The learner settings of agent ``name`` in ``config`` (its batch size, updates per
    episode, warm-up). ValueError naming the registered names if there is no such agent."""
    if name not in _SETTINGS:
        raise ValueError(f"unknown agent {name!r}; choose one of {list(agent_names())}")
    return _SETTINGS[name](config)


register_agent("ddpg", lambda config: DDPG(config.ddpg))
register_agent("td3", lambda config: TD3(config.td3), lambda config: config.td3)
register_agent("sac", lambda config: SAC(config.sac), lambda config: config.sac)
