"""Levers on the update stage (96% of a FIFO episode), each against today's code in this process.

The learn phase of one episode as the engine runs it (``training.learn``, vmapped over
``--trials`` trials, 100 updates of batch 16 at paper settings) is compiled once per variant and
timed interleaved, best of ``--rounds`` calls each; printed are ms per phase, the ratio to
today's code, and the number of fusions XLA emits per update (the loop body's kernels):

  * ``per-leaf Adam``: today's code, ``optax.adam`` over each weight and bias;
  * ``fused Adam``: ``optax.flatten(optax.adam(...))``, one Adam over the flattened parameters;
  * ``no fusion emitters``: today's code compiled with ``xla_cpu_use_fusion_emitters=false``
    (XLA's older CPU fusion code generation; other bits);
  * ``no thunk runtime``: ``xla_cpu_use_thunk_runtime=false``, the older whole-program CPU
    runtime, where this jaxlib still has it (reported as refused otherwise).

    .venv/bin/python benchmarks/update_levers.py [--trials 10] [--rounds 7]
"""

from __future__ import annotations

import argparse
import re
import time
from collections.abc import Callable

import jax
import numpy as np
import optax

from retain.agents import ddpg
from retain.engine import training
from retain.engine.config import TrainConfig


def fused_adam(config: ddpg.DDPGConfig) -> tuple[optax.GradientTransformation, ...]:
    """Both optimizers as one Adam over each network's flattened parameters."""
    return (
        optax.flatten(optax.adam(config.actor_lr)),
        optax.flatten(optax.adam(config.critic_lr)),
    )


Optimizers = Callable[[ddpg.DDPGConfig], tuple[optax.GradientTransformation, ...]]
#: name: (the optimizers, XLA compile options)
VARIANTS: dict[str, tuple[Optimizers, dict[str, bool]]] = {
    "per-leaf Adam (today)": (ddpg.optimizers, {}),
    "fused Adam (optax.flatten)": (fused_adam, {}),
    "no fusion emitters": (ddpg.optimizers, {"xla_cpu_use_fusion_emitters": False}),
    "no thunk runtime": (ddpg.optimizers, {"xla_cpu_use_thunk_runtime": False}),
}


def compiled_learn(
    trials: int, optimizers: Optimizers, options: dict[str, bool]
) -> tuple[object, tuple, int]:
    """The compiled learn phase with ``optimizers`` in place of DDPG's and XLA's compile
    ``options``, its arguments, and the fusions in its compiled program."""
    kept = ddpg.optimizers
    ddpg.optimizers = optimizers  # read when the agent is initialized and traced
    try:
        config = TrainConfig(trials=trials, episodes=40, eval_every=20)
        state = jax.jit(jax.vmap(lambda k: training.init_trial(config, k)))(
            training.trial_keys(config)
        )
        keys = jax.vmap(lambda k: jax.random.split(k, 2)[1])(state.key)
        learn = jax.jit(jax.vmap(lambda t, k: training.learn(config, t, k).agent))
        compiled = learn.lower(state, keys).compile(compiler_options=options or None)
    finally:
        ddpg.optimizers = kept
    fusions = len(re.findall(r"= \S+ fusion\(", compiled.as_text()))
    return compiled, (state, keys), fusions


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--trials", type=int, default=10)
    parser.add_argument("--rounds", type=int, default=7)
    args = parser.parse_args()
    print(f"jax {jax.__version__} on {jax.devices()[0].platform}; {args.trials} vmapped trials")
    with jax.enable_x64(True):
        built = {}
        for name, (optimizers, options) in VARIANTS.items():
            try:
                built[name] = compiled_learn(args.trials, optimizers, options)
            except Exception as error:
                if "No such compile option" not in str(error):
                    raise
                print(f"{name}: refused ({str(error).splitlines()[0]})")  # gone from jaxlib
        results = {name: fn(*call_args) for name, (fn, call_args, _) in built.items()}
        today_leaves = jax.tree_util.tree_leaves(results["per-leaf Adam (today)"])
        same_bits = {
            name: all(
                np.array_equal(a, b)
                for a, b in zip(jax.tree_util.tree_leaves(out), today_leaves, strict=True)
            )
            for name, out in results.items()
        }
        best = dict.fromkeys(built, float("inf"))
        for _ in range(args.rounds):
            for name, (fn, call_args, _) in built.items():
                began = time.perf_counter()
                jax.block_until_ready(fn(*call_args))
                best[name] = min(best[name], time.perf_counter() - began)
    today = best["per-leaf Adam (today)"]
    print(f"{'variant':<30}{'ms/learn phase':>16}{'vs today':>10}{'fusions':>9}  same bits")
    for name, seconds in best.items():
        print(
            f"{name:<30}{seconds * 1e3:>16.1f}{seconds / today:>9.2f}x{built[name][2]:>9}"
            f"  {'yes' if same_bits[name] else 'no'}"
        )


if __name__ == "__main__":
    main()
