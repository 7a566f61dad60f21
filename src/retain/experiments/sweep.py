"""Sweeps that survive: (run, trial batch) jobs, each written atomically, resumed when rerun.

:func:`execute` runs a reproduction's jobs (:mod:`retain.experiments.jobs`: what runs and what
is done) on a backend (:mod:`retain.experiments.workers`: local pinned processes or Ray),
after checking that they fit in memory and on disk; :func:`execute_jobs` does the same for any
list of jobs (studies, selection tables, verification).
"""

from __future__ import annotations

import os
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any, Literal

from tqdm.auto import tqdm

from retain.engine.config import TrainConfig
from retain.engine.driver import require_fits_in_memory, run
from retain.engine.profiles import PROFILES
from retain.engine.results import estimate_result_bytes, write_result
from retain.experiments.jobs import (
    Job,
    check_sweep_file,
    collect,
    is_done,
    plan,
    read_sweep_file,
    reference_tasks,
    write_sweep_file,
)
from retain.experiments.workers import (
    affordable_workers,
    execute_pool,
    execute_ray,
    resolve_workers,
)
from retain.persist import remove_stale_staging, require_room

__all__ = [
    "BACKENDS",
    "REPORT_BYTES",
    "Backend",
    "Job",
    "collect",
    "execute",
    "execute_jobs",
    "is_done",
    "plan",
    "read_sweep_file",
    "reference_tasks",
]

Backend = Literal["local", "ray"]
BACKENDS: tuple[str, ...] = Backend.__args__


#: Disk space for a sweep's report beside its jobs: figures (PNG and PDF), report.md, the
#: references (the committed studies' are 0.2-0.3 MiB), with room to spare.
REPORT_BYTES = 8 * 2**20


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
            workers = affordable_workers(largest, min(workers, max(len(todo), 1)))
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
        execute_ray(todo, out, address, bar)
    elif workers > 1 and len(todo) > 1:
        execute_pool(todo, out, workers, bar, side)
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
    figures_held = check_sweep_file(out, which, scale, seed, profile)
    jobs = plan(which, scale, seed, profile)
    record = lambda: write_sweep_file(out, scale, seed, figures_held, profile)  # noqa: E731
    side = reference_tasks(jobs, out, seed)
    return execute_jobs(jobs, out, backend, progress, address, workers, record, side)
