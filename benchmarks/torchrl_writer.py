"""Writes per second of ``RetentionWriter`` beside TorchRL's ``RoundRobinWriter``, back to back
in one process: a ``TensorDictReplayBuffer`` over ``LazyTensorStorage(--capacity)``, filled
first, then ``--rounds`` calls of ``extend`` with ``--batch`` items each (a 3-number
observation, a 1-number action, a reward).

    .venv/bin/python benchmarks/torchrl_writer.py [--capacity 10000] [--batch 1 256]
"""

from __future__ import annotations

import argparse
import time

import torch
from tensordict import TensorDict
from torchrl.data import LazyTensorStorage, RoundRobinWriter, TensorDictReplayBuffer

from retain.integrations.torchrl import RetentionWriter
from retain.memory.retention import FIFO, KDE, Reservoir

WRITERS = {
    "RoundRobinWriter (TorchRL)": RoundRobinWriter,
    "RetentionWriter(FIFO)": lambda: RetentionWriter(FIFO()),
    "RetentionWriter(Reservoir)": lambda: RetentionWriter(Reservoir()),
    "RetentionWriter(KDE)": lambda: RetentionWriter(KDE(low=(-1.0,) * 4, high=(1.0,) * 4)),
}


def items(n: int, generator: torch.Generator) -> TensorDict:
    return TensorDict(
        {
            "observation": torch.rand(n, 3, generator=generator) * 2 - 1,
            "action": torch.rand(n, 1, generator=generator) * 2 - 1,
            "next": TensorDict({"reward": torch.randn(n, 1, generator=generator)}, [n]),
        },
        [n],
    )


def writes_per_second(make_writer, capacity: int, batch: int, rounds: int) -> float:
    generator = torch.Generator().manual_seed(0)
    rb = TensorDictReplayBuffer(storage=LazyTensorStorage(capacity), writer=make_writer())
    rb.extend(items(capacity, generator))  # full: retention decides from here on
    batches = [items(batch, generator) for _ in range(rounds + 2)]
    rb.extend(batches[0])
    rb.extend(batches[1])  # compiled, warm
    start = time.perf_counter()
    for data in batches[2:]:
        rb.extend(data)
    return batch * rounds / (time.perf_counter() - start)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--capacity", type=int, default=10_000, help="storage size")
    parser.add_argument("--batch", type=int, nargs="+", default=[1, 256], help="items per extend")
    parser.add_argument("--rounds", type=int, default=200, help="extend calls timed")
    args = parser.parse_args()
    for batch in args.batch:
        print(f"capacity {args.capacity}, {batch} item(s) per extend:")
        baseline = None
        for name, make in WRITERS.items():
            rate = writes_per_second(make, args.capacity, batch, args.rounds)
            baseline = rate if baseline is None else baseline
            print(f"  {name:28s} {rate:12,.0f} writes/s {rate / baseline:7.3f}x RoundRobinWriter")


if __name__ == "__main__":
    main()
