"""DDPG, TD3 and SAC in the vmapped engine beside SB3's TD3 and SAC, on one pendulum task.

Both sides get the same environment steps per trial (``--episodes`` x 200) on the same task,
scored the same way:

* ``--task gymnax/Pendulum-v1`` (default; needs retain[gymnax]): the engine runs gymnax's
  Pendulum-v1, SB3 Gymnasium's (the same dynamics); the score is the greedy reward per step of
  200-step episodes from held-out resets (the engine: 8 and 16 reset keys; SB3: 24 seeds);
* ``--task pendulum``: the swing-up (``retain/PendulumSwingup-v0`` for SB3), the greedy reward
  per step from the task start and over the 24 generalization starts (docs/protocol.md).

Each side learns as it does by default:

* the engine: the learner settings of docs/protocol.md (50-50 networks, 100 updates of 16
  after every 200-step episode), persistent exploration (ε = 1: the usual benchmark setting),
  TD3 with Gaussian noise σ = 0.1, SAC sampling its own actions; all trials vmapped at once;
* SB3: its defaults (one update of 256 per step, 256-256 networks, lr 1e-3 TD3 / 3e-4 SAC)
  with γ = 0.95 as the engine's and Gaussian σ = 0.1 for TD3; one seed after the other.

Printed per agent: the mean over trials (or seeds) of the final scores with a 90% t interval,
the wall time, and the trial-steps per second (environment steps of all trials / wall time;
the engine's twice: its first run includes compiling, its second reuses the programs).

    python benchmarks/agents.py [--episodes 100] [--trials 10] [--sb3-seeds 3]
"""

from __future__ import annotations

import argparse
import time

import gymnasium as gym
import numpy as np
from scipy import stats

from retain.agents.ddpg import DDPGConfig
from retain.engine.config import TrainConfig
from retain.engine.driver import run
from retain.engine.exploration import ExplorationConfig
from retain.envs import PENDULUM_ENV_ID
from retain.envs.pendulum import PENDULUM_GENERALIZATION_STARTS, PENDULUM_TASK_START

#: The Gymnasium env SB3 trains on for each engine task.
SB3_ENV = {"pendulum": PENDULUM_ENV_ID, "gymnax/Pendulum-v1": "Pendulum-v1"}

STEPS = 200
EXPLORATION = {
    "ddpg": ExplorationConfig(decay=1.0),
    "td3": ExplorationConfig(process="gaussian", sigma=0.1, decay=1.0),
    "sac": ExplorationConfig(decay=1.0),
}


def interval(values: np.ndarray) -> str:
    """mean ± 90% t half-width of ``values`` (n > 1)."""
    values = np.asarray(values, np.float64)
    half = stats.t.ppf(0.95, len(values) - 1) * values.std(ddof=1) / np.sqrt(len(values))
    return f"{values.mean():+.4f} ± {half:.4f}"


#: The learner settings of SB3's TD3 and SAC (sizes, rates, τ, one update of 256 per step),
#: with the engine's γ = 0.95: ``--sb3-settings`` gives the engine SB3's learning budget.
SB3_SETTINGS = {
    "td3": DDPGConfig(
        actor_hidden=(400, 300), critic_state_hidden=400, critic_hidden=(300,), actor_lr=1e-3,
        critic_lr=1e-3, tau=0.005, batch_size=256, updates_per_episode=STEPS,
    ),
    "sac": DDPGConfig(
        actor_hidden=(256, 256), critic_state_hidden=256, critic_hidden=(256,), actor_lr=3e-4,
        critic_lr=3e-4, tau=0.005, batch_size=256, updates_per_episode=STEPS,
    ),
}  # fmt: skip


def engine(task: str, agent: str, episodes: int, trials: int, sb3_settings: bool) -> None:
    """Train ``agent`` in the engine twice (cold, then with its programs compiled)."""
    config = TrainConfig(
        agent=agent,
        task=task,
        trials=trials,
        episodes=episodes,
        eval_every=episodes,
        steps=STEPS,
        exploration=EXPLORATION[agent],
        ddpg=SB3_SETTINGS[agent] if sb3_settings else DDPGConfig(),
    )
    times = []
    for _ in range(2):
        result = run(config, progress=False)
        times.append(result.seconds)
    trial_steps = trials * episodes * STEPS
    print(
        f"engine {agent:<5}{' (SB3 settings)' if sb3_settings else ''} "
        f"task {interval(result.task[:, -1])}  "
        f"generalization {interval(result.generalization[:, -1])}  "
        f"{trials} trials in {times[0]:.0f} s cold / {times[1]:.0f} s warm: "
        f"{trial_steps / times[0]:,.0f} / {trial_steps / times[1]:,.0f} trial-steps/s",
        flush=True,
    )


def sb3(task: str, agent: str, episodes: int, seeds: int) -> None:
    """Train SB3's ``agent`` for the same steps, one seed after the other."""
    from stable_baselines3 import SAC, TD3
    from stable_baselines3.common.noise import NormalActionNoise

    from retain.envs.pendulum import PendulumSwingupEnv
    from retain.integrations.sb3 import greedy_return, greedy_reward_per_step

    scores, general = [], []
    began = time.perf_counter()
    for seed in range(seeds):
        env = gym.make(SB3_ENV[task])
        if agent == "td3":
            noise = NormalActionNoise(np.zeros(1), 0.1 * np.ones(1) * env.action_space.high)
            model = TD3("MlpPolicy", env, gamma=0.95, action_noise=noise, seed=seed, device="cpu")
        else:
            model = SAC("MlpPolicy", env, gamma=0.95, seed=seed, device="cpu")
        model.learn(episodes * STEPS)
        if task == "pendulum":
            probe = PendulumSwingupEnv()
            scores.append(greedy_reward_per_step(model, PENDULUM_TASK_START, probe))
            general.append(
                np.mean(
                    [
                        greedy_reward_per_step(model, s, probe)
                        for s in PENDULUM_GENERALIZATION_STARTS
                    ]
                )
            )
        else:  # 200-step episodes from held-out resets, per step
            probe = gym.make(SB3_ENV[task])
            scores.append(greedy_return(model, probe, episodes=8, seed=10_000) / STEPS)
            general.append(greedy_return(model, probe, episodes=16, seed=20_000) / STEPS)
    seconds = time.perf_counter() - began
    print(
        f"SB3    {agent:<5} task {interval(np.array(scores))}  "
        f"generalization {interval(np.array(general))}  "
        f"{seeds} seeds in {seconds:.0f} s: {seeds * episodes * STEPS / seconds:,.0f} steps/s",
        flush=True,
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--episodes", type=int, default=100, help="episodes of 200 steps")
    parser.add_argument("--trials", type=int, default=10, help="engine trials (vmapped)")
    parser.add_argument("--sb3-seeds", type=int, default=3, help="SB3 runs (0: none)")
    parser.add_argument("--agents", nargs="+", default=["ddpg", "td3", "sac"])
    parser.add_argument("--task", choices=sorted(SB3_ENV), default="gymnax/Pendulum-v1")
    parser.add_argument(
        "--sb3-settings",
        action="store_true",
        help="also the engine with SB3's sizes and one update of 256 per step: SB3's learning "
        "budget, 32x the engine's default samples (estimated 1.9e14 FLOPs for TD3's 10 trials: "
        "hours on a 2-core CPU; meant for a GPU)",
    )
    args = parser.parse_args()
    print(f"{args.task}, {args.episodes} x {STEPS} steps per trial, reward per step")
    for agent in args.agents:
        engine(args.task, agent, args.episodes, args.trials, False)
        if args.sb3_settings and agent in SB3_SETTINGS:
            engine(args.task, agent, args.episodes, args.trials, True)
    if args.sb3_seeds:
        for agent in ("td3", "sac"):
            if agent in args.agents:
                sb3(args.task, agent, args.episodes, args.sb3_seeds)


if __name__ == "__main__":
    main()
