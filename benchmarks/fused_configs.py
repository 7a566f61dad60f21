"""Configurations fused into one program (issue 28, item 3): does it pay on this machine?

Fig. 3's α values and Fig. 5's β values differ only in traced knobs, so
``retain.engine.driver.run_fused`` can train them as one vmapped program over all their trials.
This times, for each kind (dual over β, hypothetical over α), three configurations trained
apart (``run``, one after the other) against the same three fused (``run_fused``), at a
reproduction job's width (``--trials``, 10 per configuration at the paper's scale, so 30 fused)
and wider, pinned to one core as each ``--workers`` job is. Both sides are compiled first; the
rounds interleave them, and the printed ratio is fused / apart per round and of the best
times, in the same process:

    .venv/bin/python benchmarks/fused_configs.py [--trials 10 30] [--episodes 20] [--rounds 4]
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import time

import jax

from retain.engine.config import TrainConfig
from retain.engine.driver import run, run_fused

#: The traced knob of each kind and the three values fused (Fig. 5's β, Fig. 3's α).
KINDS = {"dual": ("beta", (0.25, 0.5, 0.75)), "hypothetical": ("alpha", (0.25, 0.5, 1.0))}


def configs(kind: str, trials: int, episodes: int) -> list[TrainConfig]:
    """The three configurations of ``kind`` that differ only in its knob."""
    knob, values = KINDS[kind]
    base = TrainConfig(memory=kind, trials=trials, episodes=episodes, eval_every=episodes // 2)
    return [dataclasses.replace(base, **{knob: v}) for v in values]


def apart(group: list[TrainConfig]) -> float:
    """Wall seconds of training each configuration on its own, one after the other."""
    began = time.perf_counter()
    for config in group:
        run(config, progress=False)
    return time.perf_counter() - began


def fused(group: list[TrainConfig]) -> float:
    """Wall seconds of training them as one program."""
    began = time.perf_counter()
    run_fused(group, progress=False)
    return time.perf_counter() - began


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--trials", type=int, nargs="+", default=[10, 30])
    parser.add_argument("--episodes", type=int, default=20, help="episodes per round")
    parser.add_argument("--rounds", type=int, default=4)
    parser.add_argument("--kinds", nargs="+", default=list(KINDS), choices=list(KINDS))
    parser.add_argument("--all-cores", action="store_true", help="do not pin to one core")
    args = parser.parse_args()
    if args.episodes < 2 or args.episodes % 2:
        parser.error("--episodes must be an even number ≥ 2 (two evaluation blocks)")
    if not args.all_cores:  # before JAX starts its CPU backend, so its pool has one core
        os.sched_setaffinity(0, sorted(os.sched_getaffinity(0))[:1])
    print(
        f"jax {jax.__version__} on {jax.devices()[0].platform}, "
        f"{len(os.sched_getaffinity(0))} core(s); {args.episodes} episodes per round, "
        f"paper settings otherwise; seconds for three configurations\n"
    )
    print("kind          trials/config  apart (best)  fused (best)  fused/apart: best, per round")
    for kind in args.kinds:
        for trials in args.trials:
            group = configs(kind, trials, args.episodes)
            apart(group), fused(group)  # compile both (the programs are shared across knobs)
            times: dict[str, list[float]] = {"apart": [], "fused": []}
            for _ in range(args.rounds):
                times["apart"].append(apart(group))
                times["fused"].append(fused(group))
            best = {side: min(seconds) for side, seconds in times.items()}
            rounds = " ".join(
                f"{f / a:.2f}" for a, f in zip(times["apart"], times["fused"], strict=True)
            )
            print(
                f"{kind:<13} {trials:>13}  {best['apart']:10.2f} s  {best['fused']:10.2f} s"
                f"  {best['fused'] / best['apart']:.2f}; {rounds}",
                flush=True,
            )


if __name__ == "__main__":
    main()
