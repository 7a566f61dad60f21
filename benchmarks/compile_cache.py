"""The persistent compile cache: one short command, without it, with an empty one, with a full one.

Runs ``retain reproduce selection --scale smoke --tasks magman --samplings uniform per`` (14
configurations, compile-bound) three times in fresh processes, each into a new output
directory, and prints the wall times and the ratios to the run without a cache:

    .venv/bin/python benchmarks/compile_cache.py [--tasks magman] [--samplings uniform per]
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from retain.compile_cache import ENV


def timed_command(args: list[str], cache: str) -> float:
    """Wall seconds of ``python -m retain ARGS`` with RETAIN_COMPILE_CACHE=cache."""
    began = time.perf_counter()
    subprocess.run(
        [sys.executable, "-m", "retain", *args],
        env={**os.environ, ENV: cache},
        check=True,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    return time.perf_counter() - began


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--tasks", nargs="+", default=["magman"])
    parser.add_argument("--samplings", nargs="+", default=["uniform", "per"])
    options = parser.parse_args()
    with tempfile.TemporaryDirectory() as scratch:
        root = Path(scratch)
        cache = root / "cache"
        seconds = {}
        for label, setting in (("no cache", "off"), ("empty cache", cache), ("full cache", cache)):
            out = root / label.replace(" ", "-")
            args = ["reproduce", "selection", "--scale", "smoke", "--out", str(out)]
            args += ["--no-progress", "--tasks", *options.tasks]
            args += ["--samplings", *options.samplings]
            seconds[label] = timed_command(args, str(setting))
            print(f"{label:<12} {seconds[label]:7.1f} s", flush=True)
        entries = sum(1 for p in cache.iterdir() if p.name.endswith("-cache"))
        print(f"cache: {entries} programs")
        for label in ("empty cache", "full cache"):
            print(f"{label} / no cache: {seconds[label] / seconds['no cache']:.2f}")


if __name__ == "__main__":
    main()
