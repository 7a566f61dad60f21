"""SB3 TD3 on Magman: steps/s with SB3's ReplayBuffer vs retain's Dual- and RetentionReplayBuffer.

All buffers run in the same process, interleaved over several rounds (so drift in machine load
hits all of them alike); each round trains a fresh model for ``--steps`` steps after a warm-up
that compiles retain's kernels; before it, every buffer is filled with ``--kde-size`` random
transitions so the KDE memories are full and every insert pays for the eq. 7 overwrite.
Prints the median steps/s of each and the ratio to SB3's buffer
(target: Dual/SB3 >= 0.7), per round and as the median of the rounds' ratios.

    python benchmarks/sb3.py [--steps 2000] [--rounds 3]
"""

from __future__ import annotations

import argparse
import statistics
import time

import gymnasium as gym
import numpy as np
import torch
from stable_baselines3 import TD3
from stable_baselines3.common.buffers import ReplayBuffer

import retain
from retain.integrations.sb3 import DualReplayBuffer, RetentionReplayBuffer, magman_kde_bounds


def prefill(model: TD3, count: int, seed: int) -> None:
    """Add ``count`` transitions of uniformly random currents, as SB3 would store them."""
    env = gym.make(retain.ENV_ID)
    env.action_space.seed(seed)
    obs, _ = env.reset(seed=seed)
    for _ in range(count):
        action = env.action_space.sample()
        next_obs, reward, terminated, truncated, _ = env.step(action)
        done = terminated or truncated
        model.replay_buffer.add(
            obs[None],
            next_obs[None],
            model.policy.scale_action(action)[None],
            np.array([reward]),
            np.array([done]),
            [{"TimeLimit.truncated": truncated and not terminated}],
        )
        obs = env.reset()[0] if done else next_obs


def steps_per_second(
    buffer_class, kwargs, steps: int, buffer_size: int, fill: int, seed: int
) -> float:
    env = gym.make(retain.ENV_ID)
    model = TD3(
        "MlpPolicy",
        env,
        buffer_size=buffer_size,
        learning_starts=0,
        replay_buffer_class=buffer_class,
        replay_buffer_kwargs=kwargs,
        seed=seed,
        device="cpu",
    )
    prefill(model, fill, seed)
    model.learn(200)  # warm-up: compiles retain's add/sample, fills past learning_starts
    start = time.perf_counter()
    model.learn(steps, reset_num_timesteps=False)
    return steps / (time.perf_counter() - start)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=2000)
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("--buffer-size", type=int, default=100_000)
    parser.add_argument("--kde-size", type=int, default=10_000)
    args = parser.parse_args()
    bounds = magman_kde_bounds()
    buffers = {
        "SB3 ReplayBuffer": (ReplayBuffer, {}),
        "DualReplayBuffer": (DualReplayBuffer, {"kde_size": args.kde_size, **bounds}),
        "RetentionReplayBuffer": (RetentionReplayBuffer, bounds),  # buffer_size is its KDE capacity
    }
    print(
        f"TD3 on {retain.ENV_ID}: {args.steps} steps x {args.rounds} rounds, buffer "
        f"{args.buffer_size}, KDE memories {args.kde_size} (RetentionReplayBuffer's whole "
        "capacity), "
        f"all pre-filled with {args.kde_size} transitions; "
        f"torch threads {torch.get_num_threads()}"
    )
    rates: dict[str, list[float]] = {name: [] for name in buffers}
    for round_ in range(args.rounds):
        for name, (cls, kwargs) in buffers.items():
            size = args.kde_size if cls is RetentionReplayBuffer else args.buffer_size
            rate = steps_per_second(cls, kwargs, args.steps, size, args.kde_size, round_)
            rates[name].append(rate)
    # This machine's speed drifts by +-20% over minutes, so each buffer is compared with the
    # SB3 run of the same round (seconds apart); the median of those paired ratios is reported.
    base = rates["SB3 ReplayBuffer"]
    for name, values in rates.items():
        ratios = [v / b for v, b in zip(values, base, strict=True)]
        print(
            f"{name:18s} {statistics.median(values):8.1f} steps/s (rounds: "
            f"{', '.join(f'{v:.1f}' for v in values)})  ratio to SB3: median "
            f"{statistics.median(ratios):.2f} (rounds: {', '.join(f'{r:.2f}' for r in ratios)})"
        )


if __name__ == "__main__":
    main()
