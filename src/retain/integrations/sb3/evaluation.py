"""Greedy evaluation of an SB3 model (anything with ``predict``), and Magman's: the paper's
reward per step from a start state, and the KDE bounds its buffers need (Magman's velocity is
unbounded in its observation space)."""

from __future__ import annotations

from typing import Any

import numpy as np

from retain._checks import require_int
from retain.box import Box
from retain.envs.magman import TASK_START, MagmanEnv, MagmanParams

__all__ = ["greedy_return", "greedy_reward_per_step", "magman_kde_bounds"]


def greedy_return(model: Any, env: Any, episodes: int = 5, seed: int = 100) -> float:
    """Mean return of ``episodes`` greedy episodes of ``model`` (via ``model.predict``) on the
    Gymnasium env ``env``, reset with seeds ``seed``, ``seed + 1``, ..."""
    require_int("episodes", episodes, 1)
    returns = []
    for episode in range(episodes):
        obs, _ = env.reset(seed=seed + episode)
        done, total = False, 0.0
        while not done:
            action, _ = model.predict(obs, deterministic=True)
            obs, reward, terminated, truncated, _ = env.step(action)
            total, done = total + float(reward), terminated or truncated
        returns.append(total)
    return float(np.mean(returns))


def greedy_reward_per_step(
    model: Any, start: tuple[float, float] = TASK_START, env: MagmanEnv | None = None
) -> float:
    """Mean reward per step of one greedy Magman episode (200 steps by default) from ``start``
    (y, ẏ): the paper's evaluation (Sec. IV) of an SB3 model, read through ``model.predict``."""
    env = MagmanEnv() if env is None else env
    obs, _ = env.reset(options={"state": start})
    total, steps, done = 0.0, 0, False
    while not done:
        action, _ = model.predict(obs, deterministic=True)
        obs, reward, terminated, truncated, _ = env.step(action)
        total, steps, done = total + float(reward), steps + 1, terminated or truncated
    return total / steps


def magman_kde_bounds(params: MagmanParams | None = None) -> dict[str, tuple[float, ...]]:
    """``low``/``high`` for Magman: its state normalization box, then SB3's [-1, 1] actions.

    Magman's velocity is unbounded in its observation space, so its buffers need these:
    ``replay_buffer_kwargs=dict(**magman_kde_bounds(), beta=0.25)``.
    """
    params = MagmanParams() if params is None else params
    box = params.state_box + Box((-1.0,) * params.n_coils, (1.0,) * params.n_coils)
    return {"low": box.low, "high": box.high}
