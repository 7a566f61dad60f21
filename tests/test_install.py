"""Installation and results formats: version ranges with a lock, the interpreter finder,
``python -m retain``, tidy CSV results, ``retain export``, versions in manifests."""

from __future__ import annotations

import csv
import gzip
import io
import json
import os
import subprocess
import sys
import tomllib
from pathlib import Path

import numpy as np
import pytest

import retain
from retain import cli
from retain.engine.results import read_result, tidy_columns, write_result
from retain.experiments.export import export, find_results, run_name

ROOT = Path(__file__).resolve().parents[1]


def test_dependencies_are_ranges_and_the_lock_satisfies_them():
    requirements = pytest.importorskip("packaging.requirements")
    project = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]
    assert project["requires-python"] == ">=3.11"
    locked = {}
    for line in (ROOT / "constraints.txt").read_text().splitlines():
        if line and not line.startswith("#"):
            name, _, version = line.partition("==")
            locked[name.lower().replace("_", "-")] = version
    declared = list(project["dependencies"])
    for extra in ("gymnax", "ray", "sb3", "test"):
        declared += project["optional-dependencies"][extra]
    for text in declared:
        requirement = requirements.Requirement(text)
        specifiers = {s.operator for s in requirement.specifier}
        if requirement.name != "ruff":  # the linter is pinned: its verdicts are the tests'
            assert specifiers == {">=", "<"}, f"{text} is not a range with a cap"
        name = requirement.name.lower().replace("_", "-")
        assert name in locked, f"{name} is not in constraints.txt"
        assert requirement.specifier.contains(locked[name]), f"{name}=={locked[name]} not in {text}"


def test_find_python_names_what_it_needs(tmp_path):
    finder = ROOT / ".ci" / "find-python"
    found = subprocess.run([finder], capture_output=True, text=True, check=True).stdout.strip()
    version = subprocess.run(
        [found, "-c", "import sys; print(sys.version_info[:2] >= (3, 11))"],
        capture_output=True,
        text=True,
        check=True,
    )
    assert version.stdout.strip() == "True"
    fake = tmp_path / "python3"
    fake.write_text("#!/bin/sh\necho 3.10\n")
    fake.chmod(0o755)
    refused = subprocess.run(
        [finder], capture_output=True, text=True, env={**os.environ, "PYTHON": str(fake)}
    )
    assert refused.returncode == 1
    assert "retain needs 3.11, 3.12 or 3.13" in refused.stderr


def test_python_dash_m_retain_is_the_retain_command():
    shown = subprocess.run(
        [sys.executable, "-m", "retain", "--help"], capture_output=True, text=True, check=True
    ).stdout
    for command in cli.COMMANDS:
        assert command in shown
    script = Path(sys.executable).with_name("retain")  # the console script pip installed
    version = subprocess.run([str(script), "--version"], capture_output=True, text=True, check=True)
    assert version.stdout.startswith(f"retain {retain.__version__}")


def test_results_carry_a_tidy_csv_equal_to_their_arrays_and_the_versions(tiny_result, tmp_path):
    path = write_result(tiny_result, tmp_path / "r")
    manifest = json.loads((path / "manifest.json").read_text())
    assert {"python", "jax", "jaxlib", "numpy", "optax", "gymnasium"} <= set(manifest["versions"])
    assert "metrics.csv.gz" in manifest["files"]
    rows = list(
        csv.DictReader(
            io.StringIO(gzip.decompress((path / "metrics.csv.gz").read_bytes()).decode())
        )
    )
    config = tiny_result.config
    per_trial = 3 * config.evaluations + config.episodes
    assert len(rows) == config.trials * per_trial
    task = [r for r in rows if r["metric"] == "task" and r["trial"] == "1"]
    # 9 significant digits: read back as float32, every value is exactly the stored one
    np.testing.assert_array_equal(np.float32([r["value"] for r in task]), tiny_result.task[1])
    assert [int(r["episode"]) for r in task] == list(tiny_result.eval_episodes)
    # a damaged CSV is refused like any other file of the result
    (path / "metrics.csv.gz").write_bytes(b"damaged")
    with pytest.raises(ValueError, match=r"metrics\.csv\.gz is corrupted"):
        read_result(path)


def test_export_joins_the_jobs_of_one_configuration(tiny_result, tmp_path, capsys):
    import dataclasses

    for first in (0, 2):
        job = dataclasses.replace(tiny_result, first_trial=first)
        write_result(job, tmp_path / "fifo" / f"trials-{first:03d}-{first + 2:03d}")
    write_result(tiny_result, tmp_path / "dual")
    (tmp_path / "notes.json").write_text("{}")
    assert [run_name(p, tmp_path) for p in find_results(tmp_path)] == ["dual", "fifo", "fifo"]
    cli.main(["export", str(tmp_path), "--out", str(tmp_path / "all.csv")])
    assert "written to" in capsys.readouterr().out
    rows = list(csv.DictReader((tmp_path / "all.csv").open()))
    assert set(rows[0]) == {"run", "trial", "episode", "metric", "value"}
    fifo_trials = {r["trial"] for r in rows if r["run"] == "fifo"}
    assert fifo_trials == {"0", "1", "2", "3"}
    assert len(rows) == 3 * len(tidy_columns(tiny_result)["value"])


def test_tensorboard_export_holds_every_trial_and_the_mean(tiny_result, tmp_path, capsys):
    pytest.importorskip("tensorboard", reason="the tb extra is not installed")
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    write_result(tiny_result, tmp_path / "results" / "fifo")
    cli.main(["export", str(tmp_path / "results"), "--format", "tensorboard"])
    assert "written to" in capsys.readouterr().out
    logdir = tmp_path / "results" / "tensorboard"
    trials = tiny_result.task.shape[0]
    assert sorted(p.name for p in (logdir / "fifo").iterdir()) == [
        "mean",
        *(f"trial-{t:03d}" for t in range(trials)),
    ]

    def scalars(run: str, tag: str) -> tuple[np.ndarray, np.ndarray]:
        events = EventAccumulator(str(logdir / "fifo" / run))
        events.Reload()
        values = events.Scalars(tag)
        return np.array([v.step for v in values]), np.array([v.value for v in values])

    for trial in range(trials):
        steps, values = scalars(f"trial-{trial:03d}", "task")
        np.testing.assert_array_equal(steps, tiny_result.eval_episodes)
        np.testing.assert_array_equal(values, tiny_result.task[trial])
        steps, values = scalars(f"trial-{trial:03d}", "train_reward")
        np.testing.assert_array_equal(values, tiny_result.train_reward[trial])
    steps, values = scalars("mean", "generalization")
    np.testing.assert_allclose(values, tiny_result.generalization.mean(axis=0), rtol=1e-6)


def test_export_refuses_what_it_cannot_do_and_writes_nothing(tmp_path, capsys):
    with pytest.raises(ValueError, match="holds no retain results"):
        export(tmp_path)
    with pytest.raises(ValueError, match="not a directory"):
        export(tmp_path / "missing")
    with pytest.raises(ValueError, match="format must be"):
        export(tmp_path, "xlsx")
    try:
        import tensorboard  # noqa: F401
    except ImportError:
        with pytest.raises(ValueError, match=r"retain\[tb\]"):
            export(tmp_path, "tensorboard")
    try:
        import pandas  # noqa: F401
        import pyarrow  # noqa: F401
    except ImportError:
        with pytest.raises(SystemExit) as exit_info:
            cli.main(["export", str(tmp_path), "--format", "parquet"])
        assert exit_info.value.code == 2
        assert "needs pandas and pyarrow" in capsys.readouterr().err
    assert list(tmp_path.iterdir()) == []
