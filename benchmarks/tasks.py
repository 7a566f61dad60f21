"""What a trial-step of each task costs in the engine: the exploring rollout (the act stage:
the actor, the noise, the task's step, its resets), vmapped over trials, compiled once.

For every registered built-in task (the gymnax ones need retain[gymnax], the Brax ones
retain[brax]), the time per trial-step of the rollout alone and of a whole training episode
(rollout, FIFO writes, 100 DDPG updates of 16), each the best of ``--repeats`` timed calls
after a warm-up call. ``--brax-backends`` also times each Brax task on each of Brax's physics
pipelines (how retain.envs.brax_tasks.BRAX_BACKEND was chosen).

    python benchmarks/tasks.py [--trials 10] [--repeats 5] [--brax-backends]
"""

from __future__ import annotations

import argparse
import functools
import time

import jax

from retain.engine import training
from retain.engine.config import TrainConfig
from retain.experiments.benchmark import TASKS

BRAX_BACKENDS = ("generalized", "positional", "spring", "mjx")


def best_seconds(f, *args, repeats: int) -> float:
    """The fastest of ``repeats`` calls of ``f(*args)`` (after one untimed call)."""
    jax.block_until_ready(f(*args))
    times = []
    for _ in range(repeats):
        began = time.perf_counter()
        jax.block_until_ready(f(*args))
        times.append(time.perf_counter() - began)
    return min(times)


def measure(task: str, trials: int, repeats: int) -> None:
    """Print the rollout's and a whole episode's time per trial-step for ``task``."""
    config = TrainConfig(task=task, trials=trials, episodes=1, eval_every=1)
    with jax.enable_x64(True):
        trials_state = jax.jit(jax.vmap(functools.partial(training.init_trial, config)))(
            training.trial_keys(config)
        )
        keys = jax.random.split(jax.random.key(1), trials)
        rollout = jax.jit(jax.vmap(functools.partial(training.rollout, config)))
        episode = jax.jit(jax.vmap(functools.partial(training.episode, config)))
        acting = best_seconds(rollout, trials_state, keys, repeats=repeats)
        whole = best_seconds(episode, trials_state, repeats=repeats)
    steps = trials * config.steps
    print(
        f"{task:<33} rollout {1e6 * acting / steps:7.2f} µs/trial-step   "
        f"episode {1e6 * whole / steps:7.2f} µs/trial-step",
        flush=True,
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--trials", type=int, default=10)
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--tasks", nargs="+", default=list(TASKS))
    parser.add_argument("--brax-backends", action="store_true")
    args = parser.parse_args()
    print(f"{args.trials} trials x 200 steps, DDPG's actor, best of {args.repeats}")
    for task in args.tasks:
        measure(task, args.trials, args.repeats)
    if args.brax_backends:
        from retain.envs.brax_tasks import BRAX_TASKS, BraxTask
        from retain.envs.registry import register_task

        for name in BRAX_TASKS:
            for backend in BRAX_BACKENDS:
                task = f"brax/{name}@{backend}"
                register_task(functools.partial(BraxTask, name, backend), name=task)
                measure(task, args.trials, args.repeats)


if __name__ == "__main__":
    main()
