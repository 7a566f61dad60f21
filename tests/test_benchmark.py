"""`retain benchmark`: the cells, the smoke scale end to end, the statistics of the report,
refusals, and resume after SIGKILL."""

from __future__ import annotations

import dataclasses
import importlib.util
import json
from pathlib import Path

import numpy as np
import pytest

from retain import cli
from retain.experiments import benchmark as bench
from retain.experiments import benchmark_report as report
from retain.experiments import stats
from retain.experiments.sweep import collect
from sigkill import kill_repeatedly

SMOKE = ["benchmark", "--scale", "smoke", "--no-progress"]


@pytest.fixture(scope="module")
def smoke(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("benchmark") / "smoke"
    cli.main([*SMOKE, "--out", str(out)])
    return out


def train_rewards(out: Path) -> dict[str, np.ndarray]:
    spec = bench.BENCHMARK_SCALES["smoke"]
    return {c.run.name: collect(c.run, out).train_reward for c in bench.cells(spec)}


# ------------------------------------------------------------------------------- the cells


def _have(module: str) -> bool:
    return importlib.util.find_spec(module) is not None


needs_gymnax = pytest.mark.skipif(not _have("gymnax"), reason="the gymnax extra is not installed")


@needs_gymnax
def test_quick_scale_cells_memories_and_capacities():
    spec = bench.BENCHMARK_SCALES["quick"]
    found = bench.cells(spec)
    groups = len(spec.tasks) * len(spec.agents)
    assert len(found) == groups * (2 * len(bench.MEMORIES) + len(spec.small_memories))
    names = [c.run.name for c in found]
    assert len(set(names)) == len(names)
    total = spec.episodes * spec.steps
    for cell in found:
        config = cell.run.config
        capacity = spec.capacity // 4 if cell.regime == "small-memory" else spec.capacity
        held = config.capacity + (config.uniform_capacity if config.memory == "dual" else 0)
        assert held == (total if cell.memory == "full" else capacity), cell.run.name
        assert (config.task, config.agent) == (cell.task, cell.agent)
        assert config.trials == spec.trials and config.steps == spec.steps
    ramp = next(c for c in found if c.memory == "dual-b0.25-0.75").run.config
    assert (ramp.beta, ramp.beta_final, ramp.beta_ramp_episodes) == (0.25, 0.75, 180)


def test_regimes_schedules_and_each_agents_noise():
    decay = bench.exploration("ddpg", "decay", 100)
    steps = np.arange(100)
    eps = np.array([float(decay.scale(k)) for k in steps])
    assert eps[0] == 1.0 and eps[30] == pytest.approx(0.5, abs=1e-6)
    assert np.all(eps[60:] == 0.0) and np.all(eps[:60] > 0.0)
    persistent = bench.exploration("td3", "persistent", 100)
    assert all(float(persistent.scale(k)) == 1.0 for k in (0, 50, 99))
    assert (persistent.process, persistent.sigma) == ("gaussian", 0.1)
    assert bench.exploration("ddpg", "persistent", 100).process == "ou"


def test_regimes_share_compiled_programs():
    """The regimes differ only in the schedule's values, which are program inputs: the decay and
    persistent cells of one memory have one program key per stage."""
    from retain.engine.programs import program_keys

    spec = bench.BENCHMARK_SCALES["smoke"]
    by_regime = {
        c.regime: c.run.config
        for c in bench.cells(spec)
        if (c.task, c.memory) == ("magman", "fifo")
    }
    assert program_keys(by_regime["decay"]) == program_keys(by_regime["persistent"])


def test_choose_refuses_unknown_names_and_keeps_the_baseline():
    chosen = bench.choose("smoke", memories=("dual-b0.5",), agents=("td3",))
    assert chosen.memories == ("fifo", "dual-b0.5") and chosen.agents == ("td3",)
    for kind, value, said in [
        ("tasks", ("cartpole",), "tasks"),
        ("agents", ("ppo",), "agents"),
        ("memories", ("lifo",), "memory"),
        ("regimes", ("forever",), "regimes"),
    ]:
        with pytest.raises(ValueError, match=f"unknown {said}.*{value[0]}"):
            bench.choose("smoke", **{kind: value})
    with pytest.raises(ValueError, match="unknown benchmark scale"):
        bench.choose("huge")


def test_a_kde_memory_takes_a_kernel_width_as_a_suffix():
    chosen = bench.choose("smoke", memories=("dual-b0.25-c3", "dual-b0.25-cauto", "kde-c0.5"))
    assert chosen.memories == ("fifo", "dual-b0.25-c3", "dual-b0.25-cauto", "kde-c0.5")
    found = {c.memory: c.run for c in bench.cells(chosen) if c.group == "magman.ddpg.decay"}
    assert found["dual-b0.25-c3"].config.kde_c == 3.0
    assert found["dual-b0.25-cauto"].config.kde_c == "auto"
    assert found["kde-c0.5"].config.kde_c == 0.5 and found["kde-c0.5"].config.memory == "kde"
    plain = dataclasses.replace(found["dual-b0.25-c3"].config, kde_c=10.0)
    assert plain == bench.cells(bench.choose("smoke", memories=("dual-b0.25",)))[1].run.config
    assert bench.memory_label("dual-b0.25-c3") == "FIFO + KDE, β = 0.25, C = 3"
    with pytest.raises(
        ValueError, match=r"'dual-b0.25-c10' is 'dual-b0.25': C = 10 is the default"
    ):
        bench.choose("smoke", memories=("dual-b0.25-c10",))
    with pytest.raises(ValueError, match=r"unknown memory 'lifo-c3'.*kernel width as a suffix"):
        bench.choose("smoke", memories=("lifo-c3",))
    with pytest.raises(ValueError, match="must be positive"):
        bench.choose("smoke", memories=("kde-c0",))
    for spelled, canonical in (
        ("kde-c3.0", "kde-c3"),
        ("kde-c03", "kde-c3"),
        ("kde-c0.50", "kde-c0.5"),
    ):
        with pytest.raises(ValueError, match=f"write its width as {canonical} "):
            bench.choose("smoke", memories=(spelled,))
    with pytest.raises(ValueError, match=r"fifo-c3.*would ignore kde_c"):  # FIFO keeps no kernel
        bench.cells(bench.choose("smoke", memories=("fifo-c3",)))


@pytest.mark.skipif(
    not (_have("gymnax") and _have("brax")), reason="the full scale needs gymnax and brax"
)
def test_estimate_prints_the_cost_and_writes_nothing(tmp_path, capsys):
    out = tmp_path / "est"
    cli.main(["benchmark", "--scale", "full", "--estimate", "--out", str(out)])
    line = capsys.readouterr().out
    assert "504 cells (7 tasks x 3 agents" in line and "estimated" in line and " h " in line
    assert not out.exists()


@pytest.mark.skipif(_have("gymnax"), reason="checks the message a core install gives")
def test_a_task_whose_extra_is_missing_is_refused_naming_the_extra(tmp_path, capsys):
    out = tmp_path / "core"
    with pytest.raises(SystemExit) as stop:
        cli.main(["benchmark", "--scale", "quick", "--estimate", "--out", str(out)])
    assert stop.value.code == 2
    error = capsys.readouterr().err
    assert "pip install 'retain[gymnax]'" in error
    assert "--tasks magman pendulum" in error
    assert not out.exists()


# ------------------------------------------------------------------------------ statistics


def test_holm_rejects_in_step_down_order():
    # sorted: 0.01 < 0.05/4, 0.012 < 0.05/3, then 0.03 >= 0.05/2 stops it (0.2 never tested)
    assert report.holm([0.03, 0.01, 0.2, 0.012]) == [False, True, False, True]
    # 0.02 >= 0.05/3 stops it at the second: step-down, not Bonferroni per hypothesis
    assert report.holm([0.03, 0.01, 0.2, 0.02]) == [False, True, False, False]
    assert report.holm([0.04, 0.3]) == [False, False]  # 0.04 >= 0.05/2
    assert report.holm([0.001]) == [True]


def test_iqm_interval_is_the_trimmed_mean_and_resamples_within_tasks():
    a, b = np.arange(8.0), np.full(4, 100.0)
    point, low, high = stats.iqm_interval([a, b])
    pooled = np.sort(np.concatenate([a, b]))
    assert point == pytest.approx(pooled[3:9].mean())
    assert low <= point <= high
    # a task with one value: every resample keeps it; constant tasks give a zero-width interval
    assert stats.iqm_interval([np.full(5, 2.0), np.full(3, 2.0)]) == (2.0, 2.0, 2.0)
    rng = np.random.default_rng(3)
    c, d = rng.normal(size=7), rng.normal(size=9)
    assert stats.iqm_interval([c, d], seed=1) != stats.iqm_interval([c, d], seed=2)
    assert stats.iqm_interval([c, d], seed=1) == stats.iqm_interval([c, d], seed=1)


def test_probability_of_improvement_counts_pairs_and_ties():
    x, y = [np.array([2.0, 3.0])], [np.array([1.0, 1.5])]
    assert stats.probability_of_improvement(x, y) == (1.0, 1.0, 1.0)
    assert stats.probability_of_improvement(y, x)[0] == 0.0
    same = [np.array([1.0, 2.0, 3.0])]
    assert stats.probability_of_improvement(same, same)[0] == pytest.approx(0.5)
    # averaged over tasks, each task weighted equally whatever its trials
    two = stats.probability_of_improvement(
        [np.array([2.0]), np.array([0.0, 0.0, 0.0])], [np.array([1.0]), np.array([1.0, 1.0])]
    )
    assert two[0] == pytest.approx(0.5)
    assert stats._p_greater(np.array([1.0, 2.0]), np.array([1.0])) == pytest.approx(0.75)


def test_profile_is_the_share_above_each_threshold():
    values = [np.array([0.0, 0.5, 1.0, 1.0])]
    curve = stats.profile(values, np.array([-1.0, 0.25, 0.75, 1.0]))
    np.testing.assert_allclose(curve, [1.0, 0.75, 0.5, 0.0])
    assert np.all(np.diff(stats.profile(values)) <= 0)


def _fake_scores(values: dict[tuple[str, str], tuple[np.ndarray, np.ndarray]]) -> report.Scores:
    """Scores of the smoke cells with the given (task, memory) task-metric values."""
    found = bench.cells(bench.BENCHMARK_SCALES["smoke"])
    final, broke = {}, {}
    for c in found:
        key = (c.task, c.agent, c.regime, c.memory)
        held = values.get((c.task, c.memory), (np.zeros(10), np.zeros(10)))
        final[key] = {"task": held[0], "generalization": held[1]}
        broke[key] = np.zeros(len(held[0]), bool)
    tasks = {c.task for c in found}
    unit = {t: {"task": 0.0, "generalization": 0.0} for t in tasks}
    return report.Scores(found, final, broke, unit, unit, dict.fromkeys(tasks, "planner"), {})


def test_directions_are_decided_per_cell_with_holm():
    rng = np.random.default_rng(0)
    noise = lambda: rng.normal(0.0, 0.05, 10)  # noqa: E731
    scored = _fake_scores(
        {
            ("magman", "fifo"): (0.2 + noise(), 0.5 + noise()),
            ("magman", "dual-b0.25"): (0.8 + noise(), 0.5 + noise()),
            ("pendulum", "fifo"): (0.9 + noise(), 0.9 + noise()),
            ("pendulum", "dual-b0.25"): (0.3 + noise(), 0.9 + noise()),
        }
    )
    task = {d.task: d.verdict for d in report.decide_direction(scored, "task")}
    assert task == {"magman": "better", "pendulum": "worse"}
    general = {d.task: d.verdict for d in report.decide_direction(scored, "generalization")}
    assert general == {"magman": "not distinguishable", "pendulum": "not distinguishable"}
    lines = report.direction_lines(report.decide_direction(scored, "task"), "Task")
    assert "better than FIFO on 1 of 2" in lines[0] and "worse on 1" in lines[0]
    assert "Holm-corrected over the 2 cells" in lines[0]


def test_random_policy_scores_lie_below_the_planner(tmp_path):
    """The random policy is the 0 of each task: on both model tasks it scores well below the
    near-optimal planner, its scores are deterministic in the seed, and cached ones are read
    back rather than measured again."""
    from retain.experiments.optimal import cached_reference

    found = bench.cells(bench.BENCHMARK_SCALES["smoke"])
    for task in ("magman", "pendulum"):
        config = next(c.run.config for c in found if c.task == task)
        scores = report.random_policy_scores(config)
        assert scores == report.random_policy_scores(config)
        assert report.random_policy_scores(config, seed=1) != scores
        planner = cached_reference(config, tmp_path, 0)
        assert scores[0] < planner.task and scores[1] < planner.generalization, task
        assert report.cached_random_scores(config, tmp_path) == scores
    held = sorted(tmp_path.glob("reference/random-*.json"))
    assert len(held) == 2
    record = json.loads(held[0].read_text())
    record["task"] = 123.0  # a cached value is what is read back
    held[0].write_text(json.dumps(record))
    configs = {c.run.config.task: c.run.config for c in found}
    assert 123.0 in [report.cached_random_scores(configs[t], tmp_path)[0] for t in configs]


# -------------------------------------------------------------------------- the smoke run


def test_smoke_files_report_and_scores(smoke):
    for name in ("benchmark.md", "benchmark.json", "job_times.csv"):
        assert (smoke / name).stat().st_size > 100, name
    for stem in ("benchmark-profiles", "benchmark-iqm"):
        for suffix in (".png", ".pdf"):
            assert (smoke / f"{stem}{suffix}").stat().st_size > 10_000, stem
    text = (smoke / "benchmark.md").read_text()
    for heading in (
        "## The paper's two directions",
        "## The same tests under the other regimes",
        "## IQM of normalized final task performance",
        "## Probability of improvement over FIFO: generalization",
        "### magman",
        "### pendulum",
    ):
        assert heading in text, heading
    # both directions under decay, and again under persistent (each its own Holm family)
    assert text.count("Holm-corrected over the 2 cells") == 4
    assert "| persistent | task |" in text and "## Collapsed trials" in text
    # FIFO + KDE's kernel, one row per regime and task; FIFO keeps none
    kernels = text.split("## Kernels")[1].split("## ")[0]
    rows = [line for line in kernels.splitlines() if line.startswith(("| magman", "| pendulum"))]
    assert len(rows) == 4 and all("| memory-1-kde | 10 |" in row for row in rows), rows
    rows = (smoke / "job_times.csv").read_text().splitlines()
    assert rows[0] == "run,trials,seconds" and len(rows) == 1 + 8
    # the learners' check: FIFO under persistent exploration per task and agent, the pendulum's
    # bar of 0.7 stated with its verdict; Magman has no bar
    check = text.split("## The learners' check")[1].split("## ")[0]
    rows = [line for line in check.splitlines() if line.startswith(("| magman", "| pendulum"))]
    assert len(rows) == 2 and rows[0].endswith("|  |  |"), rows
    assert "| 0.7 | reached |" in rows[1] or "| 0.7 | **below** |" in rows[1], rows
    # measured job seconds beside the default cost model's estimate, per group and in all
    times = text.split("## Job times")[1]
    assert "| task · agent | seconds | estimated | measured / estimated |" in times
    assert (
        sum(line.startswith(("| magman", "| pendulum", "| all")) for line in times.splitlines())
        == 3
    )
    scored = report.scores(smoke)
    for task in ("magman", "pendulum"):
        assert scored.one_source[task] == "planner"
        assert scored.zero[task]["task"] < scored.one[task]["task"]
    for key, values in scored.final.items():
        assert values["task"].shape == (2,) and np.all(np.isfinite(values["task"])), key
    record = json.loads((smoke / "benchmark.json").read_text())
    assert record["scale"] == "smoke" and record["spec"]["tasks"] == ["magman", "pendulum"]


def test_rerun_skips_finished_jobs_and_foreign_dirs_are_refused(smoke, capsys):
    stamps = {p: p.stat().st_mtime_ns for p in smoke.glob("runs/**/metrics.npz")}
    cli.main([*SMOKE, "--out", str(smoke)])
    assert "0 job(s) run, 8 already done" in capsys.readouterr().out
    assert stamps == {p: p.stat().st_mtime_ns for p in smoke.glob("runs/**/metrics.npz")}
    before = (smoke / "benchmark.json").read_bytes()
    with pytest.raises(SystemExit) as stop:
        cli.main([*SMOKE, "--out", str(smoke), "--agents", "td3"])
    assert stop.value.code == 2
    assert "holds a benchmark" in capsys.readouterr().err
    assert (smoke / "benchmark.json").read_bytes() == before


def test_report_rerenders_a_benchmark_directory(smoke, capsys):
    (smoke / "benchmark.md").unlink()
    cli.main(["report", str(smoke)])
    assert "benchmark report:" in capsys.readouterr().out
    assert "## The paper's two directions" in (smoke / "benchmark.md").read_text()


def test_an_unfinished_cell_is_named(smoke, tmp_path):
    import shutil

    copy = tmp_path / "copy"
    shutil.copytree(smoke, copy)
    victim = next(copy.glob("runs/pendulum.ddpg.decay/fifo/trials-*"))
    shutil.rmtree(victim)
    with pytest.raises(ValueError, match=r"pendulum\.ddpg\.decay/fifo holds 0 of 2 trials"):
        report.scores(copy)


@pytest.mark.slow
def test_repeated_sigkills_then_resume_match_uninterrupted(smoke, tmp_path):
    """`retain benchmark` SIGKILLed at seeded moments (tests/sigkill.py, as `retain
    reproduce`'s test), then finished: every cell equals the uninterrupted run's bit for bit,
    and the report renders."""
    out = tmp_path / "killed"
    args = [*SMOKE, "--out", str(out)]
    kills, finished = kill_repeatedly(args, out, jobs=8)
    cli.main(args)
    expected, got = train_rewards(smoke), train_rewards(out)
    assert expected.keys() == got.keys()
    for name in expected:
        np.testing.assert_array_equal(expected[name], got[name], err_msg=name)
    assert not list(out.glob("runs/**/.*")), "a staging directory was left"
    assert (out / "benchmark.md").exists()
    print(f"survived {kills} SIGKILLs; jobs finished before each: {finished}")


def test_spec_round_trips_through_the_record(smoke):
    spec, scale, seed = bench.stored_benchmark(smoke)
    assert (spec, scale, seed) == (bench.BENCHMARK_SCALES["smoke"], "smoke", 0)
    assert dataclasses.asdict(spec)["capacity"] == 100


# ------------------------------------------------------------------ the learners, the sizes


def test_tuned_cells_take_each_agents_settings_and_size_memories_by_the_run():
    spec = bench.choose("quick", learner="tuned", tasks=("magman", "pendulum"))
    found = bench.cells(spec)
    assert {c.agent for c in found} == {"td3", "sac"}
    for cell in found:
        config = cell.run.config
        episodes, steps, eval_every = spec.budget(cell.task)
        assert (config.episodes, config.steps, config.eval_every) == (episodes, steps, eval_every)
        run = episodes * steps
        share = 0.025 if cell.regime == "small-memory" else 0.1
        held = config.capacity + (config.uniform_capacity if config.memory == "dual" else 0)
        assert held == (run if cell.memory == "full" else round(share * run)), cell.run.name
        # no tuned entry for these pairs: the agent's own defaults (SB3's), not the paper's
        settings = config.learner_settings
        assert settings == type(settings)(), cell.run.name
        assert settings.batch_size == 256 and config.updates_per_episode == steps
        # the regime's schedule over the agent's own noise: TD3's Gaussian σ = 0.1
        noise = config.exploration
        stop = None if cell.regime == "persistent" else round(0.6 * episodes)
        assert (noise.schedule, noise.stop_episode) == ("linear", stop)
        if cell.agent == "td3":
            assert (noise.process, noise.sigma) == ("gaussian", 0.1)
    assert bench.memory_shares(spec, "decay") == "1/10"
    assert bench.memory_shares(spec, "small-memory") == "1/40"
    assert bench.memory_shares(bench.BENCHMARK_SCALES["quick"], "small-memory") == "1/120"


@needs_gymnax
def test_a_tuned_cell_starts_from_its_pairs_tuned_entry_with_the_tasks_budget():
    spec = bench.TUNED_SCALES["quick"]
    found = bench.cells(spec)
    td3 = next(c for c in found if (c.task, c.agent) == ("gymnax/Pendulum-v1", "td3"))
    config = td3.run.config
    assert (config.td3.gamma, config.td3.learning_starts) == (0.98, 10_000)  # the zoo's
    assert (config.episodes, config.steps) == (100, 200)
    car = next(c for c in found if (c.task, c.agent) == ("gymnax/MountainCarContinuous-v0", "sac"))
    assert (car.run.config.episodes, car.run.config.steps) == (50, 1000)
    assert car.run.config.sac.use_sde


def test_choose_sets_trials_episodes_and_capacity_and_refuses_bad_ones():
    spec = bench.choose("smoke", trials=3, episodes=8, capacity=60)
    assert (spec.trials, spec.trial_batch, spec.episodes, spec.capacity) == (3, 2, 8, 60)
    assert {c.run.config.trials for c in bench.cells(spec)} == {3}
    shared = bench.choose("smoke", capacity_fraction=0.5)
    assert {c.run.config.capacity for c in bench.cells(shared) if c.memory == "fifo"} == {120}
    with pytest.raises(ValueError, match=r"episodes \(5\) must be a multiple of eval_every \(2\)"):
        bench.choose("smoke", episodes=5)
    with pytest.raises(ValueError, match="capacity or capacity_fraction, not both"):
        bench.choose("smoke", capacity=10, capacity_fraction=0.1)
    with pytest.raises(ValueError, match=r"capacity_fraction must lie in \(0, 1\]"):
        bench.choose("smoke", capacity_fraction=1.5)
    for name, value in (("trials", 0), ("capacity", 1)):
        with pytest.raises(ValueError, match=name):
            bench.choose("smoke", **{name: value})
    with pytest.raises(ValueError, match="unknown learner 'zoo'"):
        bench.choose("smoke", learner="zoo")


def test_the_cost_model_counts_each_agents_weights():
    from retain.engine.config import TrainConfig
    from retain.experiments.cost import cost_model

    td3 = TrainConfig(task="pendulum", agent="td3")
    state, action = td3.params.state_box.dim, td3.params.action_box.dim
    actor = state * 400 + 400 * 300 + 300 * action
    critic = (state + action) * 400 + 400 * 300 + 300
    assert bench.network_weights(td3) == actor + 2 * critic
    # the paper's small update is its fixed cost; TD3's own is its products'
    paper = TrainConfig(task="pendulum", agent="ddpg")
    model = cost_model()
    assert bench.update_seconds(paper) == model.seconds_per_update["ddpg"]
    assert bench.update_seconds(td3) == pytest.approx(
        256 * (actor + 2 * critic) * model.seconds_per_row_weight["td3"]
    )
    paper_quick, tuned_quick = (
        bench.estimate_seconds(bench.choose("quick", learner=learner, tasks=("magman",)))[0]
        for learner in ("paper", "tuned")
    )
    assert tuned_quick > 5 * paper_quick


def test_a_record_written_before_the_learner_axis_is_a_paper_scale(tmp_path):
    record = json.loads(
        (Path(__file__).parents[1] / "studies/benchmark-quick/benchmark.json").read_text()
    )
    assert "learner" not in record["spec"]
    spec = bench.BenchmarkScale.from_dict(record["spec"])
    assert spec == bench.BENCHMARK_SCALES["quick"] and spec.learner == "paper"
    tuned = bench.TUNED_SCALES["quick"]
    assert bench.BenchmarkScale.from_dict(json.loads(json.dumps(tuned.to_dict()))) == tuned


@pytest.fixture(scope="module")
def tuned_smoke(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("benchmark") / "tuned"
    cli.main([*SMOKE, "--learner", "tuned", "--out", str(out)])
    return out


def test_tuned_smoke_runs_and_its_report_states_learners_and_memory_shares(tuned_smoke, capsys):
    text = (tuned_smoke / "benchmark.md").read_text()
    assert "Learners: tuned, each agent with its tuned entry" in text
    assert "| task | episodes × steps | experiences | C, decay | C, persistent |" in text
    assert "| pendulum | 4 × 40 | 160 | 40 (1/4) | 40 (1/4) |" in text
    assert "| sac | decay (C 1/4) |" in text
    spec, scale, _ = bench.stored_benchmark(tuned_smoke)
    assert (spec, scale) == (bench.TUNED_SCALES["smoke"], "smoke")
    config = bench.cells(spec)[0].run.config
    assert config.sac.batch_size == 256 and config.sac.actor_hidden == (256, 256)
    # the same directory with the paper's learners is another benchmark: refused, unchanged
    before = (tuned_smoke / "benchmark.json").read_bytes()
    with pytest.raises(SystemExit):
        cli.main([*SMOKE, "--out", str(tuned_smoke), "--tasks", "pendulum", "--agents", "sac"])
    assert "(tuned learners)" in capsys.readouterr().err
    assert (tuned_smoke / "benchmark.json").read_bytes() == before


def test_a_registered_agent_is_a_benchmark_agent_with_either_learner():
    from retain.agents import ddpg
    from retain.agents.registry import agent_names, register_agent

    if "test-bench-ddpg" not in agent_names():
        register_agent("test-bench-ddpg", lambda config: ddpg.DDPG(config.ddpg))
    for learner in ("paper", "tuned"):
        spec = bench.choose("smoke", learner=learner, agents=("test-bench-ddpg",))
        found = bench.cells(spec)
        assert found and {c.run.config.agent for c in found} == {"test-bench-ddpg"}
        assert all(".test-bench-ddpg." in c.run.name for c in found)


def test_estimate_states_every_count_lists_the_cells_and_sizes_the_output(tmp_path, capsys):
    out = tmp_path / "est"
    args = ["benchmark", "--scale", "quick", "--tasks", "magman", "pendulum", "--estimate"]
    cli.main([*args, "--out", str(out)])
    lines = capsys.readouterr().out.splitlines()
    assert "108 cells (2 tasks x 3 agents x 3 regimes x 8 memories (2 in small-memory)" in lines[0]
    assert f"results in {out}, at most " in lines[0] and "with 1 worker(s)" in lines[0]
    assert len(lines) == 1 + 6  # one line per task and agent
    assert lines[1].startswith("  magman · ddpg, 300 x 200 steps: decay (C 2,000): fifo ")
    assert "small-memory (C 500): fifo dual-b0.25" in lines[1]
    assert not out.exists()


def test_a_regime_may_run_fewer_memories_and_choosing_memories_keeps_that():
    spec = bench.choose("quick", learner="tuned", tasks=("magman",), agents=("sac",))
    by_regime = {r: [c.memory for c in bench.cells(spec) if c.regime == r] for r in spec.regimes}
    assert by_regime == {
        "decay": ["fifo", "dual-b0.25", "full"],
        "persistent": ["fifo"],
        "small-memory": ["fifo", "dual-b0.25"],
    }
    fewer = bench.choose("quick", learner="tuned", tasks=("magman",), memories=("full",))
    assert (fewer.persistent_memories, fewer.small_memories) == (("fifo",), ("fifo",))


def test_the_cost_model_is_data_and_this_machines_own_wins(tmp_path, monkeypatch):
    from retain.experiments import cost

    default = cost.read_cost_model(cost.DEFAULT_COST_MODEL)
    assert default.is_default and "default cost model" in default.describe()
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path))
    assert cost.cost_model() == default  # nothing measured here yet
    mine = dataclasses.replace(
        default, machine="my laptop", measured="today", seconds_per_step={"brax": 1.0, "other": 1.0}
    )
    path = cost.user_cost_model_path()
    path.parent.mkdir(parents=True)
    path.write_text(mine.to_toml())
    held = cost.cost_model()
    assert held.seconds_per_step == {"brax": 1.0, "other": 1.0} and not held.is_default
    assert held.describe().startswith("the cost model measured on my laptop, today")
    slower = bench.estimate_seconds(bench.choose("smoke"), model=held)[0]
    assert slower > 10 * bench.estimate_seconds(bench.choose("smoke"), model=default)[0]
    # the scheduler's figures are data too; a machine's file without them takes the default's
    assert held.stage_compile_seconds == default.stage_compile_seconds
    assert set(default.stage_compile_seconds) >= {"init", "act", "update", "evaluate", "side"}
    assert default.seconds_per_cost > 0
    path.write_text(mine.to_toml().split("[scheduler]")[0])
    assert cost.read_cost_model(path).stage_compile_seconds == default.stage_compile_seconds
    path.write_text(dataclasses.replace(mine, seconds_per_cost=1.0).to_toml())
    assert cost.read_cost_model(path).seconds_per_cost == 1.0
    path.write_text("machine = 'x'\n[seconds_per_step]\nbrax = 1.0\n")
    with pytest.raises(ValueError, match=r"cost_model.toml is not a retain cost model"):
        cost.read_cost_model(path)


def test_the_estimate_counts_no_updates_in_a_warm_up():
    spec = bench.choose("smoke", learner="tuned", regimes=("decay",), memories=("fifo",))
    (cell,) = [c for c in bench.cells(spec) if c.memory == "fifo"]
    config = cell.run.config
    run_steps = config.episodes * config.steps
    assert config.learner_settings.learning_starts == 100 < run_steps  # SAC's own warm-up
    seconds = bench.estimate_seconds(spec, model=_flat_model())[0]
    # 1 s per step and per update, nothing to compile: steps + updates after the warm-up
    assert seconds == pytest.approx(spec.trials * (run_steps + (run_steps - 100)))


def _flat_model():
    from retain.experiments.cost import DEFAULT_COST_MODEL, read_cost_model

    one = {"brax": 1.0, "other": 1.0}
    agents = {"ddpg": 1.0, "td3": 1.0, "sac": 1.0}
    return dataclasses.replace(
        read_cost_model(DEFAULT_COST_MODEL),
        seconds_per_step=one,
        seconds_per_update=agents,
        seconds_per_row_weight={k: 0.0 for k in agents},
        compile_seconds={"brax": 0.0, "other": 0.0},
        kde_factor=1.0,
    )
