"""How long `retain study open-choices --scale smoke` takes: cold (empty compile cache) and warm.

The 42 configurations of the study (14 variants x 3 methods) at smoke scale train for well under
a second each: the command's time is compiling and tracing. Runs it in fresh processes, each
into a new output directory, first with an empty compile cache, then with the one the first run
filled, and prints both wall times and the number of XLA compilations of each:

    .venv/bin/python benchmarks/study_smoke.py [--workers 2]
"""

from __future__ import annotations

import argparse
import os
import re
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from retain.compile_cache import ENV

COMPILED = re.compile(r"Finished XLA compilation of .* in ([0-9.]+) sec")


def timed_study(out: Path, cache: Path, workers: str) -> tuple[float, int]:
    """(wall seconds, XLA compilations) of one study run into ``out`` with cache ``cache``."""
    command = [sys.executable, "-m", "retain", "study", "open-choices", "--scale", "smoke"]
    command += ["--workers", workers, "--out", str(out), "--no-progress"]
    env = {**os.environ, ENV: str(cache), "JAX_LOG_COMPILES": "1"}
    began = time.perf_counter()
    done = subprocess.run(command, env=env, check=True, capture_output=True, text=True)
    seconds = time.perf_counter() - began
    times = [float(t) for t in COMPILED.findall(done.stderr)]
    return seconds, sum(t >= 0.1 for t in times)  # a cache hit takes a few ms


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--workers", default="2", help="worker processes (or auto)")
    options = parser.parse_args()
    with tempfile.TemporaryDirectory() as scratch:
        root = Path(scratch)
        cold = timed_study(root / "cold", root / "cache", options.workers)
        warm = timed_study(root / "warm", root / "cache", options.workers)
    print(f"retain study open-choices --scale smoke --workers {options.workers} (42 configs)")
    print(f"  empty compile cache: {cold[0]:6.1f} s wall, {cold[1]} programs compiled (>= 0.1 s)")
    print(f"  full compile cache:  {warm[0]:6.1f} s wall, {warm[1]} programs compiled (>= 0.1 s)")


if __name__ == "__main__":
    main()
