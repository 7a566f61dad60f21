"""A full disk or an unwritable folder: refused before any training with one line naming the
path, the free and the needed bytes (exit code 1); a write that fails anyway loses nothing
and leaves nothing half-written; a sweep keeps every finished job and redoes only the rest."""

from __future__ import annotations

import errno
import os
from pathlib import Path

import numpy as np
import pytest

from retain import cli, persist
from retain.engine import driver
from retain.engine.results import estimate_result_bytes, read_result
from retain.experiments import sweep
from retain.persist import OutputError, require_room, write_atomic

TRAIN = ["train", "--trials", "2", "--episodes", "2", "--eval-every", "1", "--steps", "5"]


class _Stat:
    """An ``os.statvfs`` result with ``free`` bytes available."""

    def __init__(self, free: int) -> None:
        self.f_frsize, self.f_bavail = 4096, free // 4096


def _full_disk(monkeypatch, free: int = 8192) -> None:
    monkeypatch.setattr(persist.os, "statvfs", lambda path: _Stat(free))


def _no_training(monkeypatch) -> None:
    def refuse(*args, **kwargs):
        raise AssertionError("trained although the output was refused")

    monkeypatch.setattr(driver, "run", refuse)


def _one_line_exit_1(capsys, call) -> str:
    with pytest.raises(SystemExit) as exit_:
        call()
    assert exit_.value.code == 1
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "Traceback" not in err, err
    return err


def test_train_on_a_full_disk_is_refused_before_training(monkeypatch, capsys, tmp_path):
    _full_disk(monkeypatch)
    _no_training(monkeypatch)
    out = tmp_path / "run"
    err = _one_line_exit_1(capsys, lambda: cli.main([*TRAIN, "--no-progress", "--out", str(out)]))
    what = "the results and the run's checkpoint"
    assert err.startswith(f"retain train: not enough disk space for {what} at {out}: ")
    assert "8.0 KiB free" in err and "KiB needed" in err
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize("kind", ["unwritable", "a file"])
def test_train_into_an_unwritable_place_is_refused_before_training(
    kind, monkeypatch, capsys, tmp_path
):
    _no_training(monkeypatch)
    if kind == "unwritable":  # root ignores permission bits: fake the kernel's answer

        def denied(**kwargs):
            raise OSError(errno.EACCES, os.strerror(errno.EACCES))

        monkeypatch.setattr(persist.tempfile, "TemporaryFile", denied)
        out, expected = tmp_path / "run", "is not writable (Permission denied)"
    else:
        (tmp_path / "a-file").write_text("")
        out, expected = tmp_path / "a-file" / "run", "is a file, not a folder"
    err = _one_line_exit_1(capsys, lambda: cli.main([*TRAIN, "--no-progress", "--out", str(out)]))
    what = "the results and the run's checkpoint"
    assert err.startswith(f"retain train: cannot write {what} to {out}: ") and expected in err


def test_a_write_that_fails_for_space_loses_nothing_and_leaves_nothing_half_written(
    monkeypatch, capsys, tmp_path
):
    """The disk fills during training: the target holds nothing (no staging either), and the
    trained result is kept in the temporary directory, whose path the one line gives."""
    monkeypatch.setenv("TMPDIR", str(tmp_path / "tmp"))
    (tmp_path / "tmp").mkdir()
    out = tmp_path / "disk" / "run"
    write = persist._fsync_file

    def full_under_disk(path: Path, payload: bytes) -> None:
        if (tmp_path / "disk") in path.parents and path.name == "metrics.npz":
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
        write(path, payload)

    monkeypatch.setattr(persist, "_fsync_file", full_under_disk)
    monkeypatch.setattr(persist.tempfile, "tempdir", None)  # re-read TMPDIR
    err = _one_line_exit_1(capsys, lambda: cli.main([*TRAIN, "--no-progress", "--out", str(out)]))
    assert err.startswith(f"retain train: cannot write {out}: No space left on device")
    assert "nothing was written there" in err
    assert list((tmp_path / "disk").iterdir()) == []  # no result, no staging directory
    kept = Path(err.split("was written to ")[1].split(" instead")[0])
    assert kept.is_relative_to(tmp_path / "tmp")
    result = read_result(kept)
    assert result.task.shape == (2, 3) and np.isfinite(result.task).all()


def test_write_atomic_keeps_the_old_file_when_the_disk_is_full(monkeypatch, tmp_path):
    target = tmp_path / "record.json"
    target.write_text("old")

    def full(path, payload):
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))

    monkeypatch.setattr(persist, "_fsync_file", full)
    with pytest.raises(OutputError, match=f"cannot write {target}: No space left on device"):
        write_atomic(target, b"new")
    assert target.read_text() == "old"
    assert [p.name for p in tmp_path.iterdir()] == ["record.json"]


def test_other_write_errors_are_not_disguised(monkeypatch, tmp_path):
    def broken(path, payload):
        raise OSError(errno.EIO, os.strerror(errno.EIO))

    monkeypatch.setattr(persist, "_fsync_file", broken)
    with pytest.raises(OSError) as error:
        write_atomic(tmp_path / "x", b"")
    assert not isinstance(error.value, OutputError) and error.value.errno == errno.EIO


def test_room_is_measured_where_the_folder_would_be_made(tmp_path):
    deep = tmp_path / "a" / "b" / "c"
    require_room(deep, 1)  # checks tmp_path's file system, creates nothing
    assert list(tmp_path.iterdir()) == []
    with pytest.raises(OutputError, match=r"not enough disk space .* needed"):
        require_room(deep, 2**62)


def test_the_estimate_bounds_what_a_result_takes(tiny_result, tmp_path):
    from retain.engine.results import write_result

    out = write_result(tiny_result, tmp_path / "r")
    used = sum(path.stat().st_size for path in out.iterdir())
    assert used <= estimate_result_bytes(tiny_result.config)


def test_a_sweep_on_a_filling_disk_keeps_its_finished_jobs_and_redoes_only_the_rest(
    monkeypatch, capsys, tmp_path
):
    out = tmp_path / "smoke"
    jobs = sweep.plan("fig5", "smoke")
    written = []
    write = persist._fsync_file

    def fills_after_two_jobs(path: Path, payload: bytes) -> None:
        if path.name == "metrics.npz":
            if len(written) == 2:
                raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
            written.append(path)
        write(path, payload)

    monkeypatch.setattr(persist, "_fsync_file", fills_after_two_jobs)
    args = ["reproduce", "fig5", "--scale", "smoke", "--out", str(out), "--no-progress"]
    err = _one_line_exit_1(capsys, lambda: cli.main(args))
    assert err.startswith("retain reproduce: cannot write ") and "No space left" in err
    finished = [job for job in jobs if sweep.is_done(job, out)]
    assert len(finished) == 2
    before = {job.path(out): (job.path(out) / "metrics.npz").read_bytes() for job in finished}
    monkeypatch.setattr(persist, "_fsync_file", write)  # room again
    done = sweep.execute("fig5", "smoke", out, progress=False)
    assert (done["done"], done["ran"]) == (2, len(jobs) - 2)
    assert before == {path: (path / "metrics.npz").read_bytes() for path in before}


def test_reproduce_study_optimal_and_export_refuse_a_full_disk(
    monkeypatch, capsys, tiny_result, tmp_path
):
    from retain.engine.results import write_result

    write_result(tiny_result, tmp_path / "results" / "run")
    _full_disk(monkeypatch, free=0)
    _no_training(monkeypatch)
    monkeypatch.setattr(sweep, "run", driver.run)
    quiet = "--no-progress"
    calls = {
        "reproduce": ["reproduce", "fig5", "--scale", "smoke", "--out", f"{tmp_path}/r", quiet],
        "study": ["study", "--scale", "smoke", "--out", str(tmp_path / "s"), quiet],
        "optimal": ["optimal", "--out", str(tmp_path / "o" / "ref.json")],
        "export": ["export", str(tmp_path / "results")],
    }
    for command, args in calls.items():
        err = _one_line_exit_1(capsys, lambda args=args: cli.main(args))
        assert err.startswith(f"retain {command}: not enough disk space for "), err
        assert "0 B free" in err and "needed" in err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["results"]
    assert sorted(p.name for p in (tmp_path / "results").iterdir()) == ["run"]
