"""Kill a sweep command outright at seeded moments, several times, then let it finish: the
helper the resume tests of ``retain reproduce`` and ``retain benchmark`` share."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

KILLS = 3


def finished_jobs(out: Path) -> int:
    """Jobs whose results are written (a job writes its manifest last)."""
    return len(list(out.glob("runs/**/trials-*/manifest.json")))


def kill_repeatedly(
    args: list[str], out: Path, jobs: int, finished: Callable[[Path], int] = finished_jobs
) -> tuple[int, list[int]]:
    """Run ``retain ARGS`` and SIGKILL it up to :data:`KILLS` times, each a seeded 0-0.8 s
    after that run's first finished job (so every run makes progress and the kills land
    mid-sweep, in a job or between jobs, however fast this machine compiles). Returns (kills
    that landed, jobs finished before each). Asserts that at least two landed and that the
    first one landed before all ``jobs`` were done."""
    command = [sys.executable, "-m", "retain.cli", *args]
    rng = np.random.default_rng(7)
    finished_before_each_kill, kills = [], 0
    for _ in range(KILLS):
        before = finished(out)
        delay, kill_at = float(rng.uniform(0.0, 0.8)), None
        process = subprocess.Popen(command, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        while process.poll() is None:
            now = time.monotonic()
            if kill_at is None and finished(out) > before:
                kill_at = now + delay
            if kill_at is not None and now >= kill_at:
                os.kill(process.pid, signal.SIGKILL)
                kills += 1
                break
            time.sleep(0.01)
        process.wait()
        finished_before_each_kill.append(finished(out))
        if process.returncode == 0:
            break  # the sweep completed between kills
    assert kills >= 2, f"only {kills} kills landed: {finished_before_each_kill}"
    assert finished_before_each_kill[0] < jobs, "the first kill should land mid-sweep"
    return kills, finished_before_each_kill
