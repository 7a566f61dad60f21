"""Shared test helpers: the smallest complete training config and its one run, memory snapshots
(for "a rejected call changes nothing"), and a count of the fuzz cases each bad-input test tried,
printed at the end."""

from __future__ import annotations

import gc
import os
from collections import Counter
from pathlib import Path

# Every test process, and the CLI subprocesses and sweep workers the tests start, share one
# persistent compile cache in the checkout, turned on before anything compiles: most of the
# suite's time is XLA compiling, and many tests compile the same programs.
os.environ.setdefault("RETAIN_COMPILE_CACHE", str(Path(__file__).parents[1] / ".cache" / "jax"))
if os.environ.get("PYTEST_XDIST_WORKER"):
    # Test processes run side by side, one per core: torch's OpenMP threads, two per process
    # by default, spin-wait for a busy core (the 5000-step TD3 test took 415 s instead of 33 s).
    os.environ.setdefault("OMP_NUM_THREADS", "1")

import numpy as np
import pytest

from retain.compile_cache import enable_compile_cache

enable_compile_cache()

from retain.engine.config import TrainConfig  # noqa: E402
from retain.memory.replay import ReplayMemory  # noqa: E402

FUZZ_CASES: Counter[str] = Counter()

#: What compiling cost this test process, summed from JAX's monitoring events: the programs
#: compiled by XLA and those read from the persistent cache, and the seconds of each phase
#: (tracing, lowering to MLIR, XLA compiling or reading the cache); the CLI subprocesses and
#: sweep workers some tests start are not counted. The summary at the end of a run adds it up.
COMPILING: Counter[str] = Counter()
_COMPILE_EVENTS = {
    "/jax/core/compile/jaxpr_trace_duration": "tracing s",
    "/jax/core/compile/jaxpr_to_mlir_module_duration": "lowering s",
    "/jax/core/compile/backend_compile_duration": "compiling s",
}


def _count_compile_seconds(event: str, seconds: float, **_: object) -> None:
    if event in _COMPILE_EVENTS:
        COMPILING[_COMPILE_EVENTS[event]] += seconds
        if event.endswith("backend_compile_duration"):
            COMPILING["programs"] += 1


def _count_compile_events(event: str, **_: object) -> None:
    if event == "/jax/compilation_cache/cache_hits":
        COMPILING["from the cache"] += 1


def _watch_compiling() -> None:
    import time

    import jax.monitoring

    jax.monitoring.register_event_duration_secs_listener(_count_compile_seconds)
    jax.monitoring.register_event_listener(_count_compile_events)
    COMPILING["began"] = time.monotonic()


_watch_compiling()


@pytest.fixture(autouse=True, scope="module")
def _free_compiled_programs():
    """Free each test module's compiled programs when it ends. Every compiled XLA program holds
    native code in memory mappings, Linux allows a process about 65,000 of them, and the whole
    suite in one process compiles more programs than that holds (it was aborted at 85%)."""
    yield
    from retain.engine.driver import clear_compiled

    clear_compiled()
    gc.collect()
    if os.environ.get("RETAIN_TEST_MAPS"):  # how many mappings remain, for diagnosis
        with open("/proc/self/maps") as maps, open(os.environ["RETAIN_TEST_MAPS"], "a") as out:
            out.write(f"{sum(1 for _ in maps)}\n")


def _unlocked_numerics() -> list[str]:
    """The packages deciding the bits (retain.numerics) whose version is not constraints.txt's."""
    from retain.numerics import fingerprint, pinned_versions

    print_ = fingerprint()
    if print_["locked"] is not False:
        return []
    locked = pinned_versions() or {}
    return [
        f"{name} {version} (locked {locked.get(name.replace('_', '-'))})"
        for name, version in print_["packages"].items()
        if locked.get(name.replace("_", "-")) != version
    ]


#: Golden values were written with the locked versions; other versions of the numerics give
#: other float bits (same seed, same machine) and were never measured against the tolerances,
#: so golden comparisons run only on the locked set. Determinism within one installation is
#: tested everywhere.
requires_locked_numerics = pytest.mark.skipif(
    bool(_unlocked_numerics()),
    reason=f"golden bits belong to constraints.txt; installed: {', '.join(_unlocked_numerics())}",
)

#: (golden set, mode, arrays bit-equal, arrays compared) of each golden comparison run here
#: (tests/test_goldens.py), summed up at the end of the run.
GOLDEN_MODES: list[tuple[str, str, int, int]] = []

#: The smallest complete training config: every stage (rollout, writes, updates, evaluation) runs.
TINY = TrainConfig(trials=2, episodes=2, eval_every=1, steps=5)


@pytest.fixture(scope="session")
def tiny_result():
    """``run(TINY)``, trained once per session (treat it as read-only)."""
    from retain.engine.driver import run

    return run(TINY, progress=False)


def memory_snapshot(memory: ReplayMemory) -> dict:
    """Everything observable about a memory: its arrays, counters and next random draws."""
    return {name: np.array(value) for name, value in memory._arrays().items()} | {
        "len": np.asarray(len(memory)),
        "offered": np.asarray(memory.offered),
        "samples_drawn": np.asarray(memory._samples_drawn),
    }


def assert_same_snapshot(a: dict, b: dict) -> None:
    """Two :func:`memory_snapshot` results are equal, array by array."""
    assert a.keys() == b.keys()
    for key in a:
        np.testing.assert_array_equal(a[key], b[key], err_msg=key)


#: Test modules by their time with a cold compile cache (a fresh clone, as CI has), longest
#: first. `make test` runs modules in this order (pytest-xdist --no-loadscope-reorder; xdist's
#: own order is by number of tests), so that the long ones start early instead of leaving one
#: process running the last of them alone.
LONGEST_MODULES = (  # their measured times: docs/performance.md, "The test suite"
    "test_engine.py",
    "test_reproduce.py",
    "test_agents.py",
    "test_brax.py",
    "test_examples.py",
    "test_sb3.py",
    "test_study.py",
    "test_benchmark.py",
    "test_learning.py",
    "test_memory_core.py",
    "test_docs.py",
    "test_selection.py",
    "test_fuzz.py",
    "test_selection_sampling.py",
    "test_goldens_avx2.py",
    "test_goldens.py",
    "test_compile_cache.py",
    "test_open_choices.py",
    "test_flashbax.py",
    "test_items.py",
    "test_gymnax.py",
    "test_tasks.py",
    "test_user_policies.py",
    "test_rank.py",
    "test_sb3_contract.py",
)


def pytest_collection_modifyitems(items):
    """Longest modules first (:data:`LONGEST_MODULES`); each module's tests stay together and in
    their order (a stable sort), so module fixtures are made once. Every test of those modules
    is marked ``long_module``: `make test-fast` leaves them out, with the ``slow`` ones."""
    rank = {name: i for i, name in enumerate(LONGEST_MODULES)}
    for item in items:
        if item.path.name in rank:
            item.add_marker(pytest.mark.long_module)
    items.sort(key=lambda item: rank.get(item.path.name, len(rank)))


def _process_seconds() -> float:
    import time

    return time.monotonic() - COMPILING["began"]


def pytest_sessionfinish(session):
    # under pytest-xdist each worker sends its counts to the controller (pytest_testnodedown)
    workeroutput = getattr(session.config, "workeroutput", None)
    if workeroutput is not None:
        workeroutput["fuzz_cases"] = dict(FUZZ_CASES)
        workeroutput["golden_modes"] = list(GOLDEN_MODES)
        workeroutput["compiling"] = {
            **{k: v for k, v in COMPILING.items() if k != "began"},
            "process s": _process_seconds(),
        }


#: Per xdist worker, its COMPILING counts and its process's seconds (the controller's own
#: process compiles nothing of the tests').
WORKERS_COMPILING: list[dict[str, float]] = []


@pytest.hookimpl(optionalhook=True)  # a pytest-xdist hook: absent without it
def pytest_testnodedown(node, error):
    output = getattr(node, "workeroutput", {})
    FUZZ_CASES.update(output.get("fuzz_cases", {}))
    GOLDEN_MODES.extend(tuple(mode) for mode in output.get("golden_modes", []))
    if "compiling" in output:
        WORKERS_COMPILING.append(output["compiling"])


def _compiling_summary() -> str | None:
    """One line: the programs the test processes compiled or read from the cache, and the share
    of the processes' time that tracing, lowering and XLA compiling took."""
    parts = WORKERS_COMPILING or [
        {**{k: v for k, v in COMPILING.items() if k != "began"}, "process s": _process_seconds()}
    ]
    total: Counter[str] = Counter()
    for part in parts:
        total.update(part)
    if not total["programs"] or not total["process s"]:
        return None
    spent = total["tracing s"] + total["lowering s"] + total["compiling s"]
    return (
        f"{total['programs']:.0f} programs ({total['from the cache']:.0f} read from the "
        f"persistent cache) in {len(parts)} test process(es): tracing {total['tracing s']:.0f} s, "
        f"lowering {total['lowering s']:.0f} s, XLA compiling or cache reads "
        f"{total['compiling s']:.0f} s; {100 * spent / total['process s']:.0f}% of the "
        f"processes' {total['process s']:.0f} s (subprocesses the tests start not counted)"
    )


def pytest_terminal_summary(terminalreporter, exitstatus, config):
    compiling = _compiling_summary()
    if compiling is not None:
        terminalreporter.section("compiling")
        terminalreporter.write_line(compiling)
    if GOLDEN_MODES:
        from retain.numerics import fingerprint_id

        terminalreporter.section(f"golden comparisons on numerics {fingerprint_id()}")
        totals: dict[tuple[str, str], list[int]] = {}
        for name, mode, equal, compared in GOLDEN_MODES:
            counts = totals.setdefault((name, mode), [0, 0, 0])
            counts[0] += 1
            counts[1] += equal
            counts[2] += compared
        for (name, mode), (cases, equal, compared) in sorted(totals.items()):
            terminalreporter.write_line(
                f"{name}: {mode}, {cases} cases, {equal} of {compared} arrays bit-equal"
            )
    if FUZZ_CASES:
        total = sum(FUZZ_CASES.values())
        terminalreporter.section(f"bad-input fuzz cases tried: {total}")
        for target, count in sorted(FUZZ_CASES.items()):
            terminalreporter.write_line(f"{count:6d}  {target}")
