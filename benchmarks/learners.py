"""Do retain's agents learn as SB3's do? The engine's TD3 or SAC against Stable-Baselines3's,
side by side on one task, each with the settings `retain train` gives the pair (its tuned
entry in src/retain/engine/tuned.toml, or the agent's defaults), the same budget, this machine.

Tasks (``--task``): ``pendulum`` (gymnax's Pendulum-v1 for the engine, Gymnasium's for SB3;
20,000 steps, the zoo's settings), ``mountaincar`` (MountainCarContinuous-v0 likewise; SAC
only, 50,000 steps, the zoo's settings with gSDE exploration; ``--without-gsde`` runs both
libraries without it) and ``brax-pendulum`` (Brax's inverted_pendulum, both libraries on
retain's adapter of it, SB3 through :class:`retain.envs.TaskEnv`; each agent's defaults,
10,000 steps).

The engine runs all trials vmapped, one program; SB3 runs one seed after another, torch on
one thread. Both are scored by noise-free (deterministic) episodes from the same 24 held-out
start states at every evaluation: the engine's 8 + 16 resets (its task and generalization
evaluations, pooled), from which SB3's env is started too (``engine_starts``; on Brax, SB3 is
scored on the engine's task from its resets). Printed: the mean return per episode ± its 90%
interval at each evaluation and at the end, a one-sided Welch test of "the engine is worse
than SB3" on the final returns, and each library's throughput (environment steps per second
of wall time, per trial or seed, and per core used). ``--out FILE.json`` keeps every curve;
``--figure FILE.png`` draws both libraries' curves, one panel per (task, agent).

    python benchmarks/learners.py --agent td3 [--trials 10] [--sb3-seeds 5] [--out F.json]
    python benchmarks/learners.py --agent sac --sb3-seeds 0      # the engine alone
    python benchmarks/learners.py --task mountaincar --agent sac --trials 5 --sb3-seeds 5
    python benchmarks/learners.py --from A.json B.json [--figure docs/figures/learners.png]
    taskset -c 0 python benchmarks/learners.py --agent td3 --trials 10 --throughput 5
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
from scipy import stats


@dataclasses.dataclass(frozen=True)
class Bench:
    """One task of the benchmark: the engine's task, SB3's Gymnasium env (None: retain's
    TaskEnv over the engine's task), and the run's length where the task has no tuned entry."""

    task: str
    title: str
    gym_id: str | None
    agents: tuple[str, ...]
    episodes: int | None = None
    eval_every: int | None = None


BENCHES: dict[str, Bench] = {
    "pendulum": Bench("gymnax/Pendulum-v1", "Pendulum-v1", "Pendulum-v1", ("td3", "sac")),
    "mountaincar": Bench(
        "gymnax/MountainCarContinuous-v0",
        "MountainCarContinuous-v0",
        "MountainCarContinuous-v0",
        ("sac",),
    ),
    "brax-pendulum": Bench(
        "brax/inverted_pendulum", "Brax inverted_pendulum", None, ("td3", "sac"), 50, 5
    ),
}


def interval90(values: np.ndarray) -> tuple[float, float]:
    """(mean, half-width of the 90% t interval) of ``values`` (n,)."""
    values = np.asarray(values, np.float64)
    if values.size < 2:
        return float(values.mean()), float("nan")
    half = stats.t.ppf(0.95, values.size - 1) * values.std(ddof=1) / np.sqrt(values.size)
    return float(values.mean()), float(half)


def engine_config(bench: Bench, agent: str, trials: int = 1, seed: int = 0):
    """The TrainConfig ``retain train`` gives ``agent`` on ``bench``'s task (its tuned entry, or
    the agent's defaults with the bench's length), and the line saying which."""
    from retain.engine.config import TrainConfig
    from retain.engine.tuned import tuned_config

    config = TrainConfig(agent=agent, task=bench.task, trials=trials, seed=seed)
    if bench.episodes is not None:
        config = dataclasses.replace(config, episodes=bench.episodes, eval_every=bench.eval_every)
    return tuned_config(config)


def engine_run(
    bench: Bench, agent: str, trials: int, seed: int, without_gsde: bool = False
) -> dict:
    """The engine's tuned (or default) agent on ``bench``'s task: per trial and evaluation the
    held-out return per episode, (trials, evaluations), and the wall time. ``without_gsde``:
    SAC's own exploration in place of the entry's gSDE."""
    from retain.agents.sac import SACConfig
    from retain.engine.driver import run
    from retain.envs.task import EVALUATION_RESETS
    from retain.numerics import fingerprint_id

    config, line = engine_config(bench, agent, trials, seed)
    if without_gsde:
        plain = {
            "use_sde": False,
            "log_std_init": SACConfig().log_std_init,
            "sde_sample_freq": None,
        }
        config = dataclasses.replace(config, sac=dataclasses.replace(config.sac, **plain))
        line += "; without gSDE"
    print(line, flush=True)
    start = time.perf_counter()
    result = run(config, progress=True)
    seconds = time.perf_counter() - start
    n_task, n_general = EVALUATION_RESETS
    per_step = (n_task * result.task + n_general * result.generalization) / (n_task + n_general)
    return {
        "library": "retain without gSDE" if without_gsde else "retain",
        "numerics": fingerprint_id(),
        "task": bench.task,
        "agent": agent,
        "steps": (result.eval_episodes * config.steps).tolist(),
        "returns": (per_step * config.steps).tolist(),
        "seconds": seconds,
        "env_steps": config.episodes * config.steps,
        "runs": trials,
        "cores": len(os.sched_getaffinity(0)),
    }


def _sb3_model(
    bench: Bench, agent: str, seed: int, per_episode: bool = False, without_gsde: bool = False
):
    """SB3's agent on ``bench``'s task with the settings the engine's pair runs: the zoo's
    (Pendulum-v1; MountainCarContinuous-v0 with gSDE) or SB3's defaults, TD3 with the
    N(0, 0.1²) action noise the engine's TD3 explores by (SB3's TD3 has none by default).
    ``per_episode``: its updates at the end of each episode, one per step, as the engine's
    (gSDE's noise still drawn every train_freq steps, as before); ``without_gsde``:
    MountainCarContinuous-v0 without gSDE (and its log_std_init)."""
    model = _sb3_settings(bench, agent, seed, without_gsde)
    if per_episode:
        if model.use_sde and model.sde_sample_freq == -1:  # it drew at each rollout's start
            model.sde_sample_freq = model.train_freq.frequency
        model.train_freq = type(model.train_freq)(1, type(model.train_freq.unit)("episode"))
        model.gradient_steps = -1
    return model


def _sb3_settings(bench: Bench, agent: str, seed: int, without_gsde: bool = False):
    """SB3's agent on ``bench``'s task with its own update schedule (:func:`_sb3_model`)."""
    from stable_baselines3 import SAC, TD3
    from stable_baselines3.common.noise import NormalActionNoise

    env = _sb3_env(bench, agent)
    noise = NormalActionNoise(np.zeros(1), 0.1 * np.ones(1))
    common = {"seed": seed, "device": "cpu"}
    if bench.task == "gymnax/Pendulum-v1" and agent == "td3":
        return TD3(
            "MlpPolicy",
            env,
            gamma=0.98,
            buffer_size=200_000,
            learning_starts=10_000,
            action_noise=noise,
            train_freq=(1, "episode"),
            gradient_steps=-1,
            learning_rate=1e-3,
            policy_kwargs={"net_arch": [400, 300]},
            **common,
        )
    if bench.task == "gymnax/Pendulum-v1":
        return SAC("MlpPolicy", env, learning_rate=1e-3, **common)
    if bench.task == "gymnax/MountainCarContinuous-v0":
        gsde = {} if without_gsde else {"log_std_init": -3.67}
        return SAC(
            "MlpPolicy",
            env,
            learning_rate=3e-4,
            buffer_size=50_000,
            batch_size=512,
            ent_coef=0.1,
            train_freq=32,
            gradient_steps=32,
            gamma=0.9999,
            tau=0.01,
            learning_starts=0,
            use_sde=not without_gsde,
            policy_kwargs={"net_arch": [64, 64], **gsde},
            **common,
        )
    if agent == "td3":
        return TD3("MlpPolicy", env, action_noise=noise, **common)
    return SAC("MlpPolicy", env, **common)


def _sb3_env(bench: Bench, agent: str):
    """SB3's training env of ``bench``: Gymnasium's, or retain's TaskEnv over the engine's task
    with the engine's episode length."""
    import gymnasium as gym

    if bench.gym_id is not None:
        return gym.make(bench.gym_id)
    from retain.envs import TaskEnv
    from retain.envs.registry import task_params

    config, _ = engine_config(bench, agent)
    return TaskEnv(task_params(bench.task), max_steps=config.steps)


def _pendulum_state(obs: np.ndarray) -> np.ndarray:
    """Gymnasium Pendulum-v1's state (θ, θ̇) of the observation (cos θ, sin θ, θ̇)."""
    cos, sin, velocity = obs
    return np.asarray([np.arctan2(sin, cos), velocity])


#: Per Gymnasium env: its state from the engine's first observation (gymnax's observation of
#: the same state), and its observation of that state as Gymnasium gives it.
GYM_STATES: dict[str, tuple[Callable, Callable]] = {
    "Pendulum-v1": (
        _pendulum_state,
        lambda s: np.array([np.cos(s[0]), np.sin(s[0]), s[1]], np.float32),
    ),
    "MountainCarContinuous-v0": (lambda obs: obs, lambda s: np.asarray(s, np.float32)),
}


def engine_resets() -> list:
    """The keys of the 8 + 16 held-out resets the engine's task and generalization evaluations
    run (its evaluation's keys, in its x64 mode), each split as the evaluation splits it:
    [(reset key, steps key)]."""
    import jax

    from retain.envs.task import EVALUATION_RESETS, EVALUATION_SEEDS

    keys = []
    with jax.enable_x64(True):
        for seed, n in zip(EVALUATION_SEEDS, EVALUATION_RESETS, strict=True):
            for key in jax.random.split(jax.random.key(seed), n):
                keys.append(tuple(jax.random.split(key)))
    return keys


def engine_starts(bench: Bench) -> np.ndarray:
    """The Gymnasium states of the engine's 24 held-out resets (:func:`engine_resets`),
    (24, state dim): SB3 is scored from the same start states, so the two differ by their
    policies alone."""
    import jax

    from retain.envs.registry import task_params

    params, (to_state, _) = task_params(bench.task), GYM_STATES[bench.gym_id]
    with jax.enable_x64(True):
        return np.asarray(
            [to_state(np.asarray(params.reset(k)[1], np.float64)) for k, _ in engine_resets()]
        )


def _return_from(model, env, start: np.ndarray) -> float:
    """The return of one deterministic episode of ``model`` on Gymnasium's env from the state
    ``start``."""
    env.reset(seed=0)
    env.unwrapped.state = np.asarray(start, np.float64)
    obs = GYM_STATES[env.spec.id][1](start)
    total, done = 0.0, False
    while not done:
        action, _ = model.predict(obs, deterministic=True)
        obs, reward, terminated, truncated, _ = env.step(action)
        total, done = total + float(reward), terminated or truncated
    return total


def task_scorer(bench: Bench, agent: str) -> Callable:
    """``score(model)``: the mean return of ``model``'s deterministic episodes on the engine's
    own task from its 24 held-out resets, each ``steps`` long or until the task ends (as the
    engine's evaluation counts them)."""
    import jax

    from retain.envs.registry import task_params

    params = task_params(bench.task)
    steps = engine_config(bench, agent)[0].steps
    reset, step = jax.jit(params.reset), jax.jit(params.step)
    resets = engine_resets()

    def score(model) -> float:
        returns = []
        for k_reset, k_steps in resets:
            state, obs = reset(k_reset)
            total = 0.0
            for k in jax.random.split(k_steps, steps):
                action, _ = model.predict(np.asarray(obs), deterministic=True)
                state, obs, reward, terminated, truncated = step(k, state, action)
                total += float(reward)
                if terminated or truncated:
                    break
            returns.append(total)
        return float(np.mean(returns))

    return score


def sb3_run(
    bench: Bench,
    agent: str,
    seeds: list[int],
    eval_steps: list[int],
    per_episode: bool = False,
    without_gsde: bool = False,
) -> dict:
    """SB3's agent, one seed after another on one torch thread: the return at each of
    ``eval_steps`` (environment steps done), (seeds, evaluations), and the wall time.
    ``per_episode``, ``without_gsde``: as :func:`_sb3_model`, its library named so."""
    import gymnasium as gym
    import torch
    from stable_baselines3.common.callbacks import BaseCallback

    torch.set_num_threads(1)
    if bench.gym_id is None:
        score = task_scorer(bench, agent)
    else:
        probe, starts = gym.make(bench.gym_id), engine_starts(bench)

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
        model = _sb3_model(bench, agent, seed, per_episode, without_gsde)
        callback = Evaluate()
        first = score(model)
        start = time.perf_counter()
        model.learn(eval_steps[-1], callback=callback)
        seconds += time.perf_counter() - start - callback.eval_seconds
        returns.append([first, *callback.returns])
        print(f"SB3 {agent} seed {seed}: final return {returns[-1][-1]:.1f}", flush=True)
    return {
        "library": "SB3"
        + (", updates after each episode" if per_episode else "")
        + (" without gSDE" if without_gsde else ""),
        "task": bench.task,
        "agent": agent,
        "steps": [0, *eval_steps],
        "returns": returns,
        "seconds": seconds,
        "env_steps": eval_steps[-1],
        "runs": len(seeds),
        "cores": 1,
    }


def every_step_training(agent: str, trials: int, episodes: int):
    """``agent``'s TrainConfig with its tuned settings on Pendulum-v1 for ``trials`` trials of
    ``episodes`` episodes, evaluated once at the end, and no warm-up: every step trains (what
    the throughput and benchmarks/roofline.py time)."""
    config, _ = engine_config(BENCHES["pendulum"], agent, trials)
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
    model = _sb3_model(BENCHES["pendulum"], agent, 0)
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
    for library, final in by_library.items():
        # each SB3 run against the engine's of the same variant ("... without gSDE"), if any
        engine = "retain" + library[len("SB3") :]
        engine = engine if engine in by_library else "retain"
        if not library.startswith("SB3") or engine not in by_library or len(final) < 2:
            continue
        test = stats.ttest_ind(by_library[engine], final, equal_var=False, alternative="less")
        print(f"Welch test, H1 '{engine}'s final return < {library}'s': p = {test.pvalue:.3g}")


#: The task of a run in an --out file written before runs named theirs (Pendulum-v1 only).
FIRST_TASK = "gymnax/Pendulum-v1"


def merged(paths: list[Path]) -> list[dict]:
    """The runs of the ``--out`` files ``paths``, those of one (library, task, agent) merged
    into one: their returns stacked, their seconds and steps added (runs of one library share
    its evaluation steps)."""
    groups: dict[tuple[str, str, str], dict] = {}
    for run in (r for p in paths for r in json.loads(p.read_text())):
        run = {"task": FIRST_TASK, **run}
        key = (run["library"], run["task"], run["agent"])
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
    """Both libraries' curves (mean and 90% band) in one panel per (task, agent)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    titles = {b.task: b.title for b in BENCHES.values()}
    panels = sorted({(r["task"], r["agent"]) for r in runs})
    fig, axes = plt.subplots(1, len(panels), figsize=(6 * len(panels), 4.0), squeeze=False)
    for ax, (task, agent) in zip(axes[0], panels, strict=True):
        shown = [r for r in runs if (r["task"], r["agent"]) == (task, agent)]
        values = np.concatenate([np.ravel(r["returns"]) for r in shown])
        pad = 0.05 * (values.max() - values.min() or 1.0)
        # a band of 2 or 3 runs reaches far past every return: the axis shows the returns
        ax.set_ylim(values.min() - pad, values.max() + pad)
        for r in shown:
            returns = np.asarray(r["returns"])
            mean = returns.mean(axis=0)
            half = np.asarray([interval90(returns[:, i])[1] for i in range(returns.shape[1])])
            label = f"{r['library']} ({r['runs']} runs)"
            ax.plot(r["steps"], mean, label=label)
            ax.fill_between(r["steps"], mean - half, mean + half, alpha=0.2)
        ax.xaxis.set_major_formatter(lambda x, _: f"{x / 1000:g}k")
        ax.set(title=f"{agent.upper()} on {titles.get(task, task)}", xlabel="environment steps")
        ax.set(ylabel="return per episode (noise-free)")
        ax.legend(loc="lower right")
    fig.tight_layout()
    fig.savefig(out, dpi=120)
    print(f"figure: {out}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--task", choices=sorted(BENCHES), default="pendulum")
    parser.add_argument("--agent", choices=["td3", "sac"], default="td3")
    parser.add_argument("--trials", type=int, default=10, help="engine trials (0: skip)")
    parser.add_argument("--sb3-seeds", type=int, default=5, help="SB3 seeds (0: skip)")
    parser.add_argument("--sb3-first-seed", type=int, default=0, help="SB3's seeds start here")
    parser.add_argument("--seed", type=int, default=0, help="the engine's seed")
    parser.add_argument(
        "--sb3-per-episode", action="store_true",
        help="SB3 updates at the end of each episode (one per step), as the engine does",
    )  # fmt: skip
    parser.add_argument(
        "--without-gsde", action="store_true",
        help="mountaincar: both libraries without the zoo's gSDE exploration",
    )  # fmt: skip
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
        for task, agent in sorted({(r["task"], r["agent"]) for r in runs}):
            print(f"== {agent} on {task}")
            report([r for r in runs if (r["task"], r["agent"]) == (task, agent)])
        if args.figure is not None:
            figure(runs, args.figure)
        return

    bench = BENCHES[args.task]
    if args.without_gsde and args.task != "mountaincar":
        parser.error("--without-gsde belongs to --task mountaincar (its entry explores by gSDE)")
    if args.agent not in bench.agents:
        parser.error(f"--task {args.task} runs {' or '.join(bench.agents)}, not {args.agent}")
    config, _ = engine_config(bench, args.agent)
    eval_steps = [e * config.steps for e in range(config.eval_every, config.episodes + 1)]
    eval_steps = eval_steps[:: config.eval_every]
    runs = []
    if args.trials:
        runs.append(engine_run(bench, args.agent, args.trials, args.seed, args.without_gsde))
    if args.sb3_seeds:
        seeds = list(range(args.sb3_first_seed, args.sb3_first_seed + args.sb3_seeds))
        runs.append(
            sb3_run(bench, args.agent, seeds, eval_steps, args.sb3_per_episode, args.without_gsde)
        )
    if args.out is not None:
        args.out.write_text(json.dumps(runs, indent=1))
    report(runs)


if __name__ == "__main__":
    main()
