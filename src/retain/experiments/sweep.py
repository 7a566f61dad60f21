"""Sweeps that survive: (run, trial batch) jobs, each written atomically, resumed when rerun.

Layout of a reproduction directory::

    DIR/sweep.json                                what was asked (figures, scale, seed)
    DIR/runs/<run name>/trials-<i0>-<i1>/          one results directory per job

A job is done when its results directory reads back (checksums match) with the expected config;
an interrupted job leaves only a staging directory, which is ignored and redone. Rerunning the
same command therefore skips finished jobs and redoes only the unfinished one.
"""

from __future__ import annotations

import concurrent.futures
import contextlib
import ctypes
import dataclasses
import functools
import multiprocessing
import multiprocessing.managers
import os
import signal
import sys
import threading
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any, Literal

import numpy as np
from tqdm.auto import tqdm

from retain._resources import available_bytes
from retain.compile_cache import active_compile_cache, enable_compile_cache
from retain.engine.config import TrainConfig
from retain.engine.driver import (
    estimate_bytes,
    program_keys,
    relative_cost,
    require_fits_in_memory,
    run,
)
from retain.engine.profiles import PROFILES
from retain.engine.results import RunResult, estimate_result_bytes, read_result, write_result
from retain.experiments.figures import FIGURES, SCALE_SPECS, Run, all_runs, figures
from retain.persist import read_checked, remove_stale_staging, require_room, write_json

Backend = Literal["local", "ray"]
BACKENDS: tuple[str, ...] = Backend.__args__
SWEEP_FORMAT = "retain.sweep"
SWEEP_VERSION = 1
#: Disk space for a sweep's report beside its jobs: figures (PNG and PDF), report.md, the
#: references (the committed studies' are 0.2-0.3 MiB), with room to spare.
REPORT_BYTES = 8 * 2**20


@dataclasses.dataclass(frozen=True)
class Job:
    """Trials [first, last) of one run."""

    run: Run
    first: int
    last: int

    def path(self, out: Path) -> Path:
        """Where this job's results directory lives."""
        return out / "runs" / self.run.name / f"trials-{self.first:03d}-{self.last:03d}"


def plan(which: str, scale: str, seed: int = 0, profile: str = "paper-text") -> list[Job]:
    """Every job of the named figures at ``scale``: each run split into trial batches."""
    batch = SCALE_SPECS[scale].trial_batch
    jobs = []
    for r in all_runs(which, scale, seed, profile):
        for first in range(0, r.config.trials, batch):
            jobs.append(Job(r, first, min(first + batch, r.config.trials)))
    return jobs


def is_done(job: Job, out: Path) -> bool:
    """Whether the job's results exist, are intact and are for this job's config."""
    path = job.path(out)
    if not path.exists():
        return False
    try:
        result = read_result(path)
    except ValueError:
        return False  # damaged or incomplete: redo
    return result.config == job.run.config and result.first_trial == job.first


def read_sweep_file(out: str | os.PathLike) -> dict:
    """The record of what a reproduction directory holds: format, scale, seed, figures,
    profile ("paper-text" for records written before profiles existed).

    ValueError if there is none, or it is damaged or not retain's.
    """
    return read_checked(
        Path(out) / "sweep.json",
        SWEEP_FORMAT,
        SWEEP_VERSION,
        "reproduction",
        lambda held: (
            held.get("scale") in SCALE_SPECS
            and isinstance(held.get("seed"), int)
            and isinstance(held.get("figures"), list)
            and all(f in FIGURES for f in held["figures"])
            and held.setdefault("profile", "paper-text") in PROFILES
        ),
    )


def _check_sweep_file(out: Path, which: str, scale: str, seed: int, profile: str) -> list[str]:
    """Refuse to mix two different sweeps in one directory; returns the figures it will hold."""
    if not (out / "sweep.json").exists():
        return list(figures(which))
    held = read_sweep_file(out)
    if (held["scale"], held["seed"], held["profile"]) != (scale, seed, profile):
        raise ValueError(
            f"{out} holds a sweep with scale={held['scale']!r}, seed={held['seed']!r}, "
            f"profile={held['profile']!r}; use another --out for scale={scale!r}, "
            f"seed={seed!r}, profile={profile!r}"
        )
    return sorted(set(held["figures"]) | set(figures(which)))


def _write_sweep_file(
    out: Path, scale: str, seed: int, figures_held: list[str], profile: str
) -> None:
    """Record what this directory holds (atomically)."""
    out.mkdir(parents=True, exist_ok=True)
    record = {
        "format": SWEEP_FORMAT,
        "version": SWEEP_VERSION,
        "scale": scale,
        "seed": seed,
        "figures": figures_held,
        "profile": profile,
    }
    write_json(out / "sweep.json", record)


def _train_job(
    config, trials: tuple[int, int], cache: str | None = None, episodes_done=None
) -> RunResult:
    """One job's training, as run by a worker (no files: the driver writes the results);
    ``cache``: the driver's compile cache directory, which the worker shares if it can;
    ``episodes_done``: a queue that gets the trial-episodes trained after each block."""
    _share_compile_cache(cache)
    report = None if episodes_done is None else episodes_done.put
    return run(config, progress=False, trials=trials, report=report)


def _side_task(task: Callable[[], Any], cache: str | None = None) -> None:
    """A side task (e.g. a report's reference) as run by a worker, with the driver's compile
    cache."""
    _share_compile_cache(cache)
    task()


def _share_compile_cache(cache: str | None) -> None:
    """Use the driver's compile cache directory ``cache`` in this worker, if it can."""
    if cache is not None:
        # A directory this node cannot create (a Ray node elsewhere) only means compiling.
        with contextlib.suppress(ValueError):
            enable_compile_cache(cache)


def _execute_ray(todo: list[Job], out: Path, address: str | None, bar: tqdm) -> None:
    """Run jobs as Ray tasks (one CPU each), longest first; the driver writes each result as it
    arrives."""
    import ray  # optional dependency: only this backend needs it

    started_here = not ray.is_initialized()
    if started_here:
        ray.init(address=address, include_dashboard=False, log_to_driver=False)
    try:
        task = ray.remote(num_cpus=1)(_train_job)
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


def _affordable_workers(largest: dict[TrainConfig, int], workers: int) -> int:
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

    Pinned, each worker's XLA sizes its thread pool to its own cores: on 2 cores, four jobs took
    13.5 s on two pinned workers against 15.4 s on two that share both cores and 23.4 s one at
    a time (benchmarks/workers.py); XLA's threads gain little on these small networks."""
    cores = _affinity()
    if cores is None or len(cores) < workers:
        return [None] * workers
    per, extra = divmod(len(cores), workers)  # the first `extra` groups get one core more
    starts = [i * per + min(i, extra) for i in range(workers + 1)]
    return [tuple(cores[starts[i] : starts[i + 1]]) for i in range(workers)]


def _die_with_parent(parent: int) -> None:
    """Have Linux send this process SIGTERM when its parent dies, so that a driver killed
    outright (SIGKILL, a lost terminal) leaves no workers training; elsewhere a no-op."""
    if sys.platform.startswith("linux"):
        with contextlib.suppress(OSError, AttributeError):
            ctypes.CDLL(None, use_errno=True).prctl(1, signal.SIGTERM)  # 1: PR_SET_PDEATHSIG
    if os.getppid() != parent:  # the parent died before we asked
        os._exit(1)


def _pin_worker(cores: multiprocessing.Queue, parent: int) -> None:
    """Pool initializer: die with the driver, and pin this worker to the next free group of
    cores before JAX starts."""
    _die_with_parent(parent)
    group = cores.get()
    if group is not None:
        os.sched_setaffinity(0, group)


def longest_first(jobs: list[Job]) -> list[Job]:
    """``jobs`` ordered by estimated compute, largest first (ties keep their order), so that
    parallel workers finish together instead of one running the last long job alone."""
    return sorted(jobs, key=lambda job: -(job.last - job.first) * relative_cost(job.run.config))


#: Seconds a worker's core takes to compile each kind of program (Magman at smoke scale;
#: "side": a report's reference), and to train one trial for one unit of
#: :func:`relative_cost` (paper scale); how they were measured: docs/benchmarks.md.
#: Only the scheduler reads them, to guess how long a task will take and how long a started job
#: keeps a program in flight, during which another worker starting it would compile it again.
COMPILE_SECONDS = {
    "init": 2.2,
    "assemble": 0.2,
    "act": 1.2,
    "remember": 1.5,
    "update": 2.6,
    "evaluate": 0.6,
    "side": 3.1,
}
SECONDS_PER_COST = 3e-6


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
        for job in jobs:
            keys = program_keys(job.run.config)
            programs = {(k, v): COMPILE_SECONDS[k] for k, v in keys.items()}
            training = (job.last - job.first) * relative_cost(job.run.config) * SECONDS_PER_COST
            self._waiting.append((job, programs, training))
        for i, task in enumerate(side):
            self._waiting.append((task, {("side", i): COMPILE_SECONDS["side"]}, 0.0))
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


def _execute_pool(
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
        _episodes_bar(todo, context, bar.disable) as episodes_done,
        concurrent.futures.ProcessPoolExecutor(
            workers, mp_context=context, initializer=_pin_worker, initargs=(groups, os.getpid())
        ) as pool,
    ):
        pending: dict[concurrent.futures.Future, Job | Callable[[], Any]] = {}

        def start_next() -> None:
            task = queue.next(time.monotonic())
            if isinstance(task, Job):
                config, trials = task.run.config, (task.first, task.last)
                pending[pool.submit(_train_job, config, trials, cache, episodes_done)] = task
            elif task is not None:
                pending[pool.submit(_side_task, task, cache)] = task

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
def _episodes_bar(todo: list[Job], context, disable: bool) -> Iterator[Any]:
    """A second progress bar, of the trial-episodes the workers have trained, fed through the
    queue this yields (None, and no bar, when progress is off)."""
    if disable:
        yield None
        return
    total = sum((job.last - job.first) * job.run.config.episodes for job in todo)
    manager = multiprocessing.managers.SyncManager(ctx=context)
    manager.start(_die_with_parent, (os.getpid(),))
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


def execute_jobs(
    jobs: list[Job],
    out: Path,
    backend: Backend = "local",
    progress: bool = True,
    address: str | None = None,
    workers: int | Literal["auto"] = 1,
    record: Callable[[], None] | None = None,
    side: tuple[Callable[[], Any], ...] = (),
) -> dict[str, float]:
    """Run every job of ``jobs`` not already done in ``out``; see :func:`execute`.

    ``record`` (e.g. writing the directory's description) is called once every argument,
    memory and disk check has passed, before any work: a refused sweep writes nothing
    (:class:`~retain.persist.OutputError` where ``out`` is not writable or lacks room). ``side``:
    picklable tasks that the local worker pool runs after the jobs (the report's references,
    which then need no time of their own); elsewhere they are left to whoever needs them."""
    if backend not in BACKENDS:
        raise ValueError(f"unknown backend {backend!r}; available: {BACKENDS}")
    if address is not None and backend != "ray":
        raise ValueError("--address is for --backend ray")
    auto = workers == "auto"
    workers = 1 if auto and backend != "local" else resolve_workers(workers)
    if workers > 1 and backend != "local":
        raise ValueError("--workers is for --backend local (Ray schedules its own workers)")
    todo = [job for job in jobs if not is_done(job, out)]
    if backend == "local":  # the largest jobs running at once must fit (Ray: per worker)
        largest: dict[TrainConfig, int] = {}
        for job in todo:
            largest[job.run.config] = max(largest.get(job.run.config, 0), job.last - job.first)
        if auto:  # one per core, as many as there are jobs and as fit in memory together
            workers = _affordable_workers(largest, min(workers, max(len(todo), 1)))
        for config, trials in largest.items():
            require_fits_in_memory(config, trials * min(workers, len(todo)))
    need = sum(estimate_result_bytes(job.run.config, job.last - job.first) for job in todo)
    require_room(out, need + REPORT_BYTES, f"{len(todo)} job(s) and the report")
    if record is not None:
        record()
    for folder in {job.path(out).parent for job in jobs}:
        if folder.exists():
            remove_stale_staging(folder)
    began = time.perf_counter()
    bar = tqdm(
        total=len(jobs),
        initial=len(jobs) - len(todo),
        desc="jobs",
        unit="job",
        disable=not progress,
        position=0,
    )
    if backend == "ray" and todo:
        _execute_ray(todo, out, address, bar)
    elif workers > 1 and len(todo) > 1:
        _execute_pool(todo, out, workers, bar, side)
    else:
        for job in todo:
            bar.set_postfix_str(f"{job.run.name} trials {job.first}-{job.last - 1}")
            result = run(job.run.config, progress=progress, trials=(job.first, job.last))
            write_result(result, job.path(out))
            bar.update()
    bar.close()
    return {"done": len(jobs) - len(todo), "ran": len(todo), "seconds": time.perf_counter() - began}


def execute(
    which: str,
    scale: str,
    out: str | os.PathLike,
    seed: int = 0,
    backend: Backend = "local",
    progress: bool = True,
    address: str | None = None,
    workers: int | Literal["auto"] = 1,
    profile: str = "paper-text",
) -> dict[str, float]:
    """Run every unfinished job; returns {"done": already done, "ran": run now, "seconds": ...}.

    ``backend="ray"`` runs the jobs as Ray tasks on the cluster at ``address`` (a local Ray
    instance when None); ``workers=N`` runs N local jobs at once ("auto": one per core).
    Results are the same for every backend and worker count for the same seed.
    """
    out = Path(out)
    if profile not in PROFILES:
        raise ValueError(f"unknown profile {profile!r}; choose from {sorted(PROFILES)}")
    figures_held = _check_sweep_file(out, which, scale, seed, profile)
    jobs = plan(which, scale, seed, profile)
    record = lambda: _write_sweep_file(out, scale, seed, figures_held, profile)  # noqa: E731
    side = reference_tasks(jobs, out, seed)
    return execute_jobs(jobs, out, backend, progress, address, workers, record, side)


def reference_tasks(
    jobs: list[Job], out: str | os.PathLike, seed: int
) -> tuple[Callable[[], Any], ...]:
    """One task per near-optimal reference that the report of ``jobs`` will need and ``out``
    does not hold yet (:func:`retain.experiments.optimal.cached_reference`)."""
    from retain.experiments.optimal import cached_reference, reference_path

    tasks: dict[Path, Callable[[], Any]] = {}
    for config in {job.run.config: None for job in jobs}:  # each config once, in order
        path = reference_path(config, out, seed)
        if path not in tasks and not path.exists():
            tasks[path] = functools.partial(cached_reference, config, out, seed)
    return tuple(tasks.values())


def collect(r: Run, out: str | os.PathLike) -> RunResult:
    """All trials of run ``r`` from its jobs' results directories, merged in trial order."""
    out = Path(out)
    folder = out / "runs" / r.name
    parts = sorted(
        (read_result(path) for path in folder.glob("trials-*") if path.is_dir()),
        key=lambda result: result.first_trial,
    )
    parts = [p for p in parts if p.config == r.config]
    covered = sum(p.task.shape[0] for p in parts)
    if covered != r.config.trials:
        raise ValueError(
            f"{folder} holds {covered} of {r.config.trials} trials; rerun the same "
            "`retain reproduce` or `retain study` command to finish it"
        )
    merged = {
        name: np.concatenate([getattr(p, name) for p in parts], axis=0)
        for name in ("task", "generalization", "train_reward")
    }
    passive = {
        name: np.concatenate([p.passive[name] for p in parts], axis=0)
        for name in (parts[0].passive if parts else {})
    }
    saturation = (
        np.concatenate([p.saturation for p in parts], axis=0)
        if parts and all(p.saturation is not None for p in parts)
        else None
    )
    return RunResult(
        config=r.config,
        seconds=sum(p.seconds for p in parts),
        passive=passive,
        saturation=saturation,
        **merged,
    )
