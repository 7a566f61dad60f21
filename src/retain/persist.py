"""Crash-safe persistence, the one path every file of retain goes through.

* :func:`write_atomic` writes a file: a temporary sibling, fsync'd, renamed over the target,
  then the directory fsync'd, so a reader sees the old file or the new one, never half of one.
* :func:`write_atomic_dir` does the same for a directory of files (a results directory).
* :func:`read_checked` reads a JSON record and refuses one of another format or version;
  :func:`check_record` does the same for a record already decoded (e.g. inside an npz).
* :func:`sha256` is the checksum that manifests and memory files carry.

Temporary files and directories are named ``.NAME.tmp-PID``; one left by a killed writer is
removed by the next write to the same place (or :func:`remove_stale_staging`).
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

__all__ = [
    "check_record",
    "fsync_directory",
    "pid_alive",
    "read_checked",
    "remove_stale_staging",
    "sha256",
    "write_atomic",
    "write_atomic_dir",
    "write_json",
]


def pid_alive(pid: int) -> bool:
    """Whether process ``pid`` exists (one of another user's counts as alive)."""
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def fsync_directory(folder: Path) -> None:
    """Make a rename in ``folder`` durable (POSIX: fsync the directory itself)."""
    try:
        handle = os.open(folder, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(handle)
    except OSError:
        pass
    finally:
        os.close(handle)


def sha256(data: bytes) -> str:
    """Hex SHA-256 of ``data``."""
    return hashlib.sha256(data).hexdigest()


def remove_stale_staging(folder: str | os.PathLike) -> list[Path]:
    """Delete the temporaries (``.NAME.tmp-PID``) and retired copies (``.NAME.old-PID``) that
    killed writers left in ``folder``; those of live processes are kept. Returns what went."""
    removed = []
    folder = Path(folder)
    if not folder.is_dir():
        return removed
    for path in folder.glob(".*.*-*"):
        kind, _, pid = path.name.rpartition("-")
        if kind.endswith((".tmp", ".old")) and pid.isdigit() and not pid_alive(int(pid)):
            if path.is_dir():
                shutil.rmtree(path, ignore_errors=True)
            else:
                path.unlink(missing_ok=True)
            removed.append(path)
    return removed


def _fsync_file(path: Path, payload: bytes) -> None:
    with open(path, "wb") as handle:
        handle.write(payload)
        handle.flush()
        os.fsync(handle.fileno())


def write_atomic(path: str | os.PathLike, payload: bytes) -> Path:
    """Write ``payload`` to ``path`` atomically and durably (fsync file + directory)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    remove_stale_staging(path.parent)
    temporary = path.with_name(f".{path.name}.tmp-{os.getpid()}")
    try:
        _fsync_file(temporary, payload)
        os.replace(temporary, path)
        fsync_directory(path.parent)
    finally:
        if temporary.exists():
            temporary.unlink()
    return path


def write_json(path: str | os.PathLike, record: Any) -> Path:
    """:func:`write_atomic` of ``record`` as indented JSON."""
    return write_atomic(path, json.dumps(record, indent=2).encode())


def write_atomic_dir(path: str | os.PathLike, files: Mapping[str, bytes]) -> Path:
    """Write the directory ``path`` holding ``files`` (name -> bytes; a name may be a relative
    path such as ``"a/b.txt"``) atomically, replacing an old one: staged in a sibling, every
    file and directory fsync'd, renamed into place, parent fsync'd."""
    out = Path(path)
    out.parent.mkdir(parents=True, exist_ok=True)
    remove_stale_staging(out.parent)
    staging = out.with_name(f".{out.name}.tmp-{os.getpid()}")
    if staging.exists():
        shutil.rmtree(staging)
    staging.mkdir()
    try:
        for name, data in files.items():  # a name may hold "/": a file in a subdirectory
            (staging / name).parent.mkdir(parents=True, exist_ok=True)
            _fsync_file(staging / name, data)
        for directory in sorted({(staging / name).parent for name in files}, reverse=True):
            fsync_directory(directory)
        fsync_directory(staging)
        if out.exists():
            retired = out.with_name(f".{out.name}.old-{os.getpid()}")
            os.replace(out, retired)
            os.replace(staging, out)
            shutil.rmtree(retired)
        else:
            os.replace(staging, out)
        fsync_directory(out.parent)
    finally:
        if staging.exists():
            shutil.rmtree(staging)
    return out


def check_record(
    record: Any,
    source: str,
    format: str,
    version: int,
    what: str,
    valid: Callable[[dict], bool] | None = None,
) -> dict:
    """``record`` if it is a dict of this ``format`` and ``version`` (a record without a
    version is version 1: written before versions were recorded) that ``valid`` accepts;
    otherwise ValueError naming ``source`` and what is wrong."""
    if not isinstance(record, dict) or record.get("format") != format:
        found = record.get("format") if isinstance(record, dict) else None
        raise ValueError(f"{source} is not a retain {what} (format {found!r}, not {format!r})")
    if record.get("version", 1) != version:
        raise ValueError(
            f"{source} has {what} format version {record.get('version')!r}; "
            f"this retain reads version {version}"
        )
    if valid is not None and not valid(record):
        raise ValueError(f"{source} is not a valid retain {what}: its fields are damaged")
    return record


def read_checked(
    path: str | os.PathLike,
    format: str,
    version: int,
    what: str,
    valid: Callable[[dict], bool] | None = None,
) -> dict:
    """The JSON record at ``path``, checked by :func:`check_record`; ValueError if it is
    missing, unreadable, not JSON, or not a valid record of this format and version."""
    path = Path(path)
    try:
        text = path.read_text()
    except OSError as error:
        raise ValueError(
            f"{path.parent} holds no retain {what} (no readable {path.name}: {error})"
        ) from error
    try:
        record = json.loads(text)
    except ValueError as error:
        raise ValueError(f"{path} is damaged (not JSON: {error})") from error
    return check_record(record, str(path), format, version, what, valid)
