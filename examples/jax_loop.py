"""A training loop of your own in JAX, with retain's functional memories.

DDPG on Magman written top to bottom: the gymnax-style ``FunctionalMagman`` for the dynamics,
``retain.memory.core`` for a FIFO memory (D_π) and a KDE memory (D_U) fed the same stream, a
β-mixture for the mini-batches, and ``retain.agents.ddpg`` for the networks. One episode (200
steps, then 100 updates) is one compiled function; ``jax.vmap`` runs several seeds at once.

    python examples/jax_loop.py [--episodes 500] [--seeds 4] [--beta 0.25]
"""

from __future__ import annotations

import argparse
import time
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from tqdm import tqdm

from retain import FIFO, KDE, Uniform
from retain.agents import ddpg
from retain.engine.exploration import ExplorationConfig
from retain.envs import FunctionalMagman, MagmanParams, magman
from retain.memory import core

PARAMS = MagmanParams()
ENV = FunctionalMagman(PARAMS, max_steps=200)
STATE_DIM, ACTION_DIM = 2, PARAMS.n_coils
AGENT = ddpg.DDPGConfig()
NOISE = ExplorationConfig(decay=0.99)  # faster decay than the paper: short runs
# Experiences are stored normalized (states and actions in [-1, 1]), as the networks see them.
FIFO_MEMORY, KDE_MEMORY = FIFO(), KDE(low=(-1.0,) * 5, high=(1.0,) * 5, C=10.0)
CAPACITY = 2000


class Learner(NamedTuple):
    agent: ddpg.AgentState
    fifo: core.MemoryState
    kde: core.MemoryState
    episode: jax.Array


def init(key: jax.Array) -> Learner:
    return Learner(
        agent=ddpg.init(key, AGENT, STATE_DIM, ACTION_DIM),
        fifo=core.init(FIFO_MEMORY, CAPACITY, STATE_DIM, ACTION_DIM),
        kde=core.init(KDE_MEMORY, CAPACITY, STATE_DIM, ACTION_DIM),
        episode=jnp.asarray(0),
    )


def rollout(learner: Learner, key: jax.Array, explore: bool) -> tuple[core.Experience, jax.Array]:
    """One 200-step episode from the task start; normalized experiences (200, ...)."""
    epsilon = NOISE.scale(learner.episode) * explore

    def step(carry, k):
        env_state, noise = carry
        noise = NOISE.step(noise, k)
        s = magman.normalize_state(PARAMS, env_state.physics)
        a = jnp.clip(ddpg.actor_apply(learner.agent.actor, s) + epsilon * noise, -1.0, 1.0)
        _, env_state, reward, terminated, _ = ENV.step(
            k, env_state, magman.denormalize_action(PARAMS, a)
        )
        s2 = magman.normalize_state(PARAMS, env_state.physics)
        return (env_state, noise), core.as_experience(s, a, reward, s2, terminated)

    _, env_state = ENV.reset(key)
    start = (
        env_state._replace(physics=env_state.physics.astype(jnp.float32)),
        jnp.zeros(ACTION_DIM),
    )
    _, experiences = jax.lax.scan(step, start, jax.random.split(key, ENV.max_steps))
    return experiences, jnp.mean(experiences.reward)


def episode(learner: Learner, key: jax.Array, beta: jax.Array) -> tuple[Learner, jax.Array]:
    """Act for one episode, store it in both memories, then do 100 mixed-batch updates."""
    k_act, k_fifo, k_kde, k_learn = jax.random.split(key, 4)
    experiences, reward = rollout(learner, k_act, explore=True)
    fifo, _ = core.add(FIFO_MEMORY, learner.fifo, experiences, k_fifo)
    kde, _ = core.add(KDE_MEMORY, learner.kde, experiences, k_kde)

    def update(agent, k):
        batch = core.sample_mixture(
            (fifo, kde), (Uniform(), Uniform()), jnp.stack([1.0 - beta, beta]), k, AGENT.batch_size
        )
        agent, _ = ddpg.update(agent, AGENT, *batch[:5], batch.weights)
        return agent, None

    keys = jax.random.split(k_learn, AGENT.updates_per_episode)
    agent, _ = jax.lax.scan(update, learner.agent, keys)
    return Learner(agent, fifo, kde, learner.episode + 1), reward


@jax.jit
def evaluate(learner: Learner) -> jax.Array:
    """Mean reward per step of the greedy policy from the task start, per seed."""
    return jax.vmap(lambda one: rollout(one, jax.random.key(0), explore=False)[1])(learner)


def main(episodes: int = 500, seeds: int = 4, beta: float = 0.25, seed: int = 0) -> np.ndarray:
    """Train ``seeds`` learners in parallel; returns the greedy reward/step per seed (seeds,)."""
    with jax.enable_x64(True):  # exact float64 KDE densities; the networks stay float32
        keys = jax.random.split(jax.random.key(seed), seeds)
        learner = jax.vmap(init)(keys)
        run = jax.jit(jax.vmap(episode, in_axes=(0, 0, None)))
        fold_in = jax.jit(jax.vmap(jax.random.fold_in, in_axes=(0, None)))
        start = time.perf_counter()
        bar = tqdm(range(episodes), desc="episodes", unit="ep")
        for k in bar:
            step_keys = fold_in(keys, k)
            learner, reward = run(learner, step_keys, jnp.asarray(beta))
            bar.set_postfix(train_reward=f"{float(jnp.mean(reward)):.3f}")
        greedy = np.asarray(evaluate(learner))
    print(
        f"{episodes} episodes x {seeds} seeds in {time.perf_counter() - start:.1f} s; greedy "
        f"reward/step per seed: {', '.join(f'{g:.3f}' for g in greedy)} (zero current: -3.5; "
        "near-optimal reference: -0.207)"
    )
    return greedy


if __name__ == "__main__":
    parser = argparse.ArgumentParser(
        description=__doc__.splitlines()[0],
        formatter_class=argparse.ArgumentDefaultsHelpFormatter,
    )
    parser.add_argument("--episodes", type=int, default=500, help="training episodes per seed")
    parser.add_argument("--seeds", type=int, default=4, help="learners trained at once (vmap)")
    parser.add_argument(
        "--beta", type=float, default=0.25, help="probability a batch element comes from D_U"
    )
    parser.add_argument("--seed", type=int, default=0, help="the seed every key derives from")
    args = parser.parse_args()
    main(args.episodes, args.seeds, args.beta, args.seed)
