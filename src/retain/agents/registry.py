"""Agents by name: the one place that knows every agent.

An agent is registered as a builder: a function of the training config (any object with the
fields the builder reads; ``retain.engine.config.TrainConfig`` for the engine) that returns an
:class:`~retain.agents.protocol.Agent`. The built-in agents read the shared learner settings
(``config.ddpg``) and their own group (``config.td3``, ``config.sac``); a user's agent
registers itself and is then a name like them (``retain train --agent NAME``)::

    register_agent("my-ddpg", lambda config: MyDDPG(config.ddpg))
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from retain.agents.ddpg import DDPG
from retain.agents.protocol import Agent
from retain.agents.sac import SAC
from retain.agents.td3 import TD3

__all__ = ["agent_names", "build_agent", "register_agent"]

_AGENTS: dict[str, Callable[[Any], Agent]] = {}


def register_agent(name: str, build: Callable[[Any], Agent]) -> None:
    """Register ``build(config) -> Agent`` under ``name``. ValueError if ``name`` is not a
    non-empty str or is taken by another builder (registering the same one again is a no-op)."""
    if not isinstance(name, str) or not name:
        raise ValueError(f"an agent needs a non-empty str name, got {name!r}")
    if not callable(build):
        raise ValueError(f"agent {name!r}: build must be a function of the config, got {build!r}")
    if _AGENTS.get(name, build) is not build:
        raise ValueError(f"agent name {name!r} is taken by {_AGENTS[name]!r}")
    _AGENTS[name] = build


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


register_agent("ddpg", lambda config: DDPG(config.ddpg))
register_agent("td3", lambda config: TD3(config.ddpg, config.td3))
register_agent("sac", lambda config: SAC(config.ddpg, config.sac))
