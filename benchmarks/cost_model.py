"""Measure this machine's cost model and write it where `retain benchmark`'s estimates read it.

Pinned to one core (as each `--workers` job runs), it times short runs of the engine, each
compiled once and then timed, and solves for the model's figures:

  * seconds per trial and step, and per DDPG update at the paper's settings: Magman, 10 trials,
    200-step episodes with 10 and then 100 updates each (two equations, two unknowns);
  * TD3's and SAC's update at the paper's settings: the same with 100 updates;
  * per batch row and weight at the tuned settings: TD3 and SAC with their own settings on
    gymnax Pendulum-v1 (Magman without gymnax), every step a training step;
  * Brax's step (with the brax extra): DDPG on brax/inverted_pendulum with 10 updates;
  * compiling: the first run's time less the second's (no persistent compile cache);
  * KDE's factor: FIFO + KDE against FIFO at the paper's settings.

    .venv/bin/python benchmarks/cost_model.py            # writes ~/.cache/retain/cost_model.toml
    .venv/bin/python benchmarks/cost_model.py --dry-run  # prints it only

It takes a few minutes. The estimates then name this machine; delete the file to go back to
the default (src/retain/experiments/cost_model.toml).
"""

from __future__ import annotations

import argparse
import dataclasses
import importlib.util
import os
import platform
import sys
import time

os.sched_setaffinity(0, {min(os.sched_getaffinity(0))})  # one core, before JAX starts
os.environ["RETAIN_COMPILE_CACHE"] = "off"

from retain.engine.config import TrainConfig, paper_learner  # noqa: E402
from retain.engine.driver import run  # noqa: E402
from retain.engine.tuned import tuned_config  # noqa: E402
from retain.experiments.benchmark import network_weights  # noqa: E402
from retain.experiments.cost import (  # noqa: E402
    DEFAULT_COST_MODEL,
    CostModel,
    read_cost_model,
    user_cost_model_path,
)
from retain.numerics import machine_id  # noqa: E402
from retain.persist import write_atomic  # noqa: E402

TRIALS, STEPS = 10, 200


def timed(config: TrainConfig) -> tuple[float, float]:
    """(seconds of the first run, compile included; seconds of the second) of ``config``."""
    began = time.perf_counter()
    run(config, progress=False)
    first = time.perf_counter() - began
    return first, run(config, progress=False).seconds


def per_trial_episode(config: TrainConfig) -> tuple[float, float]:
    """(compile seconds, seconds per trial and episode) of ``config``."""
    first, second = timed(config)
    return first - second, second / (config.trials * config.episodes)


def paper(agent: str, updates: int, task: str = "magman", **fields) -> TrainConfig:
    """``agent`` with the paper's learner settings and ``updates`` per episode."""
    return TrainConfig(
        task=task,
        agent=agent,
        trials=TRIALS,
        episodes=4,
        eval_every=4,
        steps=STEPS,
        **paper_learner(agent, updates_per_episode=updates),
        **fields,
    )


def measure() -> CostModel:
    """This machine's cost model (see the module docstring)."""
    default = read_cost_model(DEFAULT_COST_MODEL)
    compile_other, few = per_trial_episode(paper("ddpg", 10))
    _, many = per_trial_episode(paper("ddpg", 100))
    update = {"ddpg": (many - few) / 90}
    step = (few - 10 * update["ddpg"]) / STEPS
    print(f"step {step:.3g} s, ddpg update {update['ddpg']:.3g} s", flush=True)
    for agent in ("td3", "sac"):
        _, seconds = per_trial_episode(paper(agent, 100))
        update[agent] = (seconds - STEPS * step) / 100
        print(f"{agent} update (paper settings) {update[agent]:.3g} s", flush=True)
    task = "gymnax/Pendulum-v1" if importlib.util.find_spec("gymnax") else "magman"
    per_weight = {}
    for agent in ("td3", "sac"):
        config, _ = tuned_config(TrainConfig(task=task, agent=agent, trials=TRIALS))
        group = getattr(config, agent)
        config = dataclasses.replace(
            config,
            episodes=1,
            eval_every=1,
            steps=STEPS,
            **{agent: dataclasses.replace(group, learning_starts=0)},
        )
        _, seconds = per_trial_episode(config)
        rows = config.learner_settings.batch_size * network_weights(config)
        per_weight[agent] = (seconds / STEPS - step) / rows
        print(f"{agent} per row and weight (tuned, {task}) {per_weight[agent]:.3g} s", flush=True)
    per_weight["ddpg"] = per_weight["td3"]  # DDPG's update is TD3's without its twin
    steps = {"other": step, "brax": default.seconds_per_step["brax"]}
    compiles = {"other": compile_other, "brax": default.compile_seconds["brax"]}
    if importlib.util.find_spec("brax"):
        compile_brax, seconds = per_trial_episode(paper("ddpg", 10, "brax/inverted_pendulum"))
        steps["brax"] = (seconds - 10 * update["ddpg"]) / STEPS
        compiles["brax"] = compile_brax
        print(f"brax step {steps['brax']:.3g} s, compile {compile_brax:.0f} s", flush=True)
    _, fifo = per_trial_episode(paper("ddpg", 100))
    _, dual = per_trial_episode(paper("ddpg", 100, memory="dual"))
    return CostModel(
        machine=f"{cpu_name()}, {os.cpu_count()} cores ({machine_id()}), one job per core",
        measured=time.strftime("%Y-%m-%d"),
        source="benchmarks/cost_model.py",
        seconds_per_step=steps,
        seconds_per_update=update,
        seconds_per_row_weight=per_weight,
        compile_seconds=compiles,
        kde_factor=dual / fifo,
        path=user_cost_model_path(),
        # the scheduler's figures are not measured here: the default's
        stage_compile_seconds=default.stage_compile_seconds,
        seconds_per_cost=default.seconds_per_cost,
    )


def cpu_name() -> str:
    """The CPU's model name (Linux's /proc/cpuinfo), else the architecture."""
    try:
        with open("/proc/cpuinfo") as info:
            for line in info:
                if line.startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--dry-run", action="store_true", help="print the model, write nothing")
    args = parser.parse_args()
    model = measure()
    text = model.to_toml()
    print(text)
    if args.dry_run:
        return
    write_atomic(model.path, text.encode())
    read_cost_model(model.path)  # what the estimates will read
    print(f"written to {model.path}", file=sys.stderr)


if __name__ == "__main__":
    main()
