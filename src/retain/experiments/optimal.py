"""The near-optimal reference of each experiment, computed once per simulator and cached.

Reports normalize every score by it; the figures draw it dashed. A directory keeps one
``reference/<digest>.json`` per (simulator, MPC settings, episode length, seed), written
atomically, so re-rendering a report costs nothing.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import os
from pathlib import Path

from retain.engine.config import TrainConfig
from retain.envs.planner import PENDULUM_MPC, GridConfig, MPCConfig, ReferenceResult, reference
from retain.envs.task import ControlTask
from retain.persist import read_checked, write_json

REFERENCE_FORMAT = "retain.reference"
REFERENCE_VERSION = 1

#: Cheap settings for smoke-scale runs (tests): a coarse grid and its lookahead policy alone
#: (no CEM search, which would double the compile time of each reference).
SMOKE_MPC = MPCConfig(
    horizon=5, population=64, elites=8, iterations=0, grid=GridConfig(41, 41, levels=3)
)


def _cheap(config: TrainConfig) -> bool:
    """Episodes shorter than the paper's 200 steps: smoke-scale runs, for tests."""
    return config.steps < 200


def mpc_for(config: TrainConfig) -> MPCConfig:
    """MPC settings for ``config``'s task and evaluation episodes (cheap ones below 200
    steps)."""
    pendulum = config.task == "pendulum"
    if not _cheap(config):
        base = PENDULUM_MPC if pendulum else MPCConfig()
    else:
        grid = dataclasses.replace(SMOKE_MPC.grid, v_max=PENDULUM_MPC.grid.v_max)
        base = dataclasses.replace(SMOKE_MPC, grid=grid) if pendulum else SMOKE_MPC
    return dataclasses.replace(base, steps=config.steps)


def _reference_params(config: TrainConfig) -> ControlTask:
    params = config.params
    if config.task == "magman":
        # the reference plans and scores eq. 10 on the dynamics: the learner's reward shaping
        # (scale, rail penalty) changes neither, so variants that differ only there share it
        params = dataclasses.replace(params, reward_scale=1.0, rail_penalty=0.0)
    return params


def _reference_key(config: TrainConfig, seed: int) -> str:
    params, mpc = _reference_params(config), mpc_for(config)
    return json.dumps(
        {"params": dataclasses.asdict(params), "mpc": dataclasses.asdict(mpc), "seed": seed},
        sort_keys=True,
    )


def _path_of(key: str, out: str | os.PathLike) -> Path:
    return Path(out) / "reference" / f"{hashlib.sha256(key.encode()).hexdigest()[:16]}.json"


def reference_path(config: TrainConfig, out: str | os.PathLike, seed: int = 0) -> Path:
    """Where :func:`cached_reference` keeps the reference for ``config``'s simulator."""
    return _path_of(_reference_key(config, seed), out)


def cached_reference(config: TrainConfig, out: str | os.PathLike, seed: int = 0) -> ReferenceResult:
    """The reference for ``config``'s simulator, from ``out/reference/`` or computed and stored."""
    key = _reference_key(config, seed)
    path = _path_of(key, out)
    try:
        held = read_checked(path, REFERENCE_FORMAT, REFERENCE_VERSION, "reference")
        if held.get("key") == key:
            return ReferenceResult(
                **{**held["result"], "per_start": tuple(held["result"]["per_start"])}
            )
    except (ValueError, TypeError, KeyError):
        pass  # absent or damaged: compute it again
    # cheap settings: compiling is most of the work, so compile for less (planner.reference)
    result = reference(_reference_params(config), mpc_for(config), seed, _cheap(config))
    record = {
        "format": REFERENCE_FORMAT,
        "version": REFERENCE_VERSION,
        "key": key,
        "result": result._asdict(),
    }
    write_json(path, record)
    return result
