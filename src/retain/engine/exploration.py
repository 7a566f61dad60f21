"""Exploration as the engine applies it to deterministic-policy agents (DDPG, TD3): a noise
process n_t in normalized action units, scaled per episode by ε_k, added to the policy's
action and clipped: a_t = clip(π(s_t) + ε_k n_t, -1, 1). A stochastic-policy agent (SAC) reads
ε_k only, as the scale of its own sampling (see :mod:`retain.agents.sac`).

Every constant and its source: docs/protocol.md, "Exploration".
"""

from __future__ import annotations

import dataclasses
import math
from typing import Literal, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from retain._checks import refuse_ignored, require_int, require_number

Array = jax.Array
F32 = jnp.float32

__all__ = ["EXPLORATION_READ_WHEN", "ExplorationConfig", "Schedule", "scheduled_scale"]


class Schedule(NamedTuple):
    """An :class:`ExplorationConfig`'s schedule of ε_k as values (scalars; float32 but
    ``linear``): a program that takes it as an input serves every schedule
    (:meth:`ExplorationConfig.schedule_values`)."""

    linear: Array  # bool: linear, else exponential
    epsilon0: Array
    decay: Array
    slope: Array
    floor: Array
    stop: Array  # ε = 0 from this episode on (inf: never)


def scheduled_scale(schedule: Schedule, episode: Array) -> Array:
    """ε_k at episode k (0-based; float32) under ``schedule``, whether its values are a
    program's inputs or constants built in (:meth:`ExplorationConfig.scale`): the same bits
    either way (tested)."""
    k = jnp.asarray(episode, F32)
    exponential = schedule.epsilon0 * jnp.power(schedule.decay, k)
    linear = jnp.maximum(schedule.floor, schedule.epsilon0 - schedule.slope * k)
    epsilon = jnp.where(schedule.linear, linear, exponential)
    return jnp.where(k >= schedule.stop, 0.0, epsilon).astype(F32)


def _ou(config: ExplorationConfig) -> bool:
    return config.process == "ou"


def _ou_or_gaussian(config: ExplorationConfig) -> bool:
    return config.process in ("ou", "gaussian")


def _walk(config: ExplorationConfig) -> bool:
    return config.process == "random_walk"


def _exponential(config: ExplorationConfig) -> bool:
    return config.schedule == "exponential"


def _linear(config: ExplorationConfig) -> bool:
    return config.schedule == "linear"


#: Which process or schedule reads each of their parameters: one set away from its default
#: where it is never read is refused (the run would be another experiment than asked for).
EXPLORATION_READ_WHEN = {
    "theta": ("process='ou'", _ou),
    "sigma": ("process='ou' or 'gaussian'", _ou_or_gaussian),
    "dt": ("process='ou'", _ou),
    "walk_decay": ("process='random_walk'", _walk),
    "walk_scale": ("process='random_walk'", _walk),
    "decay": ("schedule='exponential'", _exponential),
    "slope": ("schedule='linear'", _linear),
    "floor": ("schedule='linear'", _linear),
}


@dataclasses.dataclass(frozen=True)
class ExplorationConfig:
    """Exploration noise in normalized action units and its per-episode scale ε_k.

    The action taken is clip(π(s) + ε_k n_t, -1, 1). Defaults: the paper text (OU noise reset
    every episode, ε_k = 0.998^k); ``process="random_walk"`` and ``schedule="linear"`` are the
    authors' code (docs/protocol.md, open choices).
    """

    process: Literal["ou", "random_walk", "gaussian"] = "ou"
    """ou: Ornstein-Uhlenbeck n ← n - θ n dt + σ √dt ξ, reset to 0 at every episode start.
    random_walk: n ← clip(n - walk_decay n + walk_scale ξ, -1, 1), carried across episodes
    (never reset), as in the authors' code. gaussian: n = σ ξ, independent every step (TD3's
    exploration, with σ = 0.1 there). Deterministic-policy agents only (DDPG, TD3); SAC
    samples from its own policy and reads ε_k alone."""
    theta: float = 0.15
    """OU mean reversion rate θ."""
    sigma: float = 0.2
    """ou, gaussian: noise scale σ."""
    dt: float = 1.0
    """OU time step."""
    walk_decay: float = 0.00514
    """random_walk only: pull towards 0 per step."""
    walk_scale: float = 0.3
    """random_walk only: scale of the Gaussian increment per step."""
    schedule: Literal["exponential", "linear"] = "exponential"
    """exponential: ε_k = ε_0 λ^k. linear: ε_k = max(floor, ε_0 - slope k) (authors' code:
    slope 0.0018, floor 0.1, reached at episode 500)."""
    epsilon0: float = 1.0
    """Noise scale ε_0 at episode 0."""
    decay: float = 0.998
    """exponential only: per-episode decay λ (0.998: ε ≈ 0.05 by episode 1500)."""
    slope: float = 0.0018
    """linear only: decrease of ε per episode."""
    floor: float = 0.1
    """linear only: the smallest ε."""
    stop_episode: int | None = None
    """If set, ε = 0 from this episode on (exploration ends: the policy acts deterministically)."""

    def __post_init__(self) -> None:
        if self.process not in ("ou", "random_walk", "gaussian"):
            raise ValueError(
                "exploration process must be 'ou', 'random_walk' or 'gaussian', got "
                f"{self.process!r}"
            )
        if self.schedule not in ("exponential", "linear"):
            raise ValueError(
                f"exploration schedule must be 'exponential' or 'linear', got {self.schedule!r}"
            )
        for name in ("theta", "sigma", "dt", "epsilon0", "walk_scale", "slope", "floor"):
            require_number(f"exploration {name}", getattr(self, name), 0.0)
        require_number("exploration walk_decay", self.walk_decay, 0.0, 1.0)
        require_number("exploration decay", self.decay, 0.0, 1.0, open_low=True)
        if self.stop_episode is not None:
            require_int("exploration stop_episode", self.stop_episode, 0)
        choice = f"exploration process={self.process!r}, schedule={self.schedule!r}"
        refuse_ignored(self, EXPLORATION_READ_WHEN, choice)

    def scale(self, episode: Array) -> Array:
        """ε_k at episode k (0-based; float32): :func:`scheduled_scale` of
        :meth:`schedule_values`, built into the program as constants."""
        return scheduled_scale(self.schedule_values(), episode)

    def schedule_values(self) -> Schedule:
        """ε_k's schedule as values, for a program that takes it as an input
        (:func:`scheduled_scale`, the same ε_k as :meth:`scale`)."""
        stop = math.inf if self.stop_episode is None else float(self.stop_episode)
        return Schedule(
            linear=np.bool_(self.schedule == "linear"),
            epsilon0=np.float32(self.epsilon0),
            decay=np.float32(self.decay),
            slope=np.float32(self.slope),
            floor=np.float32(self.floor),
            stop=np.float32(stop),
        )

    def start(self, noise: Array) -> Array:
        """The noise at the start of an episode, given the last episode's final noise: 0 for OU
        (reset) and for Gaussian noise (it has no memory), unchanged for the random walk.
        Shape (A,) -> (A,)."""
        return noise if self.process == "random_walk" else jnp.zeros_like(noise)

    def step(self, noise: Array, key: Array) -> Array:
        """Next noise value. Shape (A,) -> (A,)."""
        xi = jax.random.normal(key, noise.shape, F32)
        if self.process == "random_walk":
            return jnp.clip(noise - self.walk_decay * noise + self.walk_scale * xi, -1.0, 1.0)
        if self.process == "gaussian":
            return self.sigma * xi
        return noise - self.theta * noise * self.dt + self.sigma * math.sqrt(self.dt) * xi
