"""JSON descriptions of policies (frozen dataclasses with a ``name``), for save/load and configs."""

from __future__ import annotations

import dataclasses
from typing import Any


def to_spec(policy: Any) -> dict[str, Any]:
    """``{"name": policy.name, **fields}``."""
    return {"name": policy.name, **dataclasses.asdict(policy)}


def from_spec(spec: dict[str, Any], registry: dict[str, type], what: str) -> Any:
    """Inverse of :func:`to_spec` over ``registry``; ValueError on an unknown name or field."""
    spec = dict(spec)
    name = spec.pop("name", None)
    if name not in registry:
        raise ValueError(f"unknown {what} {name!r}; known: {sorted(registry)}")
    try:
        return registry[name](**spec)
    except TypeError as error:
        raise ValueError(f"bad fields for {what} {name!r}: {error}") from error
