"""Gymnasium ``Pendulum-v1`` with SB3's SAC and a distribution-based memory
(``RetentionReplayBuffer``).

The whole replay memory keeps its experiences spread over the state-action space: once full,
a new experience overwrites the stored one with the highest kernel density (paper eq. 7).
Pendulum's observation space is bounded, so the KDE bounds come from the spaces themselves.
The same run with SB3's own buffer is one flag away (``--buffer sb3``).

    python examples/pendulum_kde.py [--steps 8000] [--buffer-size 3000] [--buffer kde|sb3]
"""

from __future__ import annotations

import argparse
import time

import gymnasium as gym
from stable_baselines3 import SAC
from stable_baselines3.common.buffers import ReplayBuffer

from _progress import Progress  # examples/_progress.py
from retain.integrations.sb3 import RetentionReplayBuffer, greedy_return

#: Greedy return of a policy that swings the pendulum up and holds it from any start (200
#: steps): what well-tuned SAC reaches in the SB3 RL Zoo's benchmark.
SOLVED = -150.0


def main(steps: int = 8000, buffer_size: int = 3000, buffer: str = "kde", seed: int = 0) -> float:
    """Train SAC on Pendulum-v1; returns the mean greedy return."""
    if buffer not in ("kde", "sb3"):
        raise ValueError(f"buffer must be 'kde' or 'sb3', got {buffer!r}")
    model = SAC(
        "MlpPolicy",
        gym.make("Pendulum-v1"),
        buffer_size=buffer_size,
        learning_starts=min(500, steps // 2),
        policy_kwargs={"net_arch": [64, 64]},
        replay_buffer_class=RetentionReplayBuffer if buffer == "kde" else ReplayBuffer,
        seed=seed,
        device="cpu",
    )
    untrained = greedy_return(model, gym.make("Pendulum-v1"))  # the same 5 evaluation episodes
    start = time.perf_counter()
    model.learn(steps, callback=Progress(steps))
    score = greedy_return(model, gym.make("Pendulum-v1"))
    print(
        f"SAC + {type(model.replay_buffer).__name__} ({buffer_size} slots), {steps} steps in "
        f"{time.perf_counter() - start:.0f} s: mean greedy return {score:.1f} (untrained "
        f"{untrained:.1f}; a solved swing-up scores about {SOLVED:.0f}; --buffer "
        f"{'sb3' if buffer == 'kde' else 'kde'}: the same seed and budget, the other buffer)"
    )
    return score


if __name__ == "__main__":
    parser = argparse.ArgumentParser(
        description=__doc__.splitlines()[0],
        formatter_class=argparse.ArgumentDefaultsHelpFormatter,
    )
    parser.add_argument("--steps", type=int, default=8000, help="environment steps of training")
    parser.add_argument("--buffer-size", type=int, default=3000, help="replay memory slots")
    parser.add_argument(
        "--buffer",
        choices=("kde", "sb3"),
        default="kde",
        help="kde: RetentionReplayBuffer (eq. 7 retention); sb3: SB3's own FIFO ReplayBuffer",
    )
    parser.add_argument("--seed", type=int, default=0, help="SB3's seed (model, env, buffer)")
    args = parser.parse_args()
    main(args.steps, args.buffer_size, args.buffer, args.seed)
