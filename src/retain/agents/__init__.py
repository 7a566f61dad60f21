"""Learning agents (pure JAX): DDPG, TD3 and SAC behind one protocol
(:class:`~retain.agents.protocol.Agent`), by name in :mod:`retain.agents.registry`."""

from retain.agents.protocol import Agent, Transitions
from retain.agents.registry import agent_names, build_agent, register_agent

__all__ = ["Agent", "Transitions", "agent_names", "build_agent", "register_agent"]
