"""The memory file: a versioned, checksummed npz of a memory's arrays and a JSON header.

:meth:`ReplayMemory.save <retain.memory.replay.ReplayMemory.save>` writes one and
:meth:`~retain.memory.replay.ReplayMemory.load` reads it; this module is only the format: the
header says what memory the arrays belong to (sizes, policies, seed), ``sha256`` covers every
array's name, dtype, shape and bytes, and a file of another format or version, damaged or
half-written, is refused with ``ValueError`` naming it.
"""

from __future__ import annotations

import hashlib
import io
import json
from typing import Any

import numpy as np

from retain.persist import check_record

__all__ = ["FILE_FORMAT", "FILE_VERSION", "Arrays", "decode", "digest", "encode"]

#: A memory's arrays by name.
Arrays = dict[str, np.ndarray]

FILE_FORMAT = "retain.ReplayMemory"
FILE_VERSION = 1


def digest(arrays: Arrays) -> str:
    """SHA-256 over each array's name, dtype, shape and bytes, in name order (hex)."""
    hashed = hashlib.sha256()
    for name in sorted(arrays):
        array = np.ascontiguousarray(arrays[name])
        hashed.update(f"{name}|{array.dtype.str}|{array.shape}|".encode())
        hashed.update(array.tobytes())
    return hashed.hexdigest()


def encode(header: dict[str, Any], arrays: Arrays) -> bytes:
    """The bytes of a memory file holding ``arrays`` under ``header`` (JSON-able), with the
    format, version and checksum added."""
    meta = {"format": FILE_FORMAT, "version": FILE_VERSION, **header, "sha256": digest(arrays)}
    buffer = io.BytesIO()
    np.savez(buffer, meta=np.array(json.dumps(meta)), **arrays)
    return buffer.getvalue()


def decode(payload: bytes, source: str = "the data") -> tuple[dict[str, Any], Arrays]:
    """(header, arrays) of a memory file's bytes; ValueError naming ``source`` if it is not a
    readable memory file, of another format or version, or its checksum does not match."""
    try:
        with np.load(io.BytesIO(payload), allow_pickle=False) as data:
            meta = json.loads(str(data["meta"]))
            arrays = {name: data[name] for name in data.files if name != "meta"}
    except (OSError, ValueError, KeyError, EOFError) as error:
        raise ValueError(f"{source} is not a readable retain memory file: {error}") from error
    except Exception as error:  # zipfile.BadZipFile and friends: a damaged file
        raise ValueError(f"{source} is damaged: {error}") from error
    check_record(meta, source, FILE_FORMAT, FILE_VERSION, "memory file")
    if meta.get("sha256") != digest(arrays):
        raise ValueError(f"{source} is corrupted: its checksum does not match its contents")
    return meta, arrays
