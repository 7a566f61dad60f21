"""How close the engine comes to this machine's limit.

Prints, measured in this run:
  * the machine's achieved fp32 peak: a 2048 x 2048 matmul pinned to one core and on all cores
    (each in its own process, so XLA sizes its thread pool to the cores it may use);
  * per configuration kind (FIFO, hypothetical, TDE, dual = FIFO + KDE, rank PER), at paper
    settings and 10 vmapped trials: seconds per episode of all trials, the floating-point work
    per episode from XLA's cost analysis of each phase (a DDPG update, a rollout step, a memory
    insert; transcendentals such as exp counted as one flop), the achieved GFlop/s, and its
    fraction of the measured peak;
  * the per-episode split of that time between rollout, memory inserts, updates and
    evaluation, each phase timed alone as the same vmapped compiled function the engine runs.

With ``--one-core`` the engine runs pinned to one core, as each ``--workers`` job does, and is
compared with the one-core peak (one such job per core then uses the machine in proportion).
With ``--agent td3`` (or sac) the one configuration measured is that agent at its tuned
settings on gymnax's Pendulum-v1 (src/retain/engine/tuned.toml: wide networks, batch 256, one
update per step), every step a training step (no warm-up); an update's flops are the mean over
its first eight indices (TD3's actor steps on every second). ``--settings tuned`` measures both
agents so, one after the other.

    .venv/bin/python benchmarks/roofline.py [--trials 10] [--episodes 40] [--one-core]
    .venv/bin/python benchmarks/roofline.py --agent td3 --trials 10 --episodes 2 --one-core
    .venv/bin/python benchmarks/roofline.py --one-core --settings tuned --episodes 2
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import subprocess
import sys
import time

import jax
import numpy as np

PEAK_SCRIPT = r"""
import json, time, jax, jax.numpy as jnp
n = 2048
a = jax.random.normal(jax.random.key(0), (n, n), jnp.float32)
f = jax.jit(lambda x: x @ x)
f(a).block_until_ready()
best = float("inf")
for _ in range(5):
    t = time.perf_counter(); f(a).block_until_ready(); best = min(best, time.perf_counter() - t)
print(json.dumps({"gflops": 2 * n**3 / best / 1e9}))
"""


def measured_peak(cores: list[int]) -> float:
    """GFlop/s of a fp32 matmul in a fresh process pinned to ``cores``."""
    env = {**os.environ, "OMP_NUM_THREADS": str(len(cores))}
    command = ["taskset", "-c", ",".join(map(str, cores)), sys.executable, "-c", PEAK_SCRIPT]
    out = subprocess.run(command, capture_output=True, text=True, env=env, check=True).stdout
    return json.loads(out.strip().splitlines()[-1])["gflops"]


def flops(fn, *args) -> float:
    """XLA's count of flops + transcendentals of one call of ``jax.jit(fn)(*args)``."""
    analysis = jax.jit(fn).lower(*args).compile().cost_analysis()
    if isinstance(analysis, list):  # older JAX returned one dict per device
        analysis = analysis[0]
    return float(analysis.get("flops", 0.0)) + float(analysis.get("transcendentals", 0.0))


def timed(fn, *args, repeats: int = 5) -> float:
    """Best wall seconds of a compiled call (after one warm-up)."""
    jax.block_until_ready(fn(*args))
    best = float("inf")
    for _ in range(repeats):
        began = time.perf_counter()
        jax.block_until_ready(fn(*args))
        best = min(best, time.perf_counter() - began)
    return best


#: An update's flops are averaged over this many consecutive indices (Agent.update's index).
INDICES = 8


def kind_configs(trials: int, episodes: int, agents: tuple[str, ...] = ()):
    """The configurations measured, by name: ``agents`` at their tuned settings, every step a
    training step, or (none given) each memory kind at the paper's settings."""
    from retain.engine.config import TrainConfig

    if agents:  # the agents at their tuned settings, every step a training step
        from learners import every_step_training  # benchmarks/learners.py, beside this script

        return {f"{agent}, tuned": every_step_training(agent, trials, episodes) for agent in agents}
    base = TrainConfig(trials=trials, episodes=episodes, eval_every=20)
    return {
        "fifo": base,
        "hypothetical": dataclasses.replace(base, memory="hypothetical", alpha=0.5),
        "tde": dataclasses.replace(base, memory="tde"),
        "dual": dataclasses.replace(base, memory="dual", beta=0.25),
        "fifo + rank PER": dataclasses.replace(base, sampling="rank-is"),
    }


def profile(config) -> dict[str, float]:
    """Per-episode seconds (all trials) of each phase, and the flops of one episode."""
    import jax.numpy as jnp

    from retain.agents.protocol import Transitions
    from retain.engine import training
    from retain.envs.task import has_model
    from retain.memory import core

    keys = training.trial_keys(config)
    s = training.setup(config)
    trials = jax.jit(jax.vmap(lambda k: training.init_trial(config, k)))(keys)
    split = lambda t: jax.vmap(lambda k: jax.random.split(k, 2)[1])(t.key)  # noqa: E731

    rollout = jax.jit(jax.vmap(lambda t, k: training.rollout(config, t, k)[0]))
    experiences = rollout(trials, split(trials))

    def insert(t, e, k):
        return tuple(
            core.add(spec.retention, m, e, k)[0]
            for spec, m in zip(s.layout.memories, t.memories, strict=True)
        )

    inserts = jax.jit(jax.vmap(insert), compiler_options=core.WRITE_COMPILER_OPTIONS)  # as run
    learn = jax.jit(jax.vmap(lambda t, k: training.learn(config, t, k).agent))
    evaluate = jax.jit(jax.vmap(lambda a: training.evaluate(config, a)))
    seconds = {
        "rollout": timed(rollout, trials, split(trials)),
        "memory inserts": timed(inserts, trials, experiences, split(trials)),
        "updates": timed(learn, trials, split(trials)),
        "evaluation": timed(evaluate, s.agent.acting(trials.agent)) / config.eval_every,
    }
    # flops: one update (batch B), one rollout step, one insert, per trial
    one = jax.tree_util.tree_map(lambda x: x[0], trials)
    b, sd, ad = config.learner_settings.batch_size, s.params.state_box.dim, s.params.action_box.dim
    zeros = lambda *shape: np.zeros(shape, np.float32)  # noqa: E731
    batch = Transitions(zeros(b, sd), zeros(b, ad), zeros(b), zeros(b, sd), zeros(b) > 0)
    weights = np.ones(b, np.float32)
    f_update = np.mean(
        [
            # a constant index: XLA folds the agent's branch on it, so the count is the taken one's
            flops(lambda a, i=i: s.agent.update(a, batch, weights, jnp.int32(i)), one.agent)
            for i in range(INDICES)
        ]
    )
    actor = s.agent.acting(one.agent)
    if has_model(s.params):

        def step(actor, state):
            action = training.policy(s.agent, s.params, actor, state)
            return s.params.transition(state, action)

        f_step = flops(step, actor, zeros(sd))
    else:  # an episodic task: the policy on the observation, then the environment's step
        env_state, obs = s.params.reset(jax.random.key(0))

        def step(actor, env_state, obs):
            action = training.policy(s.agent, s.params, actor, obs)
            return s.params.step(jax.random.key(1), env_state, action)

        f_step = flops(step, actor, env_state, obs)
    item = jax.tree_util.tree_map(lambda x: x[0, 0], experiences)
    f_insert = sum(
        flops(
            lambda m, i, spec=spec: core.add_one(spec.retention, m, i, jax.random.key(0))[0],
            m,
            item,
        )
        for spec, m in zip(s.layout.memories, one.memories, strict=True)
    )
    per_episode = (
        config.updates_per_episode * f_update + config.steps * f_step + config.steps * f_insert
    )
    return {**seconds, "flops per episode (1 trial)": per_episode}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--trials", type=int, default=10)
    parser.add_argument("--episodes", type=int, default=40)
    parser.add_argument(
        "--one-core", action="store_true", help="pin the engine to one core, as a worker runs"
    )
    parser.add_argument(
        "--agent", choices=["td3", "sac"], help="that agent, tuned, as learners.py runs it"
    )
    parser.add_argument(
        "--settings", choices=["paper", "tuned"], default="paper",
        help="paper: each memory kind at the paper's DDPG settings; tuned: TD3 and SAC at "
        "their tuned settings (as --agent td3, then --agent sac)",
    )  # fmt: skip
    args = parser.parse_args()
    tuned = ("td3", "sac") if args.settings == "tuned" else ()
    agents = (args.agent,) if args.agent is not None else tuned
    from retain.engine.driver import run

    cores = sorted(os.sched_getaffinity(0))
    peak_one = measured_peak(cores[:1])
    peak_all = measured_peak(cores)
    if args.one_core:  # before JAX starts its CPU backend, so that it sizes its pool to one core
        os.sched_setaffinity(0, cores[:1])
    peak = peak_one if args.one_core else peak_all
    print(f"jax {jax.__version__} on {jax.devices()[0].platform}, {len(cores)} core(s)")
    print(
        f"achieved fp32 peak (2048^2 matmul): 1 core {peak_one:,.1f} GFlop/s, "
        f"{len(cores)} cores {peak_all:,.1f} GFlop/s\n"
    )
    rows = []
    with jax.enable_x64(True):
        configs = kind_configs(args.trials, args.episodes, agents)
        for kind, config in configs.items():
            run(config, progress=False)  # compile
            result = run(config, progress=False)
            per_episode = result.seconds / config.episodes
            p = profile(config)
            work = p.pop("flops per episode (1 trial)") * config.trials
            gflops = work / per_episode / 1e9
            rows.append((kind, per_episode, work, gflops, p))
    print(
        f"{'kind':<18}{'s/episode':>11}{'MFlop/episode':>15}{'GFlop/s':>10}"
        f"{'of peak':>9}   split (rollout / inserts / updates / evaluation)"
    )
    for kind, per_episode, work, gflops, p in rows:
        total = sum(p.values())
        split = " / ".join(f"{100 * v / total:.0f}%" for v in p.values())
        print(
            f"{kind:<18}{per_episode:>11.4f}{work / 1e6:>15,.1f}{gflops:>10.2f}"
            f"{100 * gflops / peak:>8.2f}%   {split}"
        )
    settings = next(iter(configs.values()))
    print(
        f"\n({args.trials} vmapped trials, {settings.steps} steps and "
        f"{settings.updates_per_episode} updates of {settings.learner_settings.batch_size} per "
        "episode; the split times each phase alone, so it sums to about the episode time)"
    )
    if args.one_core:
        print(
            f"engine pinned to one core, 'of peak' against the one-core peak; one such job per "
            f"core ({len(cores)} cores) reaches the same fraction of the {len(cores)}-core peak"
        )


if __name__ == "__main__":
    main()
