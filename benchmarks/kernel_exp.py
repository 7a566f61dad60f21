"""Where a KDE kernel row's time goes, and whether another ``exp`` pays (a lever, not kept).

A KDE insert at N = 1e5 computes two kernel rows ``exp(-C/2 · |f_j - x|²)`` over the stored
features (``retention.kernel_row``). Timed here, inside a ``lax.scan`` of ``--rows`` rows over
one (D, N) float32 feature array, best of ``--rounds``, interleaved, in µs per row:

  * ``kernel_row`` (the library's, XLA's ``exp``);
  * ``squared_distances`` alone (no ``exp``; the library's, which ``kernel_row`` calls): the part
    an ``exp`` cannot speed up;
  * ``exp2`` of a rescaled argument;
  * a polynomial ``exp`` written in ``jnp`` (Cody-Waite reduction, degree 6), with its largest
    relative error against float64 beside XLA's.

    taskset -c 0 .venv/bin/python benchmarks/kernel_exp.py [--size 100000] [--rows 200]
"""

from __future__ import annotations

import argparse
import time
from collections.abc import Callable

import jax
import jax.numpy as jnp
import numpy as np

from retain.memory.retention import KERNEL_DTYPE, kernel_row, squared_distances

C = 10.0
LOG2E = np.float32(np.log2(np.e))
LN2_HIGH, LN2_LOW = np.float32(0.693145751953125), np.float32(1.428606765330187e-06)


def polynomial_exp(z: jax.Array) -> jax.Array:
    """exp(z) for float32 z <= 0 as 2^n · p(r), r = z - n·ln 2 in [-ln2/2, ln2/2]; shape of z."""
    z = jnp.maximum(z, -87.0)  # below, 2^n underflows the exponent field
    n = jnp.round(z * LOG2E)
    r = z - n * LN2_HIGH - n * LN2_LOW
    p = np.float32(1 / 720)
    for coefficient in (1 / 120, 1 / 24, 1 / 6, 1 / 2, 1.0, 1.0):
        p = p * r + np.float32(coefficient)
    two_to_n = jax.lax.bitcast_convert_type((n.astype(jnp.int32) + 127) << 23, jnp.float32)
    return p * two_to_n


ROWS: dict[str, Callable[[jax.Array, jax.Array], jax.Array]] = {
    "kernel_row (XLA exp)": lambda f, x: kernel_row(f, x, C),
    "squared distances only": lambda f, x: -0.5 * C * squared_distances(f, x),
    "exp2 of a scaled argument": lambda f, x: jnp.exp2(
        np.float32(-0.5 * C) * LOG2E * squared_distances(f, x)
    ),
    "polynomial exp (jnp)": lambda f, x: polynomial_exp(-0.5 * C * squared_distances(f, x)),
}


def scanned(row: Callable[[jax.Array, jax.Array], jax.Array]) -> Callable:
    """A jitted scan that adds ``row(features, x)`` for every x: (features, xs) -> (N,)."""

    def run(features: jax.Array, xs: jax.Array) -> jax.Array:
        def body(total: jax.Array, x: jax.Array) -> tuple[jax.Array, None]:
            return total + row(features, x), None

        return jax.lax.scan(body, jnp.zeros(features.shape[1], features.dtype), xs)[0]

    return jax.jit(run)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--size", type=int, default=100_000)
    parser.add_argument("--dim", type=int, default=5)
    parser.add_argument("--rows", type=int, default=200)
    parser.add_argument("--rounds", type=int, default=7)
    args = parser.parse_args()
    keys = jax.random.split(jax.random.key(0))
    features = jax.random.uniform(keys[0], (args.dim, args.size), KERNEL_DTYPE, -1.0, 1.0)
    xs = jax.random.uniform(keys[1], (args.rows, args.dim), KERNEL_DTYPE, -1.0, 1.0)
    runs = {name: scanned(row) for name, row in ROWS.items()}
    for run in runs.values():
        jax.block_until_ready(run(features, xs))
    best = dict.fromkeys(runs, float("inf"))
    for _ in range(args.rounds):
        for name, run in runs.items():
            began = time.perf_counter()
            jax.block_until_ready(run(features, xs))
            best[name] = min(best[name], time.perf_counter() - began)
    print(f"jax {jax.__version__}; {args.rows} kernel rows of N = {args.size:,}, D = {args.dim}")
    today = best["kernel_row (XLA exp)"]
    for name, seconds in best.items():
        per_row = seconds / args.rows * 1e6
        print(f"  {name:<28}{per_row:>9.1f} µs/row  {seconds / today:>5.2f}x")
    z = jnp.linspace(-87.0, 0.0, 1_000_001, dtype=jnp.float32)
    exact = np.exp(np.asarray(z, np.float64))
    for name, exp in (("XLA exp", jnp.exp), ("polynomial exp", polynomial_exp)):
        got = np.asarray(jax.jit(exp)(z), np.float64)
        print(f"  {name}: largest relative error {np.max(np.abs(got - exact) / exact):.1e}")


if __name__ == "__main__":
    main()
