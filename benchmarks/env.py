"""Environment throughput: the Gymnasium env (one env) and the pure JAX step (vmap x lax.scan).

.venv/bin/python benchmarks/env.py [--steps 20000] [--envs 1000] [--horizon 200]
"""

from __future__ import annotations

import argparse
import time

import gymnasium as gym
import jax
import jax.numpy as jnp
import numpy as np

import retain
from retain.envs import magman
from retain.envs.magman import MagmanEnv, MagmanParams


def gym_steps_per_second(env: gym.Env, steps: int, seed: int = 0) -> float:
    """Steps/s of one env under uniform random currents (resets included)."""
    rng = np.random.default_rng(seed)
    actions = rng.uniform(0.0, 0.6, (steps, env.action_space.shape[0]))
    env.reset(seed=seed)
    for action in actions[:200]:  # warm up the jitted step
        env.step(action)
    env.reset()
    began = time.perf_counter()
    for action in actions:
        _, _, terminated, truncated, _ = env.step(action)
        if terminated or truncated:
            env.reset()
    return steps / (time.perf_counter() - began)


def jax_steps_per_second(n_envs: int, horizon: int, dtype, repeats: int = 5) -> float:
    """Env steps/s of ``magman.transition`` vmapped over n_envs inside a jitted lax.scan."""
    params = MagmanParams()

    @jax.jit
    def rollout(key):
        currents = jax.random.uniform(key, (horizon, n_envs, params.n_coils), dtype, 0.0, 0.6)
        step = jax.vmap(lambda s, u: magman.transition(params, s, u))

        def body(states, u):
            states, rewards = step(states, u)
            return states, rewards

        final, rewards = jax.lax.scan(body, jnp.zeros((n_envs, 2), dtype), currents)
        return final, rewards.sum()

    key = jax.random.key(0)
    jax.block_until_ready(rollout(key))  # compile
    best = float("inf")
    for _ in range(repeats):
        began = time.perf_counter()
        jax.block_until_ready(rollout(key))
        best = min(best, time.perf_counter() - began)
    return n_envs * horizon / best


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=20_000)
    parser.add_argument("--envs", type=int, default=1_000)
    parser.add_argument("--horizon", type=int, default=200)
    args = parser.parse_args()

    print(f"jax {jax.__version__} on {jax.devices()[0].platform}")
    raw = gym_steps_per_second(MagmanEnv(), args.steps)
    made = gym_steps_per_second(gym.make(retain.ENV_ID), args.steps)
    print(f"gymnasium MagmanEnv, one env (float64):          {raw:12,.0f} steps/s")
    print(f"gymnasium gym.make('{retain.ENV_ID}') + wrappers: {made:12,.0f} steps/s")
    f32 = jax_steps_per_second(args.envs, args.horizon, jnp.float32)
    print(
        f"pure JAX, vmap {args.envs} envs x lax.scan {args.horizon} (float32): {f32:12,.0f} steps/s"
    )
    with jax.enable_x64(True):
        f64 = jax_steps_per_second(args.envs, args.horizon, jnp.float64)
    print(
        f"pure JAX, vmap {args.envs} envs x lax.scan {args.horizon} (float64): {f64:12,.0f} steps/s"
    )


if __name__ == "__main__":
    main()
