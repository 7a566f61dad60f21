"""``retain info``: the version, the numerics fingerprint and the compile cache."""

from __future__ import annotations

import dataclasses


@dataclasses.dataclass(frozen=True)
class InfoCommand:
    """Print retain's version, the numerics fingerprint (what decides a result's bits) and the
    compile cache in use."""


def info(command: InfoCommand | None = None) -> None:
    """Run ``retain info`` (also ``retain --version``)."""
    import retain
    from retain.compile_cache import compile_cache_dir
    from retain.numerics import format_fingerprint, machine_id

    print(f"retain {retain.__version__}")
    print(format_fingerprint())
    cache = compile_cache_dir()
    print(f"compile cache    {'off' if cache is None else cache / machine_id()}")
