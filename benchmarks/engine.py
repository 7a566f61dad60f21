"""Training engine throughput: 30 vmapped trials versus per-trial loops, and the projected
wall time of the paper's full reproduction (7 configurations x 30 trials x 2000 episodes).

Measured in one run, on the same machine:
  * vmapped: all trials of a configuration in one compiled program (retain's engine), seconds
    per episode of all 30 trials, for FIFO, hypothetical (α = 0.5), TDE and dual (FIFO + KDE);
  * compiled per-trial loop: the same compiled episode function run trial after trial (no vmap);
  * straightforward per-trial loop: what one writes first (CleanRL style): a Python loop over
    steps calling a jitted actor and a jitted env step, the imperative ReplayMemory, and one
    jitted DDPG update per call; measured on a few episodes of one trial, times 30.

With ``--one-core`` everything runs pinned to one core, as each ``--workers`` job does (the
straightforward loop is mostly single-threaded Python either way).

    .venv/bin/python benchmarks/engine.py [--episodes 40] [--trials 30] [--one-core]
"""

from __future__ import annotations

import argparse
import dataclasses
import functools
import os
import time

import jax
import jax.numpy as jnp
import numpy as np

from retain.agents import ddpg
from retain.engine.config import TrainConfig
from retain.engine.driver import run
from retain.envs import magman
from retain.memory.replay import ReplayMemory
from retain.memory.retention import FIFO

PAPER_CONFIGS = {  # the 7 configurations of Figures 3 and 5, by the kind measured for them
    "fifo (Fig. 3 α = 0, Fig. 5 FIFO)": "fifo",
    "hypothetical α = 0.5": "hypothetical",
    "hypothetical α = 1": "hypothetical",
    "tde": "tde",
    "dual β = 0.25": "dual",
    "dual β = 0.5": "dual",
    "dual β = 0.75": "dual",
}


def vmapped_seconds_per_episode(config: TrainConfig) -> tuple[float, float]:
    """(compile + first run seconds, seconds per episode of all trials once compiled)."""
    began = time.perf_counter()
    run(config, progress=False)
    first = time.perf_counter() - began
    result = run(config, progress=False)
    return first, result.seconds / config.episodes


def compiled_loop_seconds_per_episode(config: TrainConfig, trials: int = 3) -> float:
    """Seconds per episode per trial of the compiled engine run trial by trial (no vmap)."""
    config = dataclasses.replace(config, trials=trials)
    run(config, progress=False, vmapped=False)  # compile
    result = run(config, progress=False, vmapped=False)
    return result.seconds / config.episodes / trials


def straightforward_seconds_per_episode(config: TrainConfig, episodes: int = 3) -> float:
    """Seconds per episode of one trial in a plain Python loop over steps and updates."""
    params = magman.MagmanParams(n_coils=config.n_coils, substeps=config.substeps)
    dd = config.ddpg
    agent = ddpg.init(jax.random.key(0), dd, 2, config.n_coils)
    memory = ReplayMemory(config.capacity, 2, config.n_coils, retention=FIFO(), seed=0)

    @jax.jit
    def act(actor, state, noise, key, epsilon):
        noise = config.exploration.step(noise, key)
        action = ddpg.actor_apply(actor, magman.normalize_state(params, state))
        action = jnp.clip(action + epsilon * noise, -1.0, 1.0)
        return magman.denormalize_action(params, action), noise

    env_step = jax.jit(functools.partial(magman.transition, params))

    @jax.jit
    def learn(agent, s, a, r, s2, done):
        n = functools.partial(magman.normalize_state, params)
        return ddpg.update(
            agent, dd, n(s), magman.normalize_action(params, a), r, n(s2), done, jnp.ones_like(r)
        )[0]

    key = jax.random.key(1)

    def one_episode(k: int) -> None:
        nonlocal agent, key
        state, noise = jnp.zeros(2), jnp.zeros(config.n_coils)
        epsilon = float(config.exploration.scale(k))
        for _ in range(config.steps):
            key, sub = jax.random.split(key)
            current, noise = act(agent.actor, state, noise, sub, epsilon)
            next_state, reward = env_step(state, current)
            memory.add(
                np.asarray(state), np.asarray(current), float(reward), np.asarray(next_state)
            )
            state = next_state
        for _ in range(dd.updates_per_episode):
            b = memory.sample(dd.batch_size)
            agent = learn(agent, b.state, b.action, b.reward, b.next_state, b.terminated)
        jax.block_until_ready(agent)

    one_episode(0)  # compile
    began = time.perf_counter()
    for k in range(1, episodes + 1):
        one_episode(k)
    return (time.perf_counter() - began) / episodes


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--episodes", type=int, default=40, help="episodes measured per run")
    parser.add_argument("--trials", type=int, default=30)
    parser.add_argument("--one-core", action="store_true", help="pin everything to one core")
    args = parser.parse_args()
    if args.one_core:  # before JAX starts its CPU backend, so that it sizes its pool to one core
        os.sched_setaffinity(0, sorted(os.sched_getaffinity(0))[:1])
    print(
        f"jax {jax.__version__} on {jax.devices()[0].platform}; {args.trials} trials, "
        f"{args.episodes} episodes measured per configuration (paper settings otherwise)"
        f"{'; pinned to one core' if args.one_core else ''}\n"
    )
    base = TrainConfig(trials=args.trials, episodes=args.episodes)
    kinds = {
        "fifo": base,
        "hypothetical": dataclasses.replace(base, memory="hypothetical"),
        "tde": dataclasses.replace(base, memory="tde"),
        "dual": dataclasses.replace(base, memory="dual"),
    }
    vmapped, compile_s, looped = {}, {}, {}
    for name, config in kinds.items():
        compile_s[name], vmapped[name] = vmapped_seconds_per_episode(config)
        looped[name] = compiled_loop_seconds_per_episode(config) * args.trials
        print(
            f"{name:<13} vmapped: {vmapped[name]:.3f} s/episode ({args.trials} trials)   "
            f"compiled per-trial loop: {looped[name]:.3f} s/episode   "
            f"ratio {looped[name] / vmapped[name]:.1f}x   (first run incl. compile "
            f"{compile_s[name]:.0f} s)"
        )
    plain = straightforward_seconds_per_episode(base) * args.trials
    print(
        f"\nstraightforward Python per-trial loop (FIFO): {plain:.3f} s/episode for "
        f"{args.trials} trials; vmapped FIFO is {plain / vmapped['fifo']:.1f}x faster"
    )

    seconds = sum(2000 * vmapped[kind] + compile_s[kind] for kind in PAPER_CONFIGS.values())
    print("\nprojected paper reproduction (7 configurations x 30 trials x 2000 episodes):")
    for label, kind in PAPER_CONFIGS.items():
        print(f"  {label:<34} {2000 * vmapped[kind] / 60:6.1f} min")
    print(
        f"  total, with compilation: {seconds / 60:.1f} min "
        f"(straightforward loop: {7 * 2000 * plain / 3600:.1f} h)"
    )


if __name__ == "__main__":
    main()
