"""Do retain's agents learn as SB3's do? The engine's TD3 or SAC against Stable-Baselines3's,
side by side on Pendulum-v1, each with the settings `retain train` gives the pair (the tuned
entry, src/retain/engine/tuned.toml: rl-baselines3-zoo's), the same budget, on this machine.

The engine runs gymnax's Pendulum-v1 (all trials vmapped, one program); SB3 runs Gymnasium's
Pendulum-v1, one seed after another, torch on one thread (replacing the earlier
benchmarks/agents.py, which gave every engine agent the 2016 paper's DDPG settings). Both are
scored by noise-free (deterministic) episodes from the same 24 held-out start states at every
evaluation: the engine's 8 + 16 resets (its task and generalization evaluations, pooled), from
which SB3's Gymnasium env is started too (``engine_starts``). Printed: the mean return per
episode ± its 90% interval at each evaluation and at the end, a one-sided
Welch test of "the engine is worse than SB3" on the final returns, and each library's
throughput (environment steps per second of wall time, per trial or seed, and per core used).
``--out FILE.json`` keeps every curve; ``--figure FILE.png`` draws both libraries' curves.

    python benchmarks/learners.py --agent td3 [--trials 10] [--sb3-seeds 5] [--out F.json]
    python benchmarks/learners.py --agent sac --sb3-seeds 0      # the engine alone
    python benchmarks/learners.py --from A.json B.json [--figure docs/figures/learners.png]
    taskset -c 0 python benchmarks/learners.py --agent td3 --trials 10 --throughput 5
"""

from __future__ import annotations

import argparse
import json
import os
import time
from pathlib import Path

import numpy as np
from scipy import stats

TASK = "gymnax/Pendulum-v1"
GYM_ID = "Pendulum-v1"


def interval90(values: np.ndarray) -> tuple[float, float]:
    """(mean, half-width of the 90% t interval) of ``values`` (n,)."""
    values = np.asarray(values, np.float64)
    if values.size < 2:
        return float(values.mean()), float("nan")
    half = stats.t.ppf(0.95, values.size - 1) * values.std(ddof=1) / np.sqrt(values.size)
    return float(values.mean()), float(half)


def engine_run(agent: str, trials: int, seed: int) -> dict:
    """The engine's tuned (or default) agent on gymnax's Pendulum-v1: per trial and evaluation
    the held-out return per episode, (trials, evaluations), and the wall time."""
    from retain.engine.config import TrainConfig
    from retain.engine.driver import run
    from retain.engine.tuned import tuned_config
    from retain.envs.task import EVALUATION_RESETS

    config, line = tuned_config(TrainConfig(agent=agent, task=TASK, trials=trials, seed=seed))
    print(line, flush=True)
    start = time.perf_counter()
    result = run(config, progress=True)
    seconds = time.perf_counter() - start
    n_task, n_general = EVALUATION_RESETS
    per_step = (n_task * result.task + n_general * result.generalization) / (n_task + n_general)
    return {
        "library": "retain",
        "agent": agent,
        "steps": (result.eval_episodes * config.steps).tolist(),
        "returns": (per_step * config.steps).tolist(),
        "seconds": seconds,
        "env_steps": config.episodes * config.steps,
        "runs": trials,
        "cores": len(os.sched_getaffinity(0)),
    }


def _sb3_model(agent: str, seed: int):
    """SB3's agent with the zoo's Pendulum-v1 settings (as the engine's tuned entry)."""
    import gymnasium as gym
    from stable_baselines3 import SAC, TD3
    from stable_baselines3.common.noise import NormalActionNoise

    env = gym.make(GYM_ID)
    if agent == "td3":
        return TD3(
            "MlpPolicy",
            env,
            gamma=0.98,
            buffer_size=200_000,
            learning_starts=10_000,
            action_noise=NormalActionNoise(np.zeros(1), 0.1 * np.ones(1)),
            train_freq=(1, "episode"),
            gradient_steps=-1,
            learning_rate=1e-3,
            policy_kwargs={"net_arch": [400, 300]},
            seed=seed,
            device="cpu",
        )
    return SAC("MlpPolicy", env, learning_rate=1e-3, seed=seed, device="cpu")


def engine_starts() -> np.ndarray:
    """(θ, θ̇) of the 8 + 16 held-out resets the engine's task and generalization evaluations
    run on gymnax's Pendulum-v1 (its evaluation's keys, in its x64 mode), (24, 2): SB3 is
    scored from the same start states, so the two differ by their policies alone."""
    import jax

    from retain.envs.registry import task_params
    from retain.envs.task import EVALUATION_RESETS, EVALUATION_SEEDS

    params = task_params(TASK)
    starts = []
    with jax.enable_x64(True):
        for seed, n in zip(EVALUATION_SEEDS, EVALUATION_RESETS, strict=True):
            for key in jax.random.split(jax.random.key(seed), n):
                _, obs = params.reset(jax.random.split(key)[0])
                cos, sin, velocity = np.asarray(obs, np.float64)
                starts.append((np.arctan2(sin, cos), velocity))
    return np.asarray(starts)


def _return_from(model, env, start: np.ndarray) -> float:
    """The return of one deterministic episode of ``model`` on Gymnasium's Pendulum-v1 from the
    state ``start`` (θ, θ̇)."""
    env.reset(seed=0)
    env.unwrapped.state = np.asarray(start, np.float64)
    obs = np.array([np.cos(start[0]), np.sin(start[0]), start[1]], np.float32)
    total, done = 0.0, False
    while not done:
        action, _ = model.predict(obs, deterministic=True)
        obs, reward, terminated, truncated, _ = env.step(action)
        total, done = total + float(reward), terminated or truncated
    return total


def sb3_run(agent: str, seeds: list[int], eval_steps: list[int]) -> dict:
    """SB3's agent, one seed after another on one torch thread: the return at each of
    ``eval_steps`` (environment steps done), (seeds, evaluations), and the wall time."""
    import gymnasium as gym
    import torch
    from stable_baselines3.common.callbacks import BaseCallback

    torch.set_num_threads(1)
    probe, starts = gym.make(GYM_ID), engine_starts()

    def score(model) -> float:  # from the engine's evaluation starts, pooled as the engine's
        return float(np.mean([_return_from(model, probe, start) for start in starts]))

    class Evaluate(BaseCallback):
        def __init__(self) -> None:
            super().__init__()
            self.returns: list[float] = []
            self.eval_seconds = 0.0

        def _on_step(self) -> bool:
            if self.num_timesteps in eval_steps:
                start = time.perf_counter()
                self.returns.append(score(self.model))
                self.eval_seconds += time.perf_counter() - start
            return True

    returns, seconds = [], 0.0
    for seed in seeds:
        model = _sb3_model(agent, seed)
        callback = Evaluate()
        first = score(model)
        start = time.perf_counter()
        model.learn(eval_steps[-1], callback=callback)
        seconds += time.perf_counter() - start - callback.eval_seconds
        returns.append([first, *callback.returns])
        print(f"SB3 {agent} seed {seed}: final return {returns[-1][-1]:.1f}", flush=True)
    return {
        "library": "SB3",
        "agent": agent,
        "steps": [0, *eval_steps],
        "returns": returns,
        "seconds": seconds,
        "env_steps": eval_steps[-1],
        "runs": len(seeds),
        "cores": 1,
    }


def every_step_training(agent: str, trials: int, episodes: int):
    """``agent``'s TrainConfig with its tuned settings on :data:`TASK` for ``trials`` trials of
    ``episodes`` episodes, evaluated once at the end, and no warm-up: every step trains (what
    the throughput and benchmarks/roofline.py time)."""
    import dataclasses

    from retain.engine.config import TrainConfig
    from retain.engine.tuned import tuned_config

    config, _ = tuned_config(TrainConfig(agent=agent, task=TASK, trials=trials))
    group = getattr(config, agent)
    return dataclasses.replace(
        config,
        episodes=episodes,
        eval_every=episodes,
        **{agent: dataclasses.replace(group, learning_starts=0)},
    )


def throughput(agent: str, trials: int, episodes: int) -> None:
    """Training throughput at the tuned settings with every step a training step (no warm-up),
    back to back in this process: the engine's trial-steps per second (its programs compiled
    by a first run, then timed), and SB3's steps per second on one torch thread. Run it under
    ``taskset -c 0`` to measure one core."""
    import torch

    from retain.engine.driver import run

    torch.set_num_threads(1)
    cores = len(os.sched_getaffinity(0))
    config = every_step_training(agent, trials, episodes)
    run(config, progress=False)  # compiles
    result = run(config, progress=False)
    engine = trials * episodes * config.steps / result.seconds
    model = _sb3_model(agent, 0)
    model.learning_starts = 0
    model.learn(config.steps)  # its first updates and allocations
    start = time.perf_counter()
    model.learn(episodes * config.steps, reset_num_timesteps=False)
    sb3 = episodes * config.steps / (time.perf_counter() - start)
    print(
        f"{agent}, {cores} core(s), every step trains: engine {engine:.1f} trial-steps/s "
        f"({trials} trials, {engine / cores:.1f} per core); SB3 {sb3:.1f} steps/s (one thread); "
        f"engine per core / SB3 per thread: {engine / cores / sb3:.2f}x"
    )


def report(runs: list[dict]) -> None:
    """Print each run's curve and final return (mean ± 90% interval), the Welch test and the
    throughput."""
    for r in runs:
        returns = np.asarray(r["returns"])
        curve = ", ".join(
            f"{s}: {interval90(returns[:, i])[0]:.0f}" for i, s in enumerate(r["steps"])
        )
        mean, half = interval90(returns[:, -1])
        steps_per_s = r["env_steps"] * r["runs"] / r["seconds"]
        print(
            f"{r['library']} {r['agent']}: final return per episode {mean:.1f} ± {half:.1f} "
            f"(90% interval, {r['runs']} runs); {steps_per_s:.1f} steps/s over all runs, "
            f"{steps_per_s / r['cores']:.1f} per core ({r['cores']} core(s), "
            f"{r['seconds']:.0f} s)\n  curve (steps: mean return): {curve}"
        )
    by_library = {r["library"]: np.asarray(r["returns"])[:, -1] for r in runs}
    if {"retain", "SB3"} <= set(by_library) and len(by_library["SB3"]) > 1:
        test = stats.ttest_ind(
            by_library["retain"], by_library["SB3"], equal_var=False, alternative="less"
        )
        print(f"Welch test, H1 'retain's final return < SB3's': p = {test.pvalue:.3g}")


def merged(paths: list[Path]) -> list[dict]:
    """The runs of the ``--out`` files ``paths``, those of one (library, agent) merged into
    one: their returns stacked, their seconds and steps added (runs of one library share its
    evaluation steps)."""
    groups: dict[tuple[str, str], dict] = {}
    for run in (r for p in paths for r in json.loads(p.read_text())):
        key = (run["library"], run["agent"])
        if key not in groups:
            groups[key] = {**run, "returns": list(run["returns"])}
            continue
        held = groups[key]
        if held["steps"] != run["steps"]:
            raise ValueError(f"{key}: runs evaluated at different steps cannot be merged")
        held["returns"] += run["returns"]
        held["runs"] += run["runs"]
        held["seconds"] += run["seconds"]
    return list(groups.values())


def figure(runs: list[dict], out: Path) -> None:
    """Both libraries' curves (mean and 90% band) in one panel per agent."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    agents = sorted({r["agent"] for r in runs})
    fig, axes = plt.subplots(1, len(agents), figsize=(5 * len(agents), 3.6), squeeze=False)
    for ax, agent in zip(axes[0], agents, strict=True):
        for r in (r for r in runs if r["agent"] == agent):
            returns = np.asarray(r["returns"])
            mean = returns.mean(axis=0)
            half = np.asarray([interval90(returns[:, i])[1] for i in range(returns.shape[1])])
            label = f"{r['library']} ({r['runs']} runs)"
            ax.plot(r["steps"], mean, label=label)
            ax.fill_between(r["steps"], mean - half, mean + half, alpha=0.2)
        ax.xaxis.set_major_formatter(lambda x, _: f"{x / 1000:.0f}k")
        ax.set(title=f"{agent.upper()} on Pendulum-v1", xlabel="environment steps")
        ax.set(ylabel="return per episode (noise-free)")
        ax.legend(loc="lower right")
    fig.tight_layout()
    fig.savefig(out, dpi=120)
    print(f"figure: {out}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--agent", choices=["td3", "sac"], default="td3")
    parser.add_argument("--trials", type=int, default=10, help="engine trials (0: skip)")
    parser.add_argument("--sb3-seeds", type=int, default=5, help="SB3 seeds (0: skip)")
    parser.add_argument("--sb3-first-seed", type=int, default=0, help="SB3's seeds start here")
    parser.add_argument("--seed", type=int, default=0, help="the engine's seed")
    parser.add_argument("--out", type=Path, help="write the curves here (JSON)")
    parser.add_argument("--figure", type=Path, help="draw the curves of --from files here")
    parser.add_argument(
        "--from", dest="sources", type=Path, nargs="+", default=[],
        help="report (and draw) the runs these --out files hold, a library's runs merged",
    )  # fmt: skip
    parser.add_argument(
        "--throughput", type=int, metavar="EPISODES",
        help="only time training (no warm-up) for this many episodes, engine then SB3",
    )  # fmt: skip
    args = parser.parse_args()
    if args.throughput:
        throughput(args.agent, args.trials, args.throughput)
        return
    if args.sources:
        runs = merged(args.sources)
        for agent in sorted({r["agent"] for r in runs}):
            report([r for r in runs if r["agent"] == agent])
        if args.figure is not None:
            figure(runs, args.figure)
        return

    from retain.engine.config import TrainConfig
    from retain.engine.tuned import tuned_config

    config, _ = tuned_config(TrainConfig(agent=args.agent, task=TASK))
    eval_steps = [e * config.steps for e in range(config.eval_every, config.episodes + 1)]
    eval_steps = eval_steps[:: config.eval_every]
    runs = []
    if args.trials:
        runs.append(engine_run(args.agent, args.trials, args.seed))
    if args.sb3_seeds:
        seeds = list(range(args.sb3_first_seed, args.sb3_first_seed + args.sb3_seeds))
        runs.append(sb3_run(args.agent, seeds, eval_steps))
    if args.out is not None:
        args.out.write_text(json.dumps(runs, indent=1))
    report(runs)


if __name__ == "__main__":
    main()
