"""Who runs a sweep's jobs: worker processes pinned to their own cores, or Ray tasks.

The local pool hands jobs out one at a time as workers come free, ordered so that two workers
do not compile one program at once (:class:`CompileAwareQueue`); each worker dies with its
driver. Results come back to the driver, which writes them
(:func:`retain.experiments.sweep.execute_jobs`).
"""

from __future__ import annotations

import concurrent.futures
import contextlib
import ctypes
import multiprocessing
import multiprocessing.managers
import os
import signal
import sys
import threading
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

from tqdm.auto import tqdm

from retain._resources import available_bytes
from retain.compile_cache import active_compile_cache, enable_compile_cache
from retain.engine.config import TrainConfig
from retain.engine.driver import estimate_bytes, program_keys, relative_cost, run
from retain.engine.results import RunResult, write_result
from retain.experiments.cost import cost_model
from retain.experiments.jobs import Job, longest_first

__all__ = [
    "CompileAwareQueue",
    "affordable_workers",
    "die_with_parent",
    "episodes_bar",
    "execute_pool",
    "execute_ray",
    "pin_worker",
    "resolve_workers",
    "share_compile_cache",
    "side_task",
    "train_job",
    "usable_cores",
    "worker_cores",
]


def train_job(
    config, trials: tuple[int, int], cache: str | None = None, episodes_done=None
) -> RunResult:
    """One job's training, as run by a worker (no files: the driver writes the results);
    ``cache``: the driver's compile cache directory, which the worker shares if it can;
    ``episodes_done``: a queue that gets the trial-episodes trained after each block."""
    share_compile_cache(cache)
    report = None if episodes_done is None else episodes_done.put
    return run(config, progress=False, trials=trials, report=report)


def side_task(task: Callable[[], Any], cache: str | None = None) -> None:
    """A side task (e.g. a report's reference) as run by a worker, with the driver's compile
    cache."""
    share_compile_cache(cache)
    task()


def share_compile_cache(cache: str | None) -> None:
    """Use the driver's compile cache directory ``cache`` in this worker, if it can."""
    if cache is not None:
        # A directory this node cannot create (a Ray node elsewhere) only means compiling.
        with contextlib.suppress(ValueError):
            enable_compile_cache(cache)


def execute_ray(todo: list[Job], out: Path, address: str | None, bar: tqdm) -> None:
    """Run jobs as Ray tasks (one CPU each), longest first; the driver writes each result as it
    arrives."""
    import ray  # optional dependency: only this backend needs it

    started_here = not ray.is_initialized()
    if started_here:
        ray.init(address=address, include_dashboard=False, log_to_driver=False)
    try:
        task = ray.remote(num_cpus=1)(train_job)
        cache = active_compile_cache()
        pending = {
            task.remote(job.run.config, (job.first, job.last), cache): job
            for job in longest_first(todo)
        }
        while pending:
            ready, _ = ray.wait(list(pending), num_returns=1)
            job = pending.pop(ready[0])
            write_result(ray.get(ready[0]), job.path(out))
            bar.set_postfix_str(f"{job.run.name} trials {job.first}-{job.last - 1} done")
            bar.update()
    finally:
        if started_here:
            ray.shutdown()


def _affinity() -> list[int] | None:
    """The cores this process may run on, sorted; None where the platform cannot tell (nor
    pin)."""
    return sorted(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else None


def usable_cores() -> int:
    """The number of CPU cores this process may run on (its affinity where the platform has
    one, else the machine's count)."""
    cores = _affinity()
    return len(cores) if cores is not None else os.cpu_count() or 1


def resolve_workers(workers: int | str) -> int:
    """``workers`` as a count: an int >= 1 as given, "auto" = :func:`usable_cores`.
    ValueError naming the value otherwise."""
    if workers == "auto":
        return usable_cores()
    if isinstance(workers, bool) or not isinstance(workers, int) or workers < 1:
        raise ValueError(f"workers must be an int >= 1 or 'auto', got {workers!r}")
    return workers


def affordable_workers(largest: dict[TrainConfig, int], workers: int) -> int:
    """The most workers, up to ``workers``, whose largest jobs fit in memory at once;
    ``largest``: each config's largest job, in trials."""
    need = max((estimate_bytes(config, trials) for config, trials in largest.items()), default=0)
    available = available_bytes()
    if available is None or need == 0:
        return workers
    return max(1, min(workers, available // need))


def worker_cores(workers: int) -> list[tuple[int, ...] | None]:
    """The CPU cores each of ``workers`` local processes is pinned to: this process's cores
    split into ``workers`` disjoint, contiguous groups whose sizes differ by at most one; None
    for each (no pinning) where the platform cannot pin or there are fewer cores than workers.

    Pinned, each worker's XLA sizes its thread pool to its own cores; XLA's threads gain little
    on these small networks, so pinned workers finish sooner than workers sharing every core
    (benchmarks/workers.py; docs/performance.md has the times)."""
    cores = _affinity()
    if cores is None or len(cores) < workers:
        return [None] * workers
    per, extra = divmod(len(cores), workers)  # the first `extra` groups get one core more
    starts = [i * per + min(i, extra) for i in range(workers + 1)]
    return [tuple(cores[starts[i] : starts[i + 1]]) for i in range(workers)]


def die_with_parent(parent: int) -> None:
    """Have Linux send this process SIGTERM when its parent dies, so that a driver killed
    outright (SIGKILL, a lost terminal) leaves no workers training; elsewhere a no-op."""
    if sys.platform.startswith("linux"):
        with contextlib.suppress(OSError, AttributeError):
            ctypes.CDLL(None, use_errno=True).prctl(1, signal.SIGTERM)  # 1: PR_SET_PDEATHSIG
    if os.getppid() != parent:  # the parent died before we asked
        os._exit(1)


def pin_worker(cores: multiprocessing.Queue, parent: int) -> None:
    """Pool initializer: die with the driver, and pin this worker to the next free group of
    cores before JAX starts."""
    die_with_parent(parent)
    group = cores.get()
    if group is not None:
        os.sched_setaffinity(0, group)


class CompileAwareQueue:
    """Hands out the jobs and side tasks one at a time, as workers come free: first those that
    compile no program another worker is compiling now, then the longest (estimated: training
    plus the programs not compiled yet), then in the given order. So the second worker does
    not start by compiling the networks' init a second time, and at smoke scale (where compiling
    is the work) the references run beside the jobs instead of after them. The result of every
    task is the same whatever the order; only the time spent waiting and compiling changes.

    Args:
        jobs: the jobs, e.g. in :func:`longest_first` order.
        side: tasks with no programs in common with any job or each other.
    """

    def __init__(self, jobs: list[Job], side: tuple[Callable[[], Any], ...] = ()) -> None:
        # (task, {program: compile seconds}, training seconds)
        self._waiting: list[tuple[Job | Callable[[], Any], dict[Any, float], float]] = []
        model = cost_model()  # the scheduler's figures: how long each program takes to compile
        compiling, per_cost = model.stage_compile_seconds, model.seconds_per_cost
        for job in jobs:
            keys = program_keys(job.run.config)
            programs = {(k, v): compiling[k] for k, v in keys.items()}
            training = (job.last - job.first) * relative_cost(job.run.config) * per_cost
            self._waiting.append((job, programs, training))
        for i, task in enumerate(side):
            self._waiting.append((task, {("side", i): compiling["side"]}, 0.0))
        self._ready_at: dict[Any, float] = {}  # program -> when it is (expected to be) compiled
        self._started: dict[int, dict[Any, float]] = {}  # id(task) -> its programs

    def __len__(self) -> int:
        return len(self._waiting)

    def next(self, now: float) -> Job | Callable[[], Any] | None:
        """The task to start at time ``now`` (None when none is left)."""
        if not self._waiting:
            return None

        def rank(i: int) -> tuple[float, float, int]:
            _, programs, training = self._waiting[i]
            clash = sum(c for p, c in programs.items() if self._ready_at.get(p, now) > now)
            new = sum(c for p, c in programs.items() if p not in self._ready_at)
            return clash, -(training + new), i

        task, programs, _ = self._waiting.pop(min(range(len(self._waiting)), key=rank))
        self._started[id(task)] = programs
        for program, seconds in programs.items():  # compiled one after another, in order
            if program not in self._ready_at:
                now += seconds
                self._ready_at[program] = now
        return task

    def finished(self, task: Job | Callable[[], Any], now: float) -> None:
        """``task``, handed out by :meth:`next`, is done at time ``now``: whatever it
        compiled is compiled."""
        for program in self._started.pop(id(task)):
            self._ready_at[program] = min(self._ready_at[program], now)


def execute_pool(
    todo: list[Job], out: Path, workers: int, bar: tqdm, side: tuple[Callable[[], Any], ...] = ()
) -> None:
    """Run jobs in ``workers`` local processes, each pinned to its own cores (see
    :func:`worker_cores`), longest first, handed out one per free worker by a
    :class:`CompileAwareQueue`; the driver writes each result as it arrives. The ``side`` tasks
    go after the jobs, so that they fill the cores the last jobs leave idle, or earlier where
    a job would compile a program another worker is compiling."""
    context = multiprocessing.get_context("spawn")  # fork after JAX started threads is unsafe
    cache = active_compile_cache()
    groups = context.Queue()
    for group in worker_cores(workers):
        groups.put(group)
    queue = CompileAwareQueue(longest_first(todo), side)
    with (
        episodes_bar(todo, context, bar.disable) as episodes_done,
        concurrent.futures.ProcessPoolExecutor(
            workers, mp_context=context, initializer=pin_worker, initargs=(groups, os.getpid())
        ) as pool,
    ):
        pending: dict[concurrent.futures.Future, Job | Callable[[], Any]] = {}

        def start_next() -> None:
            task = queue.next(time.monotonic())
            if isinstance(task, Job):
                config, trials = task.run.config, (task.first, task.last)
                pending[pool.submit(train_job, config, trials, cache, episodes_done)] = task
            elif task is not None:
                pending[pool.submit(side_task, task, cache)] = task

        for _ in range(workers):
            start_next()
        try:
            while pending:
                done, _ = concurrent.futures.wait(
                    pending, return_when=concurrent.futures.FIRST_COMPLETED
                )
                for future in done:
                    task = pending.pop(future)
                    result = future.result()  # a side task wrote what it made
                    queue.finished(task, time.monotonic())
                    start_next()
                    if isinstance(task, Job):
                        write_result(result, task.path(out))
                        bar.set_postfix_str(f"{task.run.name} trials {task.first}-{task.last - 1}")
                        bar.update()
        except BaseException:
            for future in pending:
                future.cancel()
            raise


@contextlib.contextmanager
def episodes_bar(todo: list[Job], context, disable: bool) -> Iterator[Any]:
    """A second progress bar, of the trial-episodes the workers have trained, fed through the
    queue this yields (None, and no bar, when progress is off)."""
    if disable:
        yield None
        return
    total = sum((job.last - job.first) * job.run.config.episodes for job in todo)
    manager = multiprocessing.managers.SyncManager(ctx=context)
    manager.start(die_with_parent, (os.getpid(),))
    with (
        manager,
        tqdm(total=total, desc="trial-episodes", unit="ep", unit_scale=True, position=1) as bar,
    ):
        queue = manager.Queue()

        def drain() -> None:
            with contextlib.suppress(EOFError, OSError):  # the manager gone (e.g. Ctrl-C)
                while (done := queue.get()) is not None:
                    bar.update(done)

        reader = threading.Thread(target=drain, daemon=True)
        reader.start()
        try:
            yield queue
        finally:
            with contextlib.suppress(EOFError, OSError):
                queue.put(None)
            reader.join(timeout=10)
