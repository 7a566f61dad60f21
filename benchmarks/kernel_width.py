"""KDE's kernel at a given C and at C="auto" on every benchmark task.

Per task and kernel: a KDE memory of 2,000 experiences trained with the paper's DDPG (its
defaults) for ``--episodes`` episodes of each task's length, ``--trials`` vmapped trials, as
``retain train --memory kde --kde-c C`` runs it. Prints, per trial mean (and over trials):

  * the kernel constant in use at the end (the chosen one for auto);
  * the kernel health (retain.memory.diagnostics.kernel_health): median neighbours' mass and
    the share of isolated experiences;
  * the coverage gap (retain.memory.diagnostics.coverage_gap): mean distance from a uniform
    point of the state-action box to the nearest stored experience, normalized units.

    .venv/bin/python benchmarks/kernel_width.py [--tasks magman ...] [--C 10 auto]
"""

from __future__ import annotations

import argparse
import functools
import importlib.util
import time

import jax
import numpy as np

from retain.engine import TrainConfig, training
from retain.engine.driver import kernel_health_of
from retain.experiments.benchmark import TASKS
from retain.memory.diagnostics import coverage_gap


def available(task: str) -> bool:
    """Whether the task's extra is installed."""
    extra = task.split("/")[0] if "/" in task else None
    return extra is None or importlib.util.find_spec(extra) is not None


def measure(task: str, C: float | str, trials: int, episodes: int) -> dict[str, float]:
    """Train, then the KDE memory's (memory-0) kernel and coverage, means over trials."""
    config = TrainConfig(
        memory="kde", kde_c=C, task=task, trials=trials, episodes=episodes, eval_every=episodes
    )
    began = time.perf_counter()
    with jax.enable_x64(True):
        keys = training.trial_keys(config)
        trial = jax.jit(jax.vmap(functools.partial(training.init_trial, config)))(keys)
        block = jax.jit(jax.vmap(functools.partial(training.block, config)))
        for _ in range(episodes // config.eval_every):
            trial, _ = block(trial)
        health = kernel_health_of(config, trial, vmapped=True)["memory-0-kde"]
        memory = trial.memories[0]
        states, actions = np.asarray(memory.storage.state), np.asarray(memory.storage.action)
        sizes = np.asarray(memory.size)
    params = config.params
    box = params.state_box + params.action_box
    gaps = [
        coverage_gap(np.concatenate([s[:n], a[:n]], axis=1), box)
        for s, a, n in zip(states, actions, sizes, strict=True)
    ]
    return {
        "dims": box.dim,
        "C": float(np.mean(health[:, 2])),
        "neighbours": float(np.median(health[:, 0])),
        "isolated": float(np.mean(health[:, 1])),
        "gap": float(np.mean(gaps)),
        "seconds": time.perf_counter() - began,
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--tasks", nargs="*", default=list(TASKS))
    parser.add_argument("--C", nargs="*", default=["10", "auto"])
    parser.add_argument("--trials", type=int, default=2)
    parser.add_argument("--episodes", type=int, default=20)
    args = parser.parse_args()
    print(
        f"KDE memory of 2,000, paper DDPG, {args.trials} trials x {args.episodes} episodes; "
        "C in use at the end, median neighbours' kernel mass, isolated share, coverage gap"
    )
    print("| task | dims | C asked | C in use | neighbours' mass | isolated | coverage gap | s |")
    print("| --- | --- | --- | --- | --- | --- | --- | --- |")
    for task in args.tasks:
        if not available(task):
            print(f"| {task} | skipped: its extra is not installed |")
            continue
        for asked in args.C:
            C = asked if asked == "auto" else float(asked)
            m = measure(task, C, args.trials, args.episodes)
            print(
                f"| {task} | {m['dims']} | {asked} | {m['C']:.3g} | {m['neighbours']:.3g} | "
                f"{m['isolated']:.0%} | {m['gap']:.3f} | {m['seconds']:.0f} |",
                flush=True,
            )


if __name__ == "__main__":
    main()
