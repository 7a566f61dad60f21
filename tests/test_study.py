"""`retain study`: study files, refusals before any work, runs, report, resume, workers."""

from __future__ import annotations

import dataclasses
import itertools
import json
import re
import shutil
from pathlib import Path

import jax.numpy as jnp
import numpy as np
import pytest

from retain import cli
from retain.engine.driver import run
from retain.envs import magman
from retain.envs.magman import MagmanParams
from retain.envs.planner import GridConfig, MPCConfig, dp_values, reference
from retain.experiments import stats
from retain.experiments import study as studies
from retain.experiments.study_report import decide
from retain.experiments.sweep import collect

TOML = """
name = "tiny"
methods = ["fifo", "dual-b0.25"]
[variants.default]
[variants.reward]
reward_scale = 0.1
"""


def write(tmp_path: Path, text: str, suffix: str = ".toml") -> Path:
    path = tmp_path / f"study{suffix}"
    path.write_text(text)
    return path


@pytest.fixture(scope="module")
def tiny(tmp_path_factory) -> Path:
    folder = tmp_path_factory.mktemp("study")
    out = folder / "out"
    source = write(folder, TOML)
    cli.main(["study", str(source), "--scale", "smoke", "--out", str(out), "--no-progress"])
    return out


def test_study_file_formats():
    toml = studies.study_from_dict(
        {"name": "x", "variants": {"a": {}, "b": {"exploration": {"decay": 0.99}}}}
    )
    assert [v.name for v in toml.variants] == ["a", "b"]
    assert toml.variants[1].as_dict() == {"exploration.decay": 0.99}
    assert [m.name for m in toml.methods] == list(studies.DEFAULT_METHODS)
    custom = studies.study_from_dict(
        {"variants": {"a": {}}, "methods": {"mine": {"memory": "kde", "capacity": 500}}}
    )
    assert custom.methods[0].as_dict() == {"capacity": 500, "memory": "kde"}
    builtin = studies.load_study("open-choices")
    assert len(builtin.variants) == 2 + len(studies.FACTORS)
    assert builtin.variants[0].name == "default" and builtin.variants[-1].name == "authors-code"


@pytest.mark.parametrize(
    ("text", "match"),
    [
        ("[variants.a]\ncoil_orgin = 0.0\n", "variant 'a': unknown config field 'coil_orgin'"),
        ('[variants.a.exploration]\nprocess = "levy"\n', "variant 'a'.*exploration process"),
        ('methods = ["fifo", "lifo"]\n[variants.a]\n', "unknown method 'lifo'"),
        ('colour = "red"\n[variants.a]\n', r"unknown study key\(s\) \['colour'\]"),
        ('name = "x"\n', "needs a non-empty \\[variants\\] table"),
        ('[variants."a b"]\n', "file-safe"),
        ("[variants.a]\nseed = 3\n", "set by the scale or --seed"),
        ("[variants.a]\ncapacity = -5\n", "variant 'a'.*capacity"),
        ('[methods.m]\nmemory = "lifo"\n[variants.a]\n', "method 'm'.*unknown memory kind"),
        ("[variants.a\n", "not a valid study file"),
    ],
)
def test_bad_study_files_are_refused_before_any_work(tmp_path, capsys, text, match):
    out = tmp_path / "out"
    with pytest.raises(SystemExit) as stop:
        cli.main(["study", str(write(tmp_path, text)), "--scale", "smoke", "--out", str(out)])
    assert stop.value.code == 2
    assert re.search(match, capsys.readouterr().err)
    assert not out.exists()


def test_unknown_study_variant_or_method_selection_is_refused(tmp_path, capsys):
    for extra, match in (
        (["--variants", "nope"], "unknown variant"),
        (["--methods", "lifo"], "unknown method"),
    ):
        with pytest.raises(SystemExit):
            cli.main(["study", "open-choices", "--scale", "smoke", "--out", str(tmp_path), *extra])
        assert match in capsys.readouterr().err
    assert not (tmp_path / "study.json").exists()


def test_tiny_study_runs_and_reports(tiny):
    record = json.loads((tiny / "study.json").read_text())
    assert record["scale"] == "smoke" and record["study"]["name"] == "tiny"
    report = (tiny / "study.md").read_text()
    assert "| variant | FIFO degrades | β=0.25 beats FIFO |" in report
    assert re.search(r"\| default \| (\*\*yes\*\*|no) \(p = [0-9.e-]+\) \|", report)
    assert re.search(r"\| reward \| (\*\*yes\*\*|no) \(p = ", report)
    for name in ("study-claims.png", "study-curves.png", "study-claims.pdf"):
        assert (tiny / name).stat().st_size > 5_000, name
    results, claims, references = decide(tiny)
    assert set(results) == {"default", "reward"}
    assert results["reward"]["fifo"].config.reward_scale == 0.1
    assert {c.key for c in claims["default"]} == {"FIFO degrades", "β=0.25 beats FIFO"}
    # the reward scale changes learning, never the units of the reported performance
    assert not np.array_equal(results["default"]["fifo"].task, results["reward"]["fifo"].task)
    assert np.all(results["reward"]["fifo"].task < 0)
    collapsed = stats.collapsed(results["default"]["fifo"].task)
    assert f"{collapsed.sum()}/{len(collapsed)}" in report
    assert references["default"].task > references["default"].zero_task


def test_rerun_resumes_and_other_scale_is_refused(tiny, tmp_path, capsys):
    source = write(tmp_path, TOML)
    cli.main(["study", str(source), "--scale", "smoke", "--out", str(tiny), "--no-progress"])
    assert "0 job(s) run, 4 already done" in capsys.readouterr().out
    with pytest.raises(SystemExit):
        cli.main(["study", str(source), "--scale", "screen", "--out", str(tiny), "--no-progress"])
    assert "holds study 'tiny' at scale 'smoke'" in capsys.readouterr().err


def test_an_extended_cell_keeps_its_trials_and_adds_new_seeds(tiny, tmp_path, capsys):
    out = tmp_path / "extended"
    shutil.copytree(tiny, out)
    source = write(tmp_path, TOML)
    base = ["study", str(source), "--scale", "smoke", "--out", str(out), "--no-progress"]
    cli.main([*base, "--extend", "default/fifo", "--trials", "4"])
    assert "1 job(s) run, 4 already done" in capsys.readouterr().out
    held = json.loads((out / "study.json").read_text())["study"]
    assert held["trials"] == {"default/fifo": 4}
    results, _, _ = decide(out)
    fifo, stored = results["default"]["fifo"], collect_smoke(tiny)
    assert fifo.task.shape[0] == 4 and results["reward"]["fifo"].task.shape[0] == 2
    np.testing.assert_array_equal(fifo.task[:2], stored.task)  # the stored trials are kept
    assert not np.array_equal(fifo.task[2:], stored.task)  # the added ones are new seeds
    # the added trials are those a 4-trial run trains from the start: trial i's key is the
    # i-th of the seed's split whatever the count
    again = run(fifo.config, progress=False, trials=(2, 4))
    np.testing.assert_array_equal(again.task, fifo.task[2:])
    assert "2 trials (4 in default/fifo: new seeds)" in (out / "study.md").read_text()
    cli.main(base)  # a rerun without --extend keeps the extension
    assert "0 job(s) run, 5 already done" in capsys.readouterr().out
    assert json.loads((out / "study.json").read_text())["study"]["trials"] == {"default/fifo": 4}
    for extra, match in (
        (["--extend", "default/lifo", "--trials", "4"], "unknown cell 'default/lifo'"),
        (["--extend", "default/fifo", "--trials", "1"], "fewer than the smoke scale's 2"),
        (["--extend", "default/fifo"], "--extend CELL... and --trials N go together"),
    ):
        with pytest.raises(SystemExit):
            cli.main([*base, *extra])
        assert match in capsys.readouterr().err


def collect_smoke(out: Path):
    """The default variant's FIFO of a smoke study directory, as stored."""
    study, scale, seed = studies.stored_study(out)
    cell = next(r for v, m, r in studies.runs(study, scale, seed) if r.name == "default/fifo")
    return collect(cell, out)


def test_kernel_width_shares_fifo_and_refuses_a_width_no_method_reads():
    study = studies.load_study("kernel-width")
    assert [v.name for v in study.variants] == ["c1", "c3", "c10", "c30", "auto"]
    cells = studies.runs(study, "smoke")
    fifo = {r.name for v, m, r in cells if m.name == "fifo"}
    assert fifo == {"c1/fifo"}  # FIFO reads no kernel: one run, read by every variant
    assert next(r for v, m, r in cells if m.name == "fifo").config.kde_c == 10.0
    widths = {v.name: r.config.kde_c for v, m, r in cells if m.name == "dual-b0.25"}
    assert widths == {"c1": 1.0, "c3": 3.0, "c10": 10.0, "c30": 30.0, "auto": "auto"}
    jobs = studies.plan(study, "smoke")
    assert len(jobs) == len({job.path(Path(".")) for job in jobs}) == 11
    only_fifo = studies.select(study, methods=("fifo",))
    with pytest.raises(ValueError, match=r"variant 'c1': no method .* reads 'kde_c'"):
        studies.runs(only_fifo, "smoke")


def test_collapse_criterion():
    steady = np.tile(np.linspace(-3, -0.5, 50), (2, 1))
    falling = np.concatenate([np.linspace(-3, -0.3, 40), np.full(10, -1.0)])
    small_dip = np.concatenate([np.linspace(-3, -0.3, 40), np.full(10, -0.7)])
    flags = stats.collapsed(np.stack([*steady, falling, small_dip]))
    assert flags.tolist() == [False, False, True, False]


def test_reference_is_reproducible_and_beats_zero_current():
    grid = GridConfig(31, 31, levels=3)
    cheap = MPCConfig(4, 16, 4, 2, steps=30, policy_levels=3, grid=grid)
    first, again = reference(config=cheap, seed=1), reference(config=cheap, seed=1)
    assert first.per_start == again.per_start
    assert first.task > first.zero_task and first.generalization > first.zero_generalization
    # no CEM search (smoke scale): the grid policy alone, reproducible, better than no current
    grid_only = dataclasses.replace(cheap, iterations=0)
    coarse = reference(config=grid_only, seed=1)
    assert coarse.per_start == reference(config=grid_only, seed=2).per_start  # no randomness
    assert coarse.task > coarse.zero_task and coarse.per_start != first.per_start
    with pytest.raises(ValueError, match="MPC iterations"):
        MPCConfig(iterations=-1)
    with pytest.raises(ValueError, match="elites"):
        MPCConfig(population=4, elites=8)
    with pytest.raises(ValueError, match="grid y_points"):
        GridConfig(y_points=1)


def test_dynamic_programming_backup_is_exact_on_the_grid():
    """With one step left, V(s) is the best reward over the action set, at every grid point."""
    params, grid = MagmanParams(), GridConfig(9, 7, levels=3)
    values = np.asarray(dp_values(params, grid, steps=1))
    assert values.shape == (2, 9, 7) and np.all(values[1] == 0)
    ys = np.linspace(params.y_min, params.y_max, 9)
    vs = np.linspace(-grid.v_max, grid.v_max, 7)
    levels = (0.0, 0.3, 0.6)
    for i in (0, 4, 8):
        for j in (0, 3, 6):
            state = jnp.asarray([ys[i], vs[j]], jnp.float32)
            best = max(
                float(magman.performance(params, magman.step(params, state, jnp.asarray(a))))
                for a in itertools.product(levels, repeat=3)
            )
            assert values[0, i, j] == pytest.approx(best, abs=1e-5)


@pytest.mark.slow
def test_open_choices_smoke_every_variant_two_workers_match_one_process(tmp_path):
    """`retain study open-choices --scale smoke` with the two methods its claims compare (FIFO
    and FIFO + KDE; the third default method, hypothetical experiences, decides neither), every
    variant, in two worker processes: the report decides every claim for every variant, and
    cells give exactly what a direct run in this process gives."""
    out = tmp_path / "open"
    methods = ("fifo", "dual-b0.25")
    command = ["study", "open-choices", "--scale", "smoke", "--methods", *methods]
    cli.main([*command, "--workers", "2", "--out", str(out)])
    report = (out / "study.md").read_text()
    study = studies.select(studies.open_choices(), methods)
    claims = report.split("## Claims per variant")[1].split("##")[0]
    for variant in study.variants:
        row = next(line for line in claims.splitlines() if line.startswith(f"| {variant.name} |"))
        verdicts = row.strip("|").split("|")[1:]
        assert len(verdicts) == 2 and all(re.search(r"(yes|no) \(p = ", v) for v in verdicts), row
    cells = studies.runs(study, "smoke")
    assert len(cells) == 28 and len(list(out.glob("runs/*/*/*/metrics.npz"))) == 28
    *_, r = cells[-1]  # authors-code/dual: every factor changed, two memories
    direct = run(r.config, progress=False)
    np.testing.assert_array_equal(collect(r, out).task, direct.task, err_msg=r.name)


def test_train_profile_gives_defaults_and_explicit_flags_win(monkeypatch):
    seen = {}
    monkeypatch.setitem(
        cli.COMMANDS, "train", (cli.TrainCommand, lambda command: seen.update(c=command))
    )
    cli.main(["train", "--profile", "authors-code", "--reward-scale", "1.0"])
    config = cli.train_config(seen["c"])
    assert config.coil_origin == 0.0 and config.exploration.process == "random_walk"
    assert not config.replacement and config.ddpg.last_layer_init == "fan_in"
    assert config.reward_scale == 1.0  # given explicitly: wins over the profile's 0.1
    cli.main(["train", "--reward-scale", "0.5"])
    config = cli.train_config(seen["c"])
    assert config.coil_origin == 0.025 and config.reward_scale == 0.5
