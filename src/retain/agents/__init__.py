"""Learning agents: DDPG (pure JAX)."""
