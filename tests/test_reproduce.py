"""`retain reproduce` / `retain report`: files, report content, resume after damage and SIGKILL."""

from __future__ import annotations

import contextlib
import os
import re
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path
from unittest import mock

import numpy as np
import pytest
import tyro

from retain import cli
from retain.engine.driver import estimate_bytes, relative_cost, run
from retain.engine.results import read_result
from retain.experiments import stats, sweep, workers
from retain.experiments.figures import all_runs, runs
from retain.experiments.jobs import collect, longest_first, plan
from retain.experiments.workers import (
    affordable_workers,
    pin_worker,
    resolve_workers,
    usable_cores,
    worker_cores,
)
from sigkill import kill_repeatedly

FIGURE_FILES = [f"fig{n}.{ext}" for n in (3, 4, 5) for ext in ("png", "pdf")]


@pytest.fixture(scope="module")
def smoke(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("reproduce") / "smoke"
    cli.main(["reproduce", "all", "--scale", "smoke", "--out", str(out), "--no-progress"])
    return out


def metrics(out: Path) -> dict[str, np.ndarray]:
    return {r.name: collect(r, out).train_reward for r in all_runs("all", "smoke")}


def test_files_and_report_content(smoke):
    for name in FIGURE_FILES:
        assert (smoke / name).stat().st_size > 10_000, name
    report = (smoke / "report.md").read_text()
    for heading in ("## Final performance", "## Coverage (Fig. 4)", "## The paper's claims"):
        assert heading in report
    for image in ("fig3.png", "fig4.png", "fig5.png"):
        assert f"]({image})" in report
    rows = [line for line in report.splitlines() if line.startswith("| ") and " ± " in line]
    assert len(rows) == 9 + 3  # nine configurations, three memories' coverage
    verdicts = re.findall(r"\| (\*\*supported\*\*|not supported) \|", report)
    assert len(verdicts) == 6  # every claim of the protocol is decided
    assert report.count("t-test") >= 12


def test_rerun_skips_finished_jobs(smoke, capsys):
    stamps = {p: p.stat().st_mtime_ns for p in smoke.glob("runs/*/*/metrics.npz")}
    cli.main(["reproduce", "all", "--scale", "smoke", "--out", str(smoke), "--no-progress"])
    assert "0 job(s) run, 9 already done" in capsys.readouterr().out
    assert stamps == {p: p.stat().st_mtime_ns for p in smoke.glob("runs/*/*/metrics.npz")}


def test_resume_redoes_missing_and_damaged_jobs_identically(smoke, tmp_path, capsys):
    copy = tmp_path / "copy"
    shutil.copytree(smoke, copy)
    before = metrics(smoke)
    jobs = plan("all", "smoke")
    shutil.rmtree(jobs[0].path(copy))  # as if killed before it finished
    damaged = jobs[3].path(copy) / "metrics.npz"
    payload = bytearray(damaged.read_bytes())
    payload[len(payload) // 2] ^= 0xFF
    damaged.write_bytes(bytes(payload))
    cli.main(["reproduce", "all", "--scale", "smoke", "--out", str(copy), "--no-progress"])
    assert "2 job(s) run, 7 already done" in capsys.readouterr().out
    after = metrics(copy)
    for name in before:
        np.testing.assert_array_equal(before[name], after[name], err_msg=name)


@pytest.mark.slow
def test_repeated_sigkills_then_resume_match_uninterrupted(smoke, tmp_path):
    """`retain reproduce` SIGKILLed at seeded random moments, up to KILLS times, then finished:
    the results equal an uninterrupted run's bit for bit, and no staging directory is left
    (tests/sigkill.py says when the kills land; test_benchmark.py does the same for
    `retain benchmark`)."""
    out = tmp_path / "killed"
    args = ["reproduce", "all", "--scale", "smoke", "--out", str(out), "--no-progress"]
    kills, finished = kill_repeatedly(args, out, jobs=9)
    cli.main(args)
    expected, got = metrics(smoke), metrics(out)
    for name in expected:
        np.testing.assert_array_equal(expected[name], got[name], err_msg=name)
    leftovers = [p.name for p in out.glob("runs/*/.*")]
    assert not leftovers, leftovers
    print(f"survived {kills} SIGKILLs; jobs finished before each: {finished}")


def _descendants(pid: int) -> set[int]:
    """Every live descendant of ``pid`` (Linux /proc)."""
    found, frontier = set(), [pid]
    while frontier:
        parent = frontier.pop()
        for task in Path(f"/proc/{parent}/task").glob("*"):
            try:
                children = (task / "children").read_text().split()
            except OSError:
                continue
            for child in map(int, children):
                if child not in found:
                    found.add(child)
                    frontier.append(child)
    return found


def _alive(pid: int) -> bool:
    try:
        return Path(f"/proc/{pid}/stat").read_text().split(")")[-1].split()[0] != "Z"
    except OSError:
        return False


def _pinned(pid: int, cores: set[int]) -> bool:
    """Whether ``pid`` runs on fewer than ``cores``: a worker pins itself right after arming
    its lifeline (``pin_worker``), so a pinned worker dies with the driver."""
    try:
        return os.sched_getaffinity(pid) < cores
    except OSError:
        return False


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="reads /proc")
@pytest.mark.skipif(
    not hasattr(os, "sched_getaffinity") or len(os.sched_getaffinity(0)) < 2,
    reason="needs 2 cores, to see the two workers pin themselves",
)
def test_sigkilled_driver_leaves_no_worker_running(tmp_path):
    """A driver killed outright takes its workers (and the progress manager) with it at once;
    they do not go on compiling and training the jobs they held (cold compile: seconds each).

    The kill lands once both workers have pinned themselves, i.e. armed their lifeline: a
    worker still importing JAX (several seconds on a loaded machine) cannot be told to die
    yet and leaves on its own once it finds its parent gone (``die_with_parent``). The
    progress manager armed its lifeline before the driver started the workers."""
    command = [sys.executable, "-m", "retain.cli", "reproduce", "fig3", "--scale", "smoke"]
    command += ["--out", str(tmp_path / "out"), "--workers", "2"]
    env = {**os.environ, "RETAIN_COMPILE_CACHE": "off"}
    cores = os.sched_getaffinity(0)
    process = subprocess.Popen(
        command, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, env=env
    )
    children: set[int] = set()
    try:
        deadline = time.monotonic() + 120
        while sum(_pinned(pid, cores) for pid in _descendants(process.pid)) < 2:
            assert process.poll() is None, "the driver ended before both workers started"
            assert time.monotonic() < deadline, "the workers did not pin themselves in 120 s"
            time.sleep(0.05)
        time.sleep(0.5)  # the workers are compiling their first job
        children = _descendants(process.pid)  # the workers, the manager, the resource tracker
        os.kill(process.pid, signal.SIGKILL)
        process.wait()
        deadline = time.monotonic() + 5
        while (left := {pid for pid in children if _alive(pid)}) and time.monotonic() < deadline:
            time.sleep(0.05)
        assert not left, f"still running 5 s after the driver died: {sorted(left)}"
    finally:
        for pid in _descendants(process.pid) | children:
            with contextlib.suppress(OSError):
                os.kill(pid, signal.SIGKILL)


def test_report_rerenders_and_refuses_foreign_dirs(smoke, tmp_path, capsys):
    (smoke / "report.md").unlink()
    cli.main(["report", str(smoke), "--band", "iqm"])
    assert (smoke / "report.md").exists() and "report:" in capsys.readouterr().out
    with pytest.raises(SystemExit) as exit_info:
        cli.main(["report", str(tmp_path)])
    assert exit_info.value.code == 2
    assert "holds no retain reproduction" in capsys.readouterr().err


def test_mixing_scales_in_one_directory_is_refused(smoke, capsys):
    with pytest.raises(SystemExit) as exit_info:
        cli.main(["reproduce", "fig3", "--scale", "quick", "--out", str(smoke)])
    assert exit_info.value.code == 2
    assert "use another --out" in capsys.readouterr().err


def test_jobs_results_are_self_describing(smoke):
    for job in plan("all", "smoke"):
        result = read_result(job.path(smoke))
        assert result.config == job.run.config and result.first_trial == job.first


def test_figure_definitions():
    assert [r.name for r in runs("fig3", "paper")] == [
        "fifo",
        "hypothetical-a0.5",
        "hypothetical-a1",
    ]
    fig5 = {r.name: r.config for r in runs("fig5", "paper")}
    assert fig5["dual-b0.25"].beta == 0.25 and fig5["fifo-4000"].capacity == 4000
    assert all(c.trials == 30 and c.episodes == 2000 for c in fig5.values())
    assert fig5["fifo"].exploration.decay == 0.998
    quick = runs("fig5", "quick")[0].config
    assert quick.exploration.decay ** (0.75 * quick.episodes) == pytest.approx(0.05)
    assert len(all_runs("all", "paper")) == 9  # FIFO shared by Fig. 3 and Fig. 5
    with pytest.raises(ValueError, match="unknown figure"):
        runs("fig6", "paper")


def test_statistics():
    rng = np.random.default_rng(0)
    curves = rng.normal(0.0, 1.0, (30, 5))
    mean, low, high = stats.t_band(curves, 0.9)
    from scipy import stats as scipy_stats

    half = scipy_stats.t.ppf(0.95, 29) * curves.std(0, ddof=1) / np.sqrt(30)
    np.testing.assert_allclose(high - mean, half)
    np.testing.assert_allclose(mean - low, half)
    centre, lo, hi = stats.iqm_band(curves, resamples=500)
    assert np.all(lo <= centre) and np.all(centre <= hi)
    # the bootstrap, resampled in chunks, is the plain one: an IQM per resample of the trials
    # (to rounding: the middle half is summed along another axis)
    picks = np.random.default_rng(3).integers(0, 30, size=(500, 30))
    boot = np.stack([scipy_stats.trim_mean(curves[p], 0.25, axis=0) for p in picks])
    for chunk in (1, 7 * curves.size, stats.BOOTSTRAP_CHUNK):
        with mock.patch.object(stats, "BOOTSTRAP_CHUNK", chunk):
            got = stats.iqm_band(curves, level=0.8, resamples=500, seed=3)
        np.testing.assert_array_equal(got[0], scipy_stats.trim_mean(curves, 0.25, axis=0))
        np.testing.assert_allclose(got[1], np.quantile(boot, 0.1, axis=0), rtol=1e-13)
        np.testing.assert_allclose(got[2], np.quantile(boot, 0.9, axis=0), rtol=1e-13)
    better = stats.greater(rng.normal(1, 0.1, 20), rng.normal(0, 0.1, 20), ("a", "b"), "x")
    assert better.supported() and better.p_value < 1e-6
    worse = stats.greater(rng.normal(0, 0.1, 20), rng.normal(1, 0.1, 20), ("a", "b"), "x")
    assert not worse.supported()
    np.testing.assert_allclose(stats.final(np.arange(20.0)[None], 0.1), [18.5])


def test_ray_backend_matches_local(smoke, tmp_path):
    pytest.importorskip("ray")
    out = tmp_path / "ray"
    cli.main(
        [
            "reproduce",
            "fig3",
            "--scale",
            "smoke",
            "--backend",
            "ray",
            "--out",
            str(out),
            "--no-progress",
        ]
    )
    for r in runs("fig3", "smoke"):
        np.testing.assert_array_equal(collect(r, out).train_reward, collect(r, smoke).train_reward)
        np.testing.assert_array_equal(collect(r, out).task, collect(r, smoke).task)
    assert (out / "fig3.png").exists() and (out / "report.md").exists()


def test_address_needs_the_ray_backend(tmp_path, capsys):
    with pytest.raises(SystemExit) as exit_info:
        cli.main(
            [
                "reproduce",
                "fig3",
                "--scale",
                "smoke",
                "--address",
                "ray://nowhere:1",
                "--out",
                str(tmp_path / "x"),
            ]
        )
    assert exit_info.value.code == 2
    assert "--address is for --backend ray" in capsys.readouterr().err


def test_workers_get_disjoint_core_groups_and_pin_to_them():
    if not hasattr(os, "sched_getaffinity"):
        pytest.skip("this platform cannot pin processes")
    cores = sorted(os.sched_getaffinity(0))
    groups = worker_cores(len(cores))
    assert sorted(c for g in groups for c in g) == cores and all(len(g) == 1 for g in groups)
    assert worker_cores(len(cores) + 1) == [None] * (len(cores) + 1)  # more workers than cores
    if len(cores) < 2:
        pytest.skip("needs two cores")
    import concurrent.futures
    import multiprocessing

    context = multiprocessing.get_context("spawn")
    queue = context.Queue()
    for group in worker_cores(2):
        queue.put(group)
    with concurrent.futures.ProcessPoolExecutor(
        2, mp_context=context, initializer=pin_worker, initargs=(queue, os.getpid())
    ) as pool:
        seen = set()
        for _ in range(20):  # until both workers have answered
            seen |= {tuple(sorted(a)) for a in pool.map(_affinity_after, [0.05] * 4)}
            if len(seen) == 2:
                break
    assert sorted(seen) == sorted(worker_cores(2))


def _affinity_after(seconds: float) -> set[int]:
    time.sleep(seconds)  # keep this worker busy so that the other one takes the next task
    return os.sched_getaffinity(0)


def test_longest_jobs_are_scheduled_first():
    jobs = plan("all", "paper")
    order = [job.run.name for job in longest_first(jobs)]
    assert order[:3] == ["fig4-passive"] * 3
    assert set(order[3:12]) == {"dual-b0.25", "dual-b0.5", "dual-b0.75"}
    assert sorted(map(id, longest_first(jobs))) == sorted(map(id, jobs))  # a reordering
    cost = {r.name: relative_cost(r.config) for r in all_runs("all", "paper")}
    assert cost["fifo"] < cost["dual-b0.25"] < cost["fig4-passive"]


def test_compile_aware_queue_keeps_two_workers_off_one_program():
    from retain.engine.programs import program_keys
    from retain.experiments.cost import cost_model
    from retain.experiments.workers import CompileAwareQueue

    fifo, *alphas = plan("fig3", "smoke")  # α = 0.5 and 1: the same program for every stage
    assert program_keys(alphas[0].run.config) == program_keys(alphas[1].run.config)
    stages = cost_model().stage_compile_seconds
    compiling = sum(stages[k] for k in program_keys(fifo.run.config))
    side = (lambda: None, lambda: None)
    queue = CompileAwareQueue(alphas, side)
    assert queue.next(now=0.0) is alphas[0]
    # the other job would compile what the first is compiling: the next workers take the side
    # tasks; with nothing else left, the job that clashes least goes
    assert queue.next(now=0.1) is side[0] and queue.next(now=0.2) is side[1]
    assert queue.next(now=0.3) is alphas[1] and queue.next(now=0.3) is None and len(queue) == 0
    assert compiling > 0.3

    # while the first compiles, a job that needs fewer of its programs goes first (FIFO
    # shares the networks' init, the rollout, the updates and the evaluation, not the writes)
    queue = CompileAwareQueue([*alphas, fifo])
    assert queue.next(0.0) is alphas[0] and queue.next(0.1) is fifo
    # once they are compiled (it finished), nothing clashes: the longest task goes first, and
    # a job with programs still to compile is longer than one without
    queue = CompileAwareQueue([*alphas, fifo])
    assert queue.next(0.0) is alphas[0]
    queue.finished(alphas[0], now=1.0)
    assert queue.next(1.0) is fifo and queue.next(1.0) is alphas[1]

    # every task is handed out exactly once
    jobs = plan("all", "smoke")
    queue = CompileAwareQueue(jobs, side)
    handed = [queue.next(0.5 * t) for t in range(len(jobs) + len(side))]
    assert sorted(map(id, handed)) == sorted(map(id, [*jobs, *side])) and queue.next(99) is None


def test_workers_auto_is_one_per_core_and_bad_counts_are_refused(tmp_path, capsys):
    out = tmp_path / "refused"
    assert resolve_workers("auto") == usable_cores() >= 1
    assert resolve_workers(3) == 3
    for bad in (0, -1, True, 1.5, "two"):
        with pytest.raises(ValueError, match="workers must be an int >= 1 or 'auto'"):
            resolve_workers(bad)
    jobs = plan("fig3", "paper")  # 10 trials x 2000 episodes each
    largest = {job.run.config: job.last - job.first for job in jobs}
    assert affordable_workers(largest, 2) <= 2
    with mock.patch.object(workers, "available_bytes", lambda: None):
        assert affordable_workers(largest, 64) == 64  # memory unknown: one per core
    need = estimate_bytes(jobs[0].run.config, 10)
    with mock.patch.object(workers, "available_bytes", lambda: 3 * need + 1):
        assert affordable_workers(largest, 64) == 3  # as many as fit at once
    with mock.patch.object(workers, "available_bytes", lambda: need // 2):
        assert affordable_workers(largest, 64) == 1
    command = tyro.cli(cli.ReproduceCommand, args=["--workers", "auto"])
    assert command.workers == "auto"
    with pytest.raises(SystemExit):
        cli.main(["reproduce", "fig3", "--scale", "smoke", "--workers", "0", "--out", str(out)])
    assert "workers must be an int >= 1 or 'auto', got 0" in capsys.readouterr().err
    assert not out.exists()  # refused before any work


def test_worker_core_groups_cover_every_core_in_near_equal_parts(monkeypatch):
    if not hasattr(os, "sched_getaffinity"):
        pytest.skip("this platform cannot pin processes")
    monkeypatch.setattr(os, "sched_getaffinity", lambda pid: {0, 1, 2, 3, 4, 5, 6})
    assert worker_cores(3) == [(0, 1, 2), (3, 4), (5, 6)]
    assert worker_cores(7) == [(c,) for c in range(7)]
    assert worker_cores(1) == [tuple(range(7))]


def test_worker_pool_computes_the_reports_reference_beside_the_jobs(tmp_path):
    from retain.experiments import optimal

    out = tmp_path / "out"
    sweep.execute("fig3", "smoke", out, progress=False, workers=2)
    config = plan("fig3", "smoke")[0].run.config
    path = optimal.reference_path(config, out)
    assert path.exists() and len(list((out / "reference").glob("*.json"))) == 1
    assert sweep.reference_tasks(plan("fig3", "smoke"), out, 0) == ()  # held: nothing left to do
    held = optimal.cached_reference(config, out)
    path.unlink()  # computed again here, in this process: the same figures
    again = optimal.cached_reference(config, out)
    assert again._replace(seconds=0.0) == held._replace(seconds=0.0)
    # and the workers' FIFO results are this process's
    fifo = plan("fig3", "smoke")[0].run
    direct = run(fifo.config, progress=False)
    np.testing.assert_array_equal(collect(fifo, out).task, direct.task)


def test_workers_report_their_trial_episodes_to_a_second_bar(tmp_path, capsys):
    jobs = plan("fig3", "smoke")  # 3 jobs of 2 trials x 6 episodes
    done = sweep.execute_jobs(jobs, tmp_path / "out", progress=True, workers=2)
    assert done["ran"] == 3
    err = capsys.readouterr().err
    assert "trial-episodes" in err and "36.0/36.0" in err  # every trial-episode reported
    assert "jobs" in err and "3/3" in err
