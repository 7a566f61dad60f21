"""Using both cores: the same paper-scale jobs (10 trials each, shortened) run one at a time,
as two local workers sharing every core, and as two workers pinned one per core (what
``--workers 2`` does), all in this process's sweep machinery with a warm compile cache.

Prints each layout's wall time and its speed-up over one job at a time. Results are identical
in all three (the tests check that worker count never changes results).

    .venv/bin/python benchmarks/workers.py [--episodes 100] [--jobs 4]
"""

from __future__ import annotations

import argparse
import dataclasses
import tempfile
import time
from pathlib import Path
from unittest import mock

from tqdm.auto import tqdm

from retain.compile_cache import enable_compile_cache
from retain.experiments import sweep
from retain.experiments import workers as pool
from retain.experiments.figures import all_runs


def jobs_of(episodes: int, count: int) -> list[sweep.Job]:
    """``count`` FIFO jobs of 10 trials x ``episodes`` paper-scale episodes."""
    fifo = next(r for r in all_runs("all", "paper") if r.name == "fifo")
    run = dataclasses.replace(
        fifo, config=dataclasses.replace(fifo.config, episodes=episodes, trials=10 * count)
    )
    return [sweep.Job(run, 10 * i, 10 * i + 10) for i in range(count)]


def wall(jobs: list[sweep.Job], workers: int, pinned: bool = True) -> float:
    """Seconds to run ``jobs`` into a fresh directory with ``workers`` workers."""
    with tempfile.TemporaryDirectory() as out:
        began = time.perf_counter()
        bar = tqdm(total=len(jobs), disable=True)
        if workers == 1:
            sweep.execute_jobs(jobs, Path(out), progress=False)
        elif pinned:
            pool.execute_pool(jobs, Path(out), workers, bar)
        else:
            unpinned = lambda n: [None] * n  # noqa: E731
            with mock.patch.object(pool, "worker_cores", unpinned):
                pool.execute_pool(jobs, Path(out), workers, bar)
        return time.perf_counter() - began


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--episodes", type=int, default=100, help="episodes per job")
    parser.add_argument("--jobs", type=int, default=4, help="jobs of 10 trials each")
    args = parser.parse_args()
    enable_compile_cache()
    jobs = jobs_of(args.episodes, args.jobs)
    wall(jobs[:1], 1)  # fill the compile cache, so that no layout pays for compiling
    print(f"{args.jobs} FIFO jobs of 10 trials x {args.episodes} episodes (paper settings)")
    one = wall(jobs, 1)
    print(f"  one at a time, one process:        {one:6.1f} s")
    for label, pinned in (
        ("two workers sharing every core:", False),
        ("two workers pinned, one per core:", True),
    ):
        seconds = wall(jobs, 2, pinned)
        print(f"  {label:<35}{seconds:6.1f} s   {one / seconds:.2f}x")


if __name__ == "__main__":
    main()
