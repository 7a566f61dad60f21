"""retain's flashbax buffers beside flashbax's own, back to back in one process.

Each buffer holds ``--capacity`` items (a 3-number observation, a 1-number action, reward,
next observation, done: the flashbax Pendulum loop's item), is filled first, then runs jitted
steps of one ``add`` of ``--add`` items and one ``sample`` of ``--batch`` items (a
``lax.scan`` of ``--steps`` such steps per call, so per-call overhead does not count). Prints
steps per second and items added per second, and each buffer's time over flashbax's item
buffer (the FIFO baseline, the same capacity and batch).

    .venv/bin/python benchmarks/flashbax_buffers.py [--capacity 5000] [--batch 128] [--add 1]
"""

from __future__ import annotations

import argparse
import time

import flashbax as fbx
import jax
import jax.numpy as jnp

from retain.integrations.flashbax import make_dual_buffer, make_retention_buffer
from retain.memory.retention import FIFO, KDE, Reservoir

EXAMPLE = {
    "obs": jnp.zeros(3),
    "action": jnp.zeros(1),
    "reward": jnp.zeros(()),
    "next_obs": jnp.zeros(3),
    "done": jnp.zeros((), bool),
}
FEATURES = KDE(low=(-1.0,) * 4, high=(1.0,) * 4)


def items(key: jax.Array, n: int) -> dict:
    """n random items (leaves (n, ...))."""
    k = jax.random.split(key, 4)
    return {
        "obs": jax.random.uniform(k[0], (n, 3), jnp.float32, -1.0, 1.0),
        "action": jax.random.uniform(k[1], (n, 1), jnp.float32, -1.0, 1.0),
        "reward": jax.random.normal(k[2], (n,), jnp.float32),
        "next_obs": jax.random.uniform(k[3], (n, 3), jnp.float32, -1.0, 1.0),
        "done": jnp.zeros((n,), bool),
    }


def measure(buffer, capacity: int, add: int, steps: int, repeats: int) -> float:
    """Seconds per step (one add of ``add`` items, one sample), best of ``repeats`` calls."""
    state = buffer.init(EXAMPLE)
    state = jax.jit(buffer.add)(state, items(jax.random.key(0), capacity))  # full

    @jax.jit
    def run(state, key):
        def step(state, k):
            k_items, k_sample = jax.random.split(k)
            state = buffer.add(state, items(k_items, add))
            sample = buffer.sample(state, k_sample)
            return state, jnp.sum(sample.experience["reward"])

        return jax.lax.scan(step, state, jax.random.split(key, steps))

    jax.block_until_ready(run(state, jax.random.key(1)))  # compile
    best = float("inf")
    for r in range(repeats):
        start = time.perf_counter()
        state, out = run(state, jax.random.key(2 + r))
        jax.block_until_ready(out)
        best = min(best, (time.perf_counter() - start) / steps)
    return best


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--capacity", type=int, default=5000, help="items each buffer holds")
    parser.add_argument("--batch", type=int, default=128, help="items per sample")
    parser.add_argument("--add", type=int, default=1, help="items per add")
    parser.add_argument("--steps", type=int, default=2000, help="add+sample steps per call")
    parser.add_argument("--repeats", type=int, default=3, help="calls timed (best is shown)")
    args = parser.parse_args()
    n, b, a = args.capacity, args.batch, args.add
    buffers = {
        "flashbax item buffer (FIFO)": fbx.make_item_buffer(n, b, b, add_batches=True),
        "retain FIFO": make_retention_buffer(FIFO(), n, b, b, add_batches=True),
        "retain Reservoir": make_retention_buffer(Reservoir(), n, b, b, add_batches=True),
        "retain KDE (float32)": make_retention_buffer(FEATURES, n, b, b, add_batches=True),
        "retain dual FIFO + KDE (float32)": make_dual_buffer(FEATURES, n, b, b, add_batches=True),
    }
    print(f"capacity {n}, add {a} item(s) + sample {b} per step, {jax.devices()[0].platform}")
    baseline = None
    for name, buffer in buffers.items():
        seconds = measure(buffer, n, a, args.steps, args.repeats)
        baseline = seconds if baseline is None else baseline
        print(
            f"  {name:34s} {1 / seconds:10,.0f} steps/s {a / seconds:10,.0f} items added/s "
            f"{seconds / baseline:6.2f}x flashbax's time"
        )


if __name__ == "__main__":
    main()
