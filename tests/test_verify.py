"""`retain verify DIR`: bit-exact on the fingerprint that made a directory, statistical on any
other, exit code 1 where a job disagrees and 2 where only a verdict moved, the stored
directory never written."""

from __future__ import annotations

import dataclasses
import json
import shutil
from pathlib import Path

import numpy as np
import pytest

from retain import cli
from retain.engine.results import read_result, write_result
from retain.experiments import sweep
from retain.experiments.verify import NUMERICS_FILE, sample_jobs, verify
from retain.numerics import fingerprint


@pytest.fixture(scope="module")
def stored(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("verify") / "fig5"
    cli.main(["reproduce", "fig5", "--scale", "smoke", "--out", str(out), "--no-progress"])
    return out


def _snapshot(folder: Path) -> dict[str, bytes]:
    return {str(p.relative_to(folder)): p.read_bytes() for p in folder.rglob("*") if p.is_file()}


def _other_cpu(folder: Path) -> None:
    """Make every job's manifest say another CPU made it (the checksums cover the files a
    manifest lists, not the manifest)."""
    for manifest in folder.glob("runs/*/*/manifest.json"):
        record = json.loads(manifest.read_text())
        record["numerics"] = dict(record["numerics"], isa="AVX2", cpu_features="0" * 12)
        manifest.write_text(json.dumps(record))


def test_the_same_numerics_give_identical_jobs_and_verdicts(stored, capsys):
    before = _snapshot(stored)
    cli.main(["verify", str(stored), "--jobs", "2", "--no-progress"])
    out = capsys.readouterr().out
    rows = [line for line in out.splitlines() if " bit-exact " in line]
    assert len(rows) == 2 and all(line.endswith("identical") for line in rows), out
    assert "3 of 3 verdicts unchanged" in out and out.rstrip().splitlines()[-1].startswith("agrees")
    assert _snapshot(stored) == before  # the stored directory was not written


def test_a_changed_job_on_the_same_numerics_is_a_disagreement(stored, tmp_path, capsys):
    copy = tmp_path / "copy"
    shutil.copytree(stored, copy)
    job = sample_jobs(sweep.plan("fig5", "smoke"), 1)[0]
    result = read_result(job.path(copy))
    nudged = dataclasses.replace(result, train_reward=result.train_reward + np.float32(1e-3))
    write_result(nudged, job.path(copy))
    with pytest.raises(SystemExit) as exit_:
        cli.main(["verify", str(copy), "--jobs", "1", "--no-progress"])
    assert exit_.value.code == 1
    out = capsys.readouterr().out
    assert "DIFFERS (same numerics)" in out and out.rstrip().splitlines()[-1].startswith(
        "DISAGREES"
    )


def test_another_cpu_is_compared_by_distribution(stored, tmp_path):
    copy = tmp_path / "copy"
    shutil.copytree(stored, copy)
    _other_cpu(copy)
    found = verify(copy, jobs=2, progress=False)
    assert [check.mode for check in found.checks] == ["statistical", "statistical"]
    assert found.agrees and all(check.identical for check in found.checks)
    assert "AVX2" in found.stored_numerics


def test_another_cpu_with_a_shifted_configuration_disagrees(stored, tmp_path):
    """A stored configuration 1.0 better on the task than what this machine trains (smoke
    trials spread by ~0.005): the Welch test finds it."""
    copy = tmp_path / "copy"
    shutil.copytree(stored, copy)
    _other_cpu(copy)
    job = sample_jobs(sweep.plan("fig5", "smoke"), 1)[0]
    for path in job.path(copy).parent.glob("trials-*"):
        result = read_result(path)
        shifted = dataclasses.replace(result, task=result.task + np.float32(1.0))
        write_result(shifted, path)
    _other_cpu(copy)  # write_result recorded this machine's fingerprint again
    found = verify(copy, jobs=1, progress=False)
    (check,) = found.checks
    assert check.mode == "statistical" and not check.agrees and check.p_values["task"] < 0.025
    assert not found.agrees


def test_a_directory_that_records_its_fingerprint_is_read_for_old_manifests(stored, tmp_path):
    """Results written before manifests held a fingerprint (studies) name it in
    numerics.json; without either, no bits are promised."""
    copy = tmp_path / "copy"
    shutil.copytree(stored, copy)
    for manifest in copy.glob("runs/*/*/manifest.json"):
        record = json.loads(manifest.read_text())
        del record["numerics"]
        manifest.write_text(json.dumps(record))
    assert verify(copy, jobs=1, progress=False).checks[0].mode == "statistical"
    (copy / NUMERICS_FILE).write_text(json.dumps({"fingerprint": fingerprint()}))
    assert verify(copy, jobs=1, progress=False).checks[0].mode == "bit-exact"


def test_verify_refuses_what_it_cannot_check(stored, tmp_path):
    with pytest.raises(ValueError, match=r"neither a reproduction .* nor a benchmark"):
        verify(tmp_path, progress=False)
    copy = tmp_path / "copy"
    shutil.copytree(stored, copy)
    shutil.rmtree(next(copy.glob("runs/*/trials-*")))
    with pytest.raises(ValueError, match="lacks 1 of its 6 jobs"):
        verify(copy, progress=False)
    with pytest.raises(ValueError, match="jobs must be >= 1"):
        verify(stored, jobs=0, progress=False)


def test_jobs_are_drawn_from_as_many_configurations_as_possible():
    jobs = sweep.plan("fig5", "paper")  # 6 configurations x 3 jobs
    chosen = sample_jobs(jobs, 6, seed=1)
    assert len({job.run.name for job in chosen}) == 6
    assert sample_jobs(jobs, 6, seed=1) == chosen
    assert len({job.run.name for job in sample_jobs(jobs, 12, seed=2)}) == 6
    assert len(set(sample_jobs(jobs, 40))) == len(jobs)


def _flipped(claim):
    """The claim with every test's p moved to the other side of 0.05."""
    p = 0.5 if claim.supported else 0.001
    return dataclasses.replace(
        claim, tests=tuple(dataclasses.replace(t, p_value=p) for t in claim.tests)
    )


def test_a_verdict_that_moves_while_every_job_agrees_is_told_from_a_job_that_differs(
    stored, monkeypatch, capsys
):
    """Two failures, two exit codes: 2 where only a verdict moved, 1 where this
    machine's trials differ (whatever the verdicts do)."""
    found = verify(stored, jobs=1, progress=False)
    assert found.outcome == "agrees"
    where, before, after = found.claims[0]
    moved = dataclasses.replace(found, claims=[(where, before, _flipped(after))])
    assert moved.outcome == "verdict moved" and not moved.agrees
    assert "a verdict near its threshold moved with the re-run trials" in moved.table()
    check = dataclasses.replace(found.checks[0], agrees=False)
    differs = dataclasses.replace(moved, checks=[check])
    assert differs.outcome == "differs"
    assert "this machine's trials differ" in differs.table()
    import retain.experiments.verify as verify_module

    for found_here, code in ((moved, 2), (differs, 1)):
        monkeypatch.setattr(verify_module, "verify", lambda *a, _f=found_here, **k: _f)
        with pytest.raises(SystemExit) as exit_:
            cli.main(["verify", str(stored), "--jobs", "1", "--no-progress"])
        assert exit_.value.code == code
    capsys.readouterr()
