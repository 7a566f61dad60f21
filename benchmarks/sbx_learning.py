"""SBX's TD3 and SAC trained from retain's SB3 buffers on Pendulum-v1: the greedy return
before and after, and the time (docs/integrations.md, SBX, quotes one run of each).

    .venv/bin/python benchmarks/sbx_learning.py [--algorithm sac] [--buffer dual] [--n-steps 3]
        [--steps 4000] [--seed 0]
"""

from __future__ import annotations

import argparse
import time

import gymnasium as gym
from sbx import SAC, TD3
from stable_baselines3.common.evaluation import evaluate_policy

from retain.integrations.sb3 import DualReplayBuffer, RetentionReplayBuffer

ALGORITHMS = {"td3": TD3, "sac": SAC}
BUFFERS = {"kde": RetentionReplayBuffer, "dual": DualReplayBuffer}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--algorithm", choices=sorted(ALGORITHMS), default="sac")
    parser.add_argument("--buffer", choices=sorted(BUFFERS), default="dual")
    parser.add_argument("--n-steps", type=int, default=3, help="n-step returns (1: none)")
    parser.add_argument("--steps", type=int, default=4000, help="environment steps")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    kwargs = {"n_steps": args.n_steps} if args.n_steps > 1 else {}
    model = ALGORITHMS[args.algorithm](
        "MlpPolicy",
        gym.make("Pendulum-v1"),
        buffer_size=args.steps,
        learning_starts=200,
        replay_buffer_class=BUFFERS[args.buffer],
        replay_buffer_kwargs=kwargs,
        seed=args.seed,
        verbose=0,
    )
    before, _ = evaluate_policy(model, gym.make("Pendulum-v1"), n_eval_episodes=5)
    start = time.perf_counter()
    model.learn(args.steps, progress_bar=False)
    seconds = time.perf_counter() - start
    after, _ = evaluate_policy(model, gym.make("Pendulum-v1"), n_eval_episodes=5)
    print(
        f"SBX {args.algorithm.upper()} + {BUFFERS[args.buffer].__name__} (n_steps "
        f"{args.n_steps}), {args.steps} steps, seed {args.seed}: greedy return {before:.0f} -> "
        f"{after:.0f} ({seconds:.0f} s, {1000 * seconds / args.steps:.1f} ms/step)"
    )


if __name__ == "__main__":
    main()
