"""KDE retention throughput: incremental eq. 7 versus a naive O(N²) evaluation, same run.

Prints inserts per second into a *full* KDE memory (the regime where retention works) at
N = 1e3, 1e4, 1e5 for:
  * the imperative facade, ReplayMemory.add, one experience per call;
  * one memory inside jit (lax.scan over a batch of inserts);
  * 30 memories inside jit + vmap (as the training engine runs its trials), both per memory
    and summed over the 30;
  (both compiled with ``core.WRITE_COMPILER_OPTIONS``, as the library compiles its writes, and
  again with XLA's default options, in the same run;)
  * a naive insert that re-evaluates eq. 7 from scratch (all N² kernel terms) each time,
    and the speed-up of the incremental one over it;
  * numerics version 2 (float32 kernel rows) against version 1 (float64 kernel rows, the same
    code with ``retention.KERNEL_DTYPE`` set back), one memory and ``memories`` vmapped, timed
    interleaved in this process, and the ratio;
  * the same for both kernel rows of an insert computed in one sweep over the features (a
    lever, not the library's code) against one sweep per row (the library's; the same bits,
    checked);
  * with ``--agreement``, how often the float32 rows choose another slot than float64 eq. 7
    on a drifting stream (:func:`retain.memory.precision.slot_agreement`).

    .venv/bin/python benchmarks/memory.py [--sizes 1000 10000 100000] [--memories 30]
        [--agreement]
"""

from __future__ import annotations

import argparse
import functools
import time

import jax
import jax.numpy as jnp
import numpy as np

from retain.memory import core, precision, retention
from retain.memory.replay import ReplayMemory
from retain.memory.retention import KDE

RETENTION = KDE(low=(-1.0,) * 5, high=(1.0,) * 5, C=10.0)
STATE_DIM, ACTION_DIM = 2, 3


def random_experiences(key: jax.Array, count: int) -> core.Experience:
    x = jax.random.uniform(key, (count, 5), jnp.float32, -1.0, 1.0)
    return core.as_experience(x[:, :2], x[:, 2:], jnp.zeros(count), x[:, :2], False)


def full_memory(capacity: int, key: jax.Array) -> core.MemoryState:
    """A full KDE memory of uniform points, densities computed exactly (float64)."""
    items = random_experiences(key, capacity)
    mem = core.init(RETENTION, capacity, STATE_DIM, ACTION_DIM)
    features = RETENTION.features(items.state, items.action).T.astype(mem.aux.features.dtype)
    mem = mem._replace(
        storage=items,
        size=jnp.asarray(capacity, jnp.int32),
        count=jnp.asarray(capacity, jnp.int32),
        td_error=jnp.full((capacity,), jnp.inf, jnp.float32),
        aux=mem.aux._replace(features=features),
    )
    return mem._replace(aux=mem.aux._replace(kernel_sums=exact_sums(mem)))


@jax.jit
def exact_sums(mem: core.MemoryState) -> jax.Array:
    return RETENTION.exact_kernel_sums(mem)


@functools.partial(jax.jit, donate_argnums=0)
def naive_insert(mem: core.MemoryState, item: core.Experience) -> core.MemoryState:
    """Eq. 7 evaluated from scratch over all N² pairs, then the write."""
    sums = RETENTION.exact_kernel_sums(mem)
    slot = jnp.argmax(sums).astype(jnp.int32)
    x = RETENTION.features(item.state, item.action)
    storage = jax.tree_util.tree_map(lambda b, v: b.at[slot].set(v), mem.storage, item)
    features = mem.aux.features.at[:, slot].set(x.astype(mem.aux.features.dtype))
    return mem._replace(storage=storage, aux=mem.aux._replace(features=features, kernel_sums=sums))


def timed(fn, *args, repeats: int = 1) -> float:
    """Best wall time of ``repeats`` calls after one warm-up call (compilation)."""
    jax.block_until_ready(fn(*args))
    best = float("inf")
    for _ in range(repeats):
        began = time.perf_counter()
        jax.block_until_ready(fn(*args))
        best = min(best, time.perf_counter() - began)
    return best


def bench_size(capacity: int, memories: int, seed: int = 0) -> dict[str, float]:
    key = jax.random.key(seed)
    k_fill, k_stream = jax.random.split(key)
    mem = full_memory(capacity, k_fill)
    inserts = int(np.clip(2e6 / capacity, 20, 2000))  # keep each measurement ~1-3 s
    stream = random_experiences(k_stream, inserts)
    # compiled as the library compiles its writes (the facade, the engine's remember stage)
    options = core.WRITE_COMPILER_OPTIONS
    add = jax.jit(functools.partial(core.add, RETENTION), compiler_options=options)

    results = {}
    # one memory in jit: lax.scan over `inserts` experiences (the memory is not donated, so
    # every call starts from the same full memory)
    results["jit, 1 memory"] = inserts / timed(add, mem, stream, k_stream, repeats=3)
    plain = jax.jit(functools.partial(core.add, RETENTION))
    results["  same, XLA's default options"] = inserts / timed(
        plain, mem, stream, k_stream, repeats=3
    )

    # `memories` memories, vmapped, each fed its own stream
    batched = jax.tree_util.tree_map(lambda x: jnp.broadcast_to(x, (memories, *x.shape)), mem)
    streams = jax.vmap(random_experiences, in_axes=(0, None))(
        jax.random.split(k_stream, memories), inserts
    )
    keys = jax.random.split(key, memories)
    vmapped = jax.jit(jax.vmap(functools.partial(core.add, RETENTION)), compiler_options=options)
    seconds = timed(vmapped, batched, streams, keys, repeats=2)
    results[f"jit+vmap, per memory (x{memories})"] = inserts / seconds
    results[f"jit+vmap, all {memories} memories"] = memories * inserts / seconds
    plain = jax.jit(jax.vmap(functools.partial(core.add, RETENTION)))
    seconds = timed(plain, batched, streams, keys, repeats=2)
    results["  same, all, XLA's default options"] = memories * inserts / seconds
    del batched, streams

    # the imperative facade, one add per call
    facade = ReplayMemory(capacity, STATE_DIM, ACTION_DIM, retention=RETENTION, seed=seed)
    facade.replace_state(jax.tree_util.tree_map(jnp.copy, mem))
    rows = [np.asarray(field) for field in stream]
    facade.add(*(field[0] for field in rows))  # compile
    began = time.perf_counter()
    for i in range(1, inserts):
        facade.add(*(field[i] for field in rows))
    results["facade ReplayMemory.add"] = (inserts - 1) / (time.perf_counter() - began)

    # naive eq. 7: a few inserts (each O(N² D))
    naive_count = 20 if capacity <= 1000 else (3 if capacity <= 10_000 else 1)
    state = jax.tree_util.tree_map(jnp.copy, mem)
    one = jax.tree_util.tree_map(lambda x: x[0], stream)
    state = jax.block_until_ready(naive_insert(state, one))  # compile
    began = time.perf_counter()
    for i in range(naive_count):
        state = naive_insert(state, jax.tree_util.tree_map(lambda x, i=i: x[i], stream))
    jax.block_until_ready(state)
    results["naive eq. 7 (jit)"] = naive_count / (time.perf_counter() - began)
    return results


def one_sweep_kernel_sums(
    features: jax.Array, x_new: jax.Array, slot: jax.Array, size: jax.Array, sums: jax.Array, C
) -> jax.Array:
    """``retention.incremental_kernel_sums`` with both kernel rows (the overwritten vector's and
    the new one's) computed in one sweep over the features, as a (2, N) array, instead of one
    sweep per row. The same bits (checked when timed); a lever measured and not kept
    (docs/performance.md)."""
    slots = jnp.arange(features.shape[1])
    valid, overwrites = slots < size, slot < size
    points = jnp.stack([features[:, slot], x_new])  # (2, D)
    squared = jnp.zeros((2, features.shape[1]), features.dtype)
    for d in range(features.shape[0]):
        squared = squared + (features[d][None, :] - points[:, d][:, None]) ** 2
    rows = jnp.exp(-0.5 * C * squared).astype(sums.dtype)
    k_old = jnp.where(valid & overwrites, rows[0], 0.0)
    k_new = jnp.where(valid | (slots == slot), jnp.where(slots == slot, 1.0, rows[1]), 0.0)
    return (sums - k_old + k_new).at[slot].set(jnp.sum(k_new), mode="promise_in_bounds")


#: Variants timed side by side: the retention module's attributes set while each is built and
#: traced. Numerics version 1 is version 2's code with float64 kernel rows.
VERSIONS = {"v2": {"KERNEL_DTYPE": jnp.float32}, "v1": {"KERNEL_DTYPE": jnp.float64}}
SWEEPS = {
    "one sweep": {"incremental_kernel_sums": one_sweep_kernel_sums},
    "two sweeps (today)": {},
}


def side_by_side(
    capacity: int, memories: int, variants: dict[str, dict], same_bits: bool, rounds: int = 5
) -> dict[str, float]:
    """Inserts/s of each of ``variants`` (see :data:`VERSIONS`), one memory and ``memories``
    vmapped, best of ``rounds`` interleaved calls each. With ``same_bits``, first checks that
    every variant's memories equal the first variant's, bit for bit."""
    key = jax.random.key(1)
    inserts = int(np.clip(2e6 / capacity, 20, 2000))
    stream = random_experiences(key, inserts)
    streams = jax.vmap(random_experiences, in_axes=(0, None))(
        jax.random.split(key, memories), inserts
    )
    keys = jax.random.split(key, memories)
    options = core.WRITE_COMPILER_OPTIONS
    calls = {}
    for label, values in variants.items():
        kept = {name: getattr(retention, name) for name in values}
        for name, value in values.items():  # read when the memory is built and traced
            setattr(retention, name, value)
        try:
            mem = full_memory(capacity, key)
            batched = jax.tree_util.tree_map(
                lambda x: jnp.broadcast_to(x, (memories, *x.shape)), mem
            )
            one = jax.jit(functools.partial(core.add, RETENTION), compiler_options=options)
            many = jax.jit(
                jax.vmap(functools.partial(core.add, RETENTION)), compiler_options=options
            )
            calls[f"{label}, 1 memory"] = (
                one.lower(mem, stream, key).compile(),
                (mem, stream, key),
                inserts,
            )
            calls[f"{label}, {memories} memories"] = (
                many.lower(batched, streams, keys).compile(),
                (batched, streams, keys),
                memories * inserts,
            )
        finally:
            for name, value in kept.items():
                setattr(retention, name, value)
    outputs = {name: jax.tree_util.tree_leaves(fn(*args)) for name, (fn, args, _) in calls.items()}
    if same_bits:  # each variant's memories against the first variant's
        first = next(iter(variants))
        for name, leaves in outputs.items():
            reference = outputs[first + name[name.index(", ") :]]
            if not all(bool((a == b).all()) for a, b in zip(leaves, reference, strict=True)):
                raise AssertionError(f"{name} gave other bits than {first}")
    best = dict.fromkeys(calls, float("inf"))
    for _ in range(rounds):
        for name, (fn, args, _) in calls.items():
            began = time.perf_counter()
            jax.block_until_ready(fn(*args))
            best[name] = min(best[name], time.perf_counter() - began)
    return {name: count / best[name] for name, (_, _, count) in calls.items()}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sizes", type=int, nargs="+", default=[1_000, 10_000, 100_000])
    parser.add_argument("--memories", type=int, default=30)
    parser.add_argument("--agreement", action="store_true", help="also measure slot agreement")
    args = parser.parse_args()
    print(f"jax {jax.__version__} on {jax.devices()[0].platform}, float64 densities (x64 mode)")
    with jax.enable_x64(True):
        for capacity in args.sizes:
            began = time.perf_counter()
            results = bench_size(capacity, args.memories)
            print(f"\nN = {capacity:,}  (measured in {time.perf_counter() - began:.0f} s)")
            for name, rate in results.items():
                print(f"  {name:<36}{rate:>14,.1f} inserts/s")
            naive = results["naive eq. 7 (jit)"]
            for name in (
                "jit, 1 memory",
                f"jit+vmap, all {args.memories} memories",
                "facade ReplayMemory.add",
            ):
                print(f"  speed-up of {name} over naive: {results[name] / naive:,.0f}x")
            for title, variants, same_bits in (
                ("numerics v2 (float32 kernel rows) vs v1 (float64)", VERSIONS, False),
                ("both kernel rows in one sweep vs two (the same bits, checked)", SWEEPS, True),
            ):
                side = side_by_side(capacity, args.memories, variants, same_bits)
                print(f"  {title}, interleaved:")
                for name, rate in side.items():
                    print(f"    {name:<34}{rate:>14,.1f} inserts/s")
                new, old = variants
                for what in ("1 memory", f"{args.memories} memories"):
                    ratio = side[f"{new}, {what}"] / side[f"{old}, {what}"]
                    print(f"    {new} / {old}, {what}: {ratio:.2f}x")
        if args.agreement:
            print("\nslot agreement, float32 kernel rows vs float64 eq. 7 (drifting stream):")
            for capacity, count in ((2_000, 200_000), (100_000, 105_000)):
                stream = precision.drifting_stream(jax.random.key(0), count)
                began = time.perf_counter()
                found = precision.slot_agreement(stream, capacity)
                print(
                    f"  N = {capacity:,}, {found.inserts:,} inserts: {found.disagreements} "
                    f"differ (rate {found.rate:.1e}), largest relative density gap "
                    f"{found.max_relative_gap:.1e}, largest relative sum error "
                    f"{found.max_sum_error:.1e} ({time.perf_counter() - began:.0f} s)"
                )


if __name__ == "__main__":
    main()
