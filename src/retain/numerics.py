"""The numerics fingerprint: everything that decides the floating-point bits of a result.

The same seed gives bit-identical results on the same fingerprint. XLA compiles CPU code for
the instruction set it finds (or the one ``--xla_cpu_max_isa`` caps it at), and float32
rounding differs between them: an AVX2 machine and an AVX-512 one agree to about 1e-6 per step,
which chaotic training amplifies (docs/protocol.md, "What is promised"). So a result names the
fingerprint that produced it, and a bit-for-bit comparison is made only between equal ones.

The fingerprint holds:

* ``numerics_version``: :data:`NUMERICS_VERSION`, bumped by any change of retain's own code
  that changes a result's bits on the same machine;
* ``packages``: the installed versions of :data:`NUMERIC_PACKAGES` (the part of the lock that
  decides bits), and ``locked``: whether they equal ``constraints.txt`` (None where no
  ``constraints.txt`` is found, e.g. a wheel install);
* ``xla_flags``: the ``XLA_FLAGS`` that XLA reads, ``--xla_cpu_max_isa`` excluded (it is part
  of ``isa``);
* ``arch`` and ``isa``: the CPU architecture and the instruction-set level XLA targets, e.g.
  ``x86_64`` / ``AVX512`` (the host's level, capped by ``--xla_cpu_max_isa``);
* ``cpu_features``: a hash of every feature flag of the CPU, since LLVM tunes XLA's code for
  the host CPU beyond the ISA level: ``--xla_cpu_max_isa=AVX2`` on an AVX-512 Intel CPU gives
  neither that CPU's bits nor those of an AVX2 AMD CPU (docs/protocol.md, "What is promised");
* ``cpu``: the CPU's model name, recorded for people, not compared.

:func:`match_key` is the part two fingerprints must share for bits to be comparable.
"""

from __future__ import annotations

import contextlib
import functools
import hashlib
import importlib.metadata
import json
import os
import platform
import re
from pathlib import Path
from typing import Any

__all__ = [
    "ISA_LEVELS",
    "MATCHED_FIELDS",
    "NUMERICS_VERSION",
    "NUMERIC_PACKAGES",
    "fingerprint",
    "fingerprint_id",
    "format_fingerprint",
    "host_isa",
    "machine_id",
    "match_key",
    "pinned_versions",
    "same_numerics",
    "target_isa",
]

#: Bumped by every commit that changes a result's bits on the same machine (docs/protocol.md,
#: "The numerics version"); the golden files are regenerated in that same commit.
NUMERICS_VERSION = 4

#: The distributions whose versions decide the bits: XLA and its Python front end, the array
#: library the environments' float64 paths and the statistics use, and the optimizer's code.
NUMERIC_PACKAGES = ("jax", "jaxlib", "numpy", "ml_dtypes", "optax", "scipy")

#: XLA:CPU's x86 instruction-set levels, oldest first, as ``--xla_cpu_max_isa`` names them,
#: each with the ``/proc/cpuinfo`` flags a CPU needs for it (on top of the levels before it).
ISA_LEVELS: tuple[tuple[str, tuple[str, ...]], ...] = (
    ("SSE4_2", ("sse4_2",)),
    ("AVX", ("avx",)),
    ("AVX2", ("avx2", "fma")),
    ("AVX512", ("avx512f", "avx512cd", "avx512bw", "avx512dq", "avx512vl")),
    ("AVX512_VNNI", ("avx512_vnni",)),
    ("AVX512_BF16", ("avx512_bf16",)),
    ("AMX", ("amx_tile", "amx_bf16", "amx_int8")),
    ("AMX_FP16", ("amx_fp16",)),
)
_LEVEL_NAMES = [name for name, _ in ISA_LEVELS]


@functools.cache
def _cpuinfo() -> tuple[str, frozenset[str]]:
    """The CPU's model name ("unknown" where none is found) and feature flags (empty where
    absent) from /proc/cpuinfo."""
    model, flags = "", frozenset()
    with contextlib.suppress(OSError):
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            key, _, value = line.partition(":")
            key = key.strip().lower()
            if key in ("model name", "cpu model") and not model:
                model = value.strip()
            elif key in ("flags", "features") and not flags:  # x86 / Arm
                flags = frozenset(value.split())
    return model or platform.processor() or "unknown", flags


def host_isa(flags: frozenset[str] | None = None) -> str:
    """The newest instruction-set level the CPU supports: an x86 level of :data:`ISA_LEVELS`,
    on Arm ``SVE2`` / ``SVE`` / ``NEON``, else the architecture's name."""
    flags = _cpuinfo()[1] if flags is None else flags
    arch = platform.machine().lower()
    if arch in ("aarch64", "arm64"):
        return next((n for n, f in (("SVE2", "sve2"), ("SVE", "sve")) if f in flags), "NEON")
    if arch not in ("x86_64", "amd64") or not flags:
        return arch or "unknown"
    level = "none"
    for name, needs in ISA_LEVELS:
        if not all(flag in flags for flag in needs):
            break
        level = name
    return level


def _xla_flags() -> tuple[list[str], str | None]:
    """``XLA_FLAGS`` split into (the other flags, sorted; the ``--xla_cpu_max_isa`` value)."""
    flags, max_isa = [], None
    for flag in os.environ.get("XLA_FLAGS", "").split():
        match = re.fullmatch(r"--xla_cpu_max_isa=(\S+)", flag)
        if match:
            max_isa = match.group(1).upper()
        else:
            flags.append(flag)
    return sorted(flags), max_isa


def target_isa() -> str:
    """The instruction-set level XLA compiles for: :func:`host_isa`, capped by
    ``--xla_cpu_max_isa`` in ``XLA_FLAGS`` (which XLA reads when it starts)."""
    host = host_isa()
    _, cap = _xla_flags()
    if cap in _LEVEL_NAMES and host in _LEVEL_NAMES:
        return _LEVEL_NAMES[min(_LEVEL_NAMES.index(host), _LEVEL_NAMES.index(cap))]
    return host


def _constraints_file() -> Path | None:
    """constraints.txt of the checkout retain runs from (an editable install), if any."""
    path = Path(__file__).resolve().parents[2] / "constraints.txt"
    return path if path.is_file() else None


def pinned_versions() -> dict[str, str] | None:
    """``{normalized name: version}`` of every pin in constraints.txt, None where there is none."""
    path = _constraints_file()
    if path is None:
        return None
    pinned = {}
    for line in path.read_text().splitlines():
        name, sep, version = line.partition("==")
        if sep and not line.startswith("#"):
            pinned[name.strip().lower().replace("_", "-")] = version.strip()
    return pinned


def _locked(packages: dict[str, str]) -> bool | None:
    """Whether ``packages`` are the versions constraints.txt pins (None: no constraints.txt)."""
    pinned = pinned_versions()
    if pinned is None:
        return None
    return all(pinned.get(name.replace("_", "-")) == v for name, v in packages.items())


def _features_hash(flags: frozenset[str]) -> str:
    """A short hash of a CPU's feature flags (order-free)."""
    return hashlib.sha256(" ".join(sorted(flags)).encode()).hexdigest()[:12]


def fingerprint() -> dict[str, Any]:
    """This process's numerics fingerprint (see the module): a JSON-ready dict."""
    packages = {}
    for name in NUMERIC_PACKAGES:
        with contextlib.suppress(importlib.metadata.PackageNotFoundError):
            packages[name] = importlib.metadata.version(name)
    flags, _ = _xla_flags()
    model, cpu_flags = _cpuinfo()
    return {
        "numerics_version": NUMERICS_VERSION,
        "packages": packages,
        "locked": _locked(packages),
        "xla_flags": " ".join(flags),
        "arch": platform.machine(),
        "isa": target_isa(),
        "host_isa": host_isa(cpu_flags),
        "cpu_features": _features_hash(cpu_flags),
        "cpu": model,
    }


#: The fields two fingerprints must share for their results to be comparable bit for bit.
MATCHED_FIELDS = ("numerics_version", "packages", "xla_flags", "arch", "isa", "cpu_features")


def match_key(print_: dict[str, Any]) -> dict[str, Any]:
    """The :data:`MATCHED_FIELDS` of fingerprint ``print_`` (missing ones as None)."""
    return {name: print_.get(name) for name in MATCHED_FIELDS}


def same_numerics(a: dict[str, Any] | None, b: dict[str, Any] | None) -> bool:
    """Whether two fingerprints promise the same bits (False if either is unknown)."""
    return a is not None and b is not None and match_key(a) == match_key(b)


def fingerprint_id(print_: dict[str, Any] | None = None) -> str:
    """A short name of a fingerprint's :func:`match_key`, e.g. ``n1-x86_64-AVX512-3f9c2a1b``."""
    print_ = fingerprint() if print_ is None else print_
    digest = hashlib.sha256(json.dumps(match_key(print_), sort_keys=True).encode()).hexdigest()
    version, arch, isa = (print_.get(k) for k in ("numerics_version", "arch", "isa"))
    return f"n{version}-{arch}-{isa}-{digest[:8]}"


def machine_id() -> str:
    """A directory name for this machine's compiled programs: the architecture, the target
    ISA and a hash of every CPU feature flag, so that no program compiled for one CPU's
    features is ever read on another (the compile cache: :mod:`retain.compile_cache`)."""
    return f"{platform.machine()}-{target_isa()}-{_features_hash(_cpuinfo()[1])}"


def format_fingerprint(print_: dict[str, Any] | None = None) -> str:
    """The fingerprint as a few readable lines (``retain --version``)."""
    print_ = fingerprint() if print_ is None else print_
    packages = ", ".join(f"{k} {v}" for k, v in print_["packages"].items())
    locked = {True: "= constraints.txt", False: "NOT constraints.txt", None: "no lock found"}
    return "\n".join(
        [
            f"numerics {fingerprint_id(print_)}",
            f"  numerics version {print_['numerics_version']}",
            f"  packages         {packages} ({locked[print_['locked']]})",
            f"  XLA_FLAGS        {print_['xla_flags'] or '(none)'}",
            f"  target ISA       {print_['arch']} {print_['isa']} (host {print_['host_isa']})",
            f"  CPU              {print_['cpu']} (features {print_['cpu_features']})",
        ]
    )
