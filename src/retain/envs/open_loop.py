"""Simple open-loop controllers on the Gymnasium Magman env: what a policy that ignores the
state scores (``retain rollout``)."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from tqdm.auto import tqdm

from retain.envs.magman import GENERALIZATION_STARTS, TASK_START, MagmanEnv

__all__ = ["CONTROLLERS", "open_loop_rewards"]

#: zero: no current; random: uniform currents each step; hold: one random current vector per
#: episode.
CONTROLLERS = ("zero", "random", "hold")


def open_loop_rewards(
    controllers: Sequence[str] = CONTROLLERS,
    episodes: int = 20,
    n_coils: int = 3,
    substeps: int = 2,
    seed: int = 0,
    progress: bool = True,
) -> dict[str, tuple[float, float]]:
    """Each controller's mean reward per step from the task start and over the generalization
    starts, ``episodes`` episodes from each, its random currents from ``seed``. ValueError for
    an unknown controller."""
    unknown = [name for name in controllers if name not in CONTROLLERS]
    if unknown:
        raise ValueError(f"unknown controller(s) {unknown}; choose from {list(CONTROLLERS)}")
    env = MagmanEnv(n_coils=n_coils, substeps=substeps)
    rng = np.random.default_rng(seed)
    starts = [TASK_START, *GENERALIZATION_STARTS]
    results: dict[str, tuple[float, float]] = {}
    total = len(controllers) * episodes * len(starts)
    with tqdm(total=total, desc="rollout", unit="episode", disable=not progress) as bar:
        for name in controllers:
            per_start = np.zeros(len(starts))
            for _ in range(episodes):
                held = rng.uniform(0.0, 0.6, n_coils)
                for k, start in enumerate(starts):
                    env.reset(options={"state": start})
                    rewards, truncated = [], False
                    while not truncated:
                        if name == "zero":
                            action = np.zeros(n_coils)
                        elif name == "random":
                            action = rng.uniform(0.0, 0.6, n_coils)
                        else:
                            action = held
                        _, reward, _, truncated, _ = env.step(action)
                        rewards.append(reward)
                    per_start[k] += np.mean(rewards) / episodes
                    bar.update()
            results[name] = (float(per_start[0]), float(per_start[1:].mean()))
    return results
