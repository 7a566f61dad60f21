"""Does the bound-free SB3 one-liner learn? retain's buffers against SB3's own, same steps/seed.

Magman (TD3, the settings of ``examples/sb3_td3_magman.py``): SB3's ``ReplayBuffer`` against
``DualReplayBuffer`` without bounds (the README one-liner: the KDE normalizes by the running
range of the data, ``RunningKDE``) and with Magman's box (``magman_kde_bounds()``). Printed per
run: greedy reward per step from the task start and mean over the generalization starts (paper
Sec. IV), and the coverage of the (y, ẏ) grid by the KDE memory (D_U) and by the last
``kde_size`` experiences (what a FIFO of D_U's size holds), plus the wall time.

Unbounded Pendulum (SAC, the settings of ``examples/pendulum_kde.py``, on
``UnboundedObservation(Pendulum-v1)``, so that no bound is known): SB3's ``ReplayBuffer``
against ``RetentionReplayBuffer`` without bounds, both of ``--pendulum-buffer`` slots; mean greedy
return over 5 episodes.

    python benchmarks/sb3_learning.py [--steps 20000] [--pendulum-steps 8000] [--seeds 0 1]
"""

from __future__ import annotations

import argparse
import time

import gymnasium as gym
import numpy as np
from stable_baselines3 import SAC, TD3
from stable_baselines3.common.buffers import ReplayBuffer

import retain
from retain.envs import GENERALIZATION_STARTS, TASK_START, UnboundedObservation
from retain.integrations.sb3 import (
    DualReplayBuffer,
    RetentionReplayBuffer,
    greedy_return,
    greedy_reward_per_step,
    magman_kde_bounds,
)

KDE_SIZE = 2000
MAGMAN_BUFFERS = {
    "SB3 ReplayBuffer": (ReplayBuffer, {}),
    "DualReplayBuffer, no bounds": (DualReplayBuffer, {"kde_size": KDE_SIZE, "beta": 0.25}),
    "DualReplayBuffer, Magman's box": (
        DualReplayBuffer,
        {"kde_size": KDE_SIZE, "beta": 0.25, **magman_kde_bounds()},
    ),
}


def magman_run(name: str, steps: int, seed: int) -> dict[str, float | str]:
    """Train TD3 on Magman with one buffer; scores and coverages."""
    buffer_class, kwargs = MAGMAN_BUFFERS[name]
    model = TD3(
        "MlpPolicy",
        gym.make(retain.ENV_ID),
        buffer_size=steps,
        learning_starts=min(1000, steps // 2),
        batch_size=64,
        policy_kwargs={"net_arch": [64, 64]},
        replay_buffer_class=buffer_class,
        replay_buffer_kwargs=kwargs,
        seed=seed,
        device="cpu",
    )
    start = time.perf_counter()
    model.learn(steps)
    seconds = time.perf_counter() - start
    buffer, box = model.replay_buffer, retain.MagmanParams().state_box
    stream = buffer.observations[:, 0]
    stream = np.roll(stream, -buffer.pos, axis=0) if buffer.full else stream[: buffer.pos]
    memory = getattr(buffer, "memory", None)
    return {
        "buffer": name,
        "seed": seed,
        "task": greedy_reward_per_step(model, TASK_START),
        "generalization": float(
            np.mean([greedy_reward_per_step(model, s) for s in GENERALIZATION_STARTS])
        ),
        "coverage_kde": np.nan if memory is None else retain.memory.coverage(memory.states, box),
        "coverage_recent": retain.memory.coverage(stream[-KDE_SIZE:], box),
        "seconds": seconds,
    }


def pendulum_run(name: str, steps: int, size: int, seed: int) -> dict[str, float | str]:
    """Train SAC on the unbounded-observation Pendulum with one buffer."""
    buffer_class = {
        "SB3 ReplayBuffer": ReplayBuffer,
        "RetentionReplayBuffer, no bounds": RetentionReplayBuffer,
    }
    model = SAC(
        "MlpPolicy",
        UnboundedObservation(gym.make("Pendulum-v1")),
        buffer_size=size,
        learning_starts=min(500, steps // 2),
        policy_kwargs={"net_arch": [64, 64]},
        replay_buffer_class=buffer_class[name],
        seed=seed,
        device="cpu",
    )
    start = time.perf_counter()
    model.learn(steps)
    seconds = time.perf_counter() - start
    score = greedy_return(model, gym.make("Pendulum-v1"))  # about -1400 untrained, -150 solved
    return {"buffer": name, "seed": seed, "return": score, "seconds": seconds}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=20_000, help="Magman TD3 steps")
    parser.add_argument("--pendulum-steps", type=int, default=8000, help="0: skip Pendulum")
    parser.add_argument("--pendulum-buffer", type=int, default=3000)
    parser.add_argument("--seeds", type=int, nargs="+", default=[0])
    args = parser.parse_args()

    print(f"Magman, TD3, {args.steps} steps per run")
    print("| buffer | seed | task reward/step | generalization | coverage D_U | coverage last "
          f"{KDE_SIZE} | wall s |")  # fmt: skip
    print("|---|---|---|---|---|---|---|")
    for seed in args.seeds:
        for name in MAGMAN_BUFFERS:
            r = magman_run(name, args.steps, seed)
            print(
                f"| {r['buffer']} | {seed} | {r['task']:.3f} | {r['generalization']:.3f} | "
                f"{r['coverage_kde']:.3f} | {r['coverage_recent']:.3f} | {r['seconds']:.0f} |",
                flush=True,
            )
    if args.pendulum_steps:
        print(
            f"\nUnboundedObservation(Pendulum-v1), SAC, {args.pendulum_steps} steps, "
            f"{args.pendulum_buffer} slots"
        )
        print("| buffer | seed | mean greedy return | wall s |\n|---|---|---|---|")
        for seed in args.seeds:
            for name in ("SB3 ReplayBuffer", "RetentionReplayBuffer, no bounds"):
                r = pendulum_run(name, args.pendulum_steps, args.pendulum_buffer, seed)
                print(f"| {name} | {seed} | {r['return']:.1f} | {r['seconds']:.0f} |", flush=True)


if __name__ == "__main__":
    main()
