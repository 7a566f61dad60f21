"""A PureJaxRL-style DDPG loop on gymnax's Pendulum-v1 with a flashbax buffer, and retain's
retention swapped in by one line.

The loop is flashbax's usual one: ``buffer.init(example)``, ``buffer.add(state, batch)``,
``buffer.sample(state, key)``. ``--buffer item`` is flashbax's own FIFO item buffer; ``kde`` is
``make_retention_buffer(KDE(...), ...)``, the same calls with distribution-based retention;
``dual`` the paper's FIFO + KDE pair mixed by β. The networks are ``retain.agents.ddpg``; each
episode (200 steps of every seed, then the updates) is one compiled function, vmapped over
seeds.

    python examples/flashbax_gymnax.py [--buffer kde] [--episodes 60] [--seeds 4]
"""

from __future__ import annotations

import argparse
import time
from typing import Any, NamedTuple

import flashbax as fbx
import gymnax
import jax
import jax.numpy as jnp
import numpy as np
from tqdm import tqdm

from retain import KDE
from retain.agents import ddpg
from retain.integrations.flashbax import make_dual_buffer, make_retention_buffer

ENV, ENV_PARAMS = gymnax.make("Pendulum-v1")
STEPS = 200  # Pendulum-v1's time limit
CAPACITY, BATCH = 5_000, 128
AGENT = ddpg.DDPGConfig(
    actor_hidden=(64, 64),
    critic_state_hidden=64,
    critic_hidden=(64, 64),
    actor_lr=1e-3,
    critic_lr=1e-3,
    gamma=0.99,
    tau=0.005,
    batch_size=BATCH,
    updates_per_episode=200,
)
NOISE = 0.1  # Gaussian exploration noise on the [-1, 1] actions, kept up all run
# What the networks see: (cos θ, sin θ, θ̇ / 8) and the action in [-1, 1] (torque / 2).
FEATURES = KDE(low=(-1.0,) * 4, high=(1.0,) * 4, C=10.0)
BUFFERS = {
    "item": lambda: fbx.make_item_buffer(CAPACITY, BATCH, BATCH, add_batches=True),
    "kde": lambda: make_retention_buffer(FEATURES, CAPACITY, BATCH, BATCH, add_batches=True),
    "dual": lambda: make_dual_buffer(FEATURES, CAPACITY, BATCH, BATCH, add_batches=True),
}
EXAMPLE = {
    "obs": jnp.zeros(3),
    "action": jnp.zeros(1),
    "reward": jnp.zeros(()),
    "next_obs": jnp.zeros(3),
    "done": jnp.zeros((), bool),
}


class Learner(NamedTuple):
    agent: ddpg.AgentState
    buffer: Any


def _obs(raw: jax.Array) -> jax.Array:
    return (raw * jnp.asarray([1.0, 1.0, 1.0 / 8.0])).astype(jnp.float32)


def rollout(agent: ddpg.AgentState, key: jax.Array, noise: float) -> tuple[dict, jax.Array]:
    """One episode: its transitions (leaves (200, ...)) and its return (Pendulum's reward)."""
    k_reset, k_steps = jax.random.split(key)
    raw, env_state = ENV.reset(k_reset, ENV_PARAMS)

    def step(carry, k):
        raw, env_state = carry
        k_noise, k_env = jax.random.split(k)
        s = _obs(raw)
        a = ddpg.actor_apply(agent.actor, s) + noise * jax.random.normal(k_noise, (1,), jnp.float32)
        a = jnp.clip(a, -1.0, 1.0).astype(jnp.float32)
        raw2, env_state, reward, _time_limit, _ = ENV.step(k_env, env_state, 2.0 * a, ENV_PARAMS)
        # Pendulum never terminates: its `done` is the time limit, not an end of the task.
        item = {
            "obs": s,
            "action": a,
            "reward": reward.astype(jnp.float32),
            "next_obs": _obs(raw2),
            "done": jnp.zeros((), bool),
        }
        return (raw2, env_state), item

    _, batch = jax.lax.scan(step, (raw, env_state), jax.random.split(k_steps, STEPS))
    return batch, jnp.sum(batch["reward"])


def make_episode(buffer):
    def episode(learner: Learner, key: jax.Array) -> tuple[Learner, jax.Array]:
        """Act for one episode, add it to the buffer, then do the episode's updates."""
        k_act, k_learn = jax.random.split(key)
        batch, ret = rollout(learner.agent, k_act, NOISE)
        state = buffer.add(learner.buffer, batch)

        def update(agent, k):
            b = buffer.sample(state, k).experience
            agent, _ = ddpg.update(
                agent,
                AGENT,
                b["obs"],
                b["action"],
                0.1 * b["reward"],
                b["next_obs"],
                b["done"],
                jnp.ones((BATCH,)),
            )
            return agent, None

        keys = jax.random.split(k_learn, AGENT.updates_per_episode)
        agent, _ = jax.lax.scan(update, learner.agent, keys)
        return Learner(agent, state), ret

    return episode


def greedy_return(agent: ddpg.AgentState) -> jax.Array:
    """Mean noise-free return over 8 fixed starts (untrained: about -1,200; solved: about
    -150)."""
    returns = jax.vmap(lambda k: rollout(agent, k, 0.0)[1])(
        jax.random.split(jax.random.key(12345), 8)
    )
    return jnp.mean(returns)


def main(buffer_name: str = "kde", episodes: int = 60, seeds: int = 4, seed: int = 0):
    """Train ``seeds`` learners at once; returns (untrained, final) greedy returns per seed."""
    buffer = BUFFERS[buffer_name]()
    keys = jax.random.split(jax.random.key(seed), seeds)
    # float32 throughout, as gymnax runs: KDE's running densities are float32 too (exact
    # float64 ones need x64 mode; docs/integrations.md).
    learner = jax.vmap(lambda k: Learner(ddpg.init(k, AGENT, 3, 1), buffer.init(EXAMPLE)))(keys)
    run = jax.jit(jax.vmap(make_episode(buffer)))
    evaluate = jax.jit(jax.vmap(greedy_return))
    untrained = np.asarray(evaluate(learner.agent))
    fold_in = jax.jit(jax.vmap(jax.random.fold_in, in_axes=(0, None)))
    start = time.perf_counter()
    bar = tqdm(range(episodes), desc=f"{buffer_name} buffer", unit="ep")
    for k in bar:
        learner, ret = run(learner, fold_in(keys, k))
        bar.set_postfix(train_return=f"{float(jnp.mean(ret)):.0f}")
    final = np.asarray(evaluate(learner.agent))
    print(
        f"{buffer_name} buffer, {episodes} episodes x {seeds} seeds in "
        f"{time.perf_counter() - start:.1f} s; greedy return per seed: "
        f"{', '.join(f'{g:.0f}' for g in final)} (untrained {np.mean(untrained):.0f}; "
        "a solved swing-up scores about -150)"
    )
    return untrained, final


if __name__ == "__main__":
    parser = argparse.ArgumentParser(
        description=__doc__.splitlines()[0],
        formatter_class=argparse.ArgumentDefaultsHelpFormatter,
    )
    parser.add_argument(
        "--buffer",
        choices=sorted(BUFFERS),
        default="kde",
        help="item: flashbax's FIFO buffer; kde, dual: retain's retention",
    )
    parser.add_argument("--episodes", type=int, default=60, help="training episodes per seed")
    parser.add_argument("--seeds", type=int, default=4, help="learners trained at once (vmap)")
    parser.add_argument("--seed", type=int, default=0, help="the seed every key derives from")
    args = parser.parse_args()
    main(args.buffer, args.episodes, args.seeds, args.seed)
