"""Learning agents (pure JAX): DDPG, TD3 and SAC behind one protocol
(:class:`~retain.agents.protocol.Agent`), by name in :mod:`retain.agents.registry`."""
