"""``retain rollout``: simple open-loop controllers on the Gymnasium Magman env."""

from __future__ import annotations

import dataclasses
import time
from typing import Literal

from retain.envs.magman import GENERALIZATION_STARTS
from retain.envs.open_loop import open_loop_rewards


@dataclasses.dataclass(frozen=True)
class RolloutConfig:
    """Roll out simple open-loop controllers on the Gymnasium Magman env and report rewards."""

    episodes: int = 20
    """Episodes per controller and start state."""
    n_coils: int = 3
    """Number of coils (1..4)."""
    substeps: int = 2
    """RK4 sub-steps per control period."""
    controllers: tuple[Literal["zero", "random", "hold"], ...] = ("zero", "random", "hold")
    """zero: no current; random: uniform currents each step; hold: one random current vector
    per episode."""
    seed: int = 0
    """Seed of the controllers' random currents."""

    def __post_init__(self) -> None:
        if self.episodes < 1:
            raise ValueError(f"episodes must be >= 1, got {self.episodes}")
        if not self.controllers:
            raise ValueError("controllers must name at least one controller")


def rollout(config: RolloutConfig) -> dict[str, tuple[float, float]]:
    """Mean reward per step (task start, generalization starts) for each controller, printed
    as a table."""
    began = time.perf_counter()
    results = open_loop_rewards(
        config.controllers, config.episodes, config.n_coils, config.substeps, config.seed
    )
    elapsed = time.perf_counter() - began
    print(f"\n{'controller':<12}{'task reward/step':>18}{'generalization':>16}")
    for name, (task, general) in results.items():
        print(f"{name:<12}{task:>18.3f}{general:>16.3f}")
    steps = len(config.controllers) * config.episodes * (1 + len(GENERALIZATION_STARTS)) * 200
    print(f"{steps} env steps in {elapsed:.1f} s ({steps / elapsed:,.0f} steps/s)")
    return results
