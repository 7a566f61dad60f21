"""Stable-Baselines3 TD3 on Magman with the paper's two memories (``DualReplayBuffer``).

One line changes SB3's replay buffer: ``replay_buffer_class=DualReplayBuffer``. D_π is SB3's
own FIFO buffer, D_U a KDE memory fed the same stream, and each element of a mini-batch comes
from D_U with probability β. At the end, the greedy policy is evaluated from the task start and
from the generalization starts (paper Sec. IV), and the coverage of the state space by the
KDE memory is compared with that of the last experiences (what a FIFO of that size holds).

    python examples/sb3_td3_magman.py [--steps 20000] [--beta 0.25] [--kde-size 2000]
                                      [--bounds auto|magman]
"""

from __future__ import annotations

import argparse
import time

import gymnasium as gym
import numpy as np
from stable_baselines3 import TD3

import retain
from _progress import Progress  # examples/_progress.py
from retain.envs import GENERALIZATION_STARTS, TASK_START
from retain.envs.planner import zero_current_scores
from retain.integrations.sb3 import DualReplayBuffer, greedy_reward_per_step, magman_kde_bounds

#: Reward per step of the near-optimal (MPC) controller on the task and generalization starts
#: (`retain optimal`; README, "Reproducing the paper").
REFERENCE = (-0.207, -0.063)


def main(
    steps: int = 20_000,
    beta: float = 0.25,
    kde_size: int = 2000,
    seed: int = 0,
    bounds: str = "auto",
) -> dict:
    """Train and evaluate; returns the task and generalization rewards and the coverages.

    ``bounds="auto"``: the KDE normalizes by the running range of what it has seen (Magman's
    velocity is unbounded in its observation space); ``"magman"``: Magman's state box."""
    if bounds not in ("auto", "magman"):
        raise ValueError(f"bounds must be 'auto' or 'magman', got {bounds!r}")
    box_kwargs = magman_kde_bounds() if bounds == "magman" else {}
    model = TD3(
        "MlpPolicy",
        gym.make(retain.ENV_ID),
        buffer_size=steps,
        learning_starts=min(1000, steps // 2),
        batch_size=64,
        policy_kwargs={"net_arch": [64, 64]},
        replay_buffer_class=DualReplayBuffer,
        replay_buffer_kwargs={"kde_size": kde_size, "beta": beta, **box_kwargs},
        seed=seed,
        device="cpu",
    )
    start = time.perf_counter()
    model.learn(steps, callback=Progress(steps))
    seconds = time.perf_counter() - start
    buffer, params = model.replay_buffer, retain.MagmanParams()
    box = params.state_box
    stream = buffer.observations[:, 0]  # SB3's FIFO, oldest first once rolled
    stream = np.roll(stream, -buffer.pos, axis=0) if buffer.full else stream[: buffer.pos]
    recent = stream[-kde_size:]  # what a FIFO of the KDE memory's size would hold
    result = {
        "task": greedy_reward_per_step(model, TASK_START),
        "generalization": float(
            np.mean([greedy_reward_per_step(model, s) for s in GENERALIZATION_STARTS])
        ),
        "coverage_kde": retain.memory.coverage(buffer.memory.states, box),
        "coverage_recent": retain.memory.coverage(recent, box),
    }
    zero = zero_current_scores(params)  # every coil off: what an untrained policy is near
    print(
        f"TD3 + DualReplayBuffer (beta={beta}), {steps} steps in {seconds:.0f} s: reward/step "
        f"task {result['task']:.3f}, generalization {result['generalization']:.3f} (zero current "
        f"{zero[0]:.3f} / {zero[1:].mean():.3f}; near-optimal reference {REFERENCE[0]} / "
        f"{REFERENCE[1]}); coverage of the (y, ydot) grid: KDE memory "
        f"{result['coverage_kde']:.3f}, last {kde_size} experiences {result['coverage_recent']:.3f}"
    )
    return result


if __name__ == "__main__":
    parser = argparse.ArgumentParser(
        description=__doc__.splitlines()[0],
        formatter_class=argparse.ArgumentDefaultsHelpFormatter,
    )
    parser.add_argument("--steps", type=int, default=20_000, help="environment steps of training")
    parser.add_argument(
        "--beta", type=float, default=0.25, help="probability a batch element comes from D_U"
    )
    parser.add_argument("--kde-size", type=int, default=2000, help="slots of the KDE memory D_U")
    parser.add_argument("--seed", type=int, default=0, help="SB3's seed (model, env, buffer)")
    parser.add_argument(
        "--bounds",
        choices=("auto", "magman"),
        default="auto",
        help="KDE normalization: auto, the running range seen; magman, Magman's state box",
    )
    args = parser.parse_args()
    main(args.steps, args.beta, args.kde_size, args.seed, args.bounds)
