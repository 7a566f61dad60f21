"""N-step windows for a retained memory: each env's pending steps, released as the n-step
transitions SB3's ``NStepReplayBuffer`` would sample, once their window is complete."""

from __future__ import annotations

import numpy as np

__all__ = ["NStepWindows"]


class NStepWindows:
    """Each env's pending transitions, released as n-step transitions once their window is full.

    A transition at step t leaves when step t + n - 1 has been added (window of n rewards) or
    when its episode ends first (termination or truncation: the window stops there), exactly
    the windows of SB3's ``NStepReplayBuffer``. Released rows: (obs, action, return, next_obs
    of the window's last step, terminated at that step, exploration of step t, window length
    k), the target's discount being γ^k.
    """

    def __init__(self, n_envs: int, n_steps: int, gamma: float) -> None:
        self.n_steps = n_steps
        self.pending: list[list[tuple[np.ndarray, ...]]] = [[] for _ in range(n_envs)]
        self.powers = (gamma ** np.arange(n_steps, dtype=np.float32)).astype(np.float32)

    def push(
        self, obs, next_obs, action, reward, terminated, done, exploration
    ) -> tuple[np.ndarray, ...]:
        """Add one step per env (rows of shape (n_envs, ...)); returns the released rows."""
        released = []
        for env, window in enumerate(self.pending):
            step = (obs[env], action[env], reward[env], next_obs[env], terminated[env])
            window.append((*step, exploration[env]))
            if done[env]:
                released += [self._release(window[i:]) for i in range(len(window))]
                window.clear()
            elif len(window) == self.n_steps:
                released.append(self._release(window))
                window.pop(0)
        if not released:
            return ()
        return tuple(np.stack(column) for column in zip(*released, strict=True))

    def _release(self, window: list[tuple[np.ndarray, ...]]) -> tuple[np.ndarray, ...]:
        k = len(window)
        rewards = np.array([step[2] for step in window], np.float32)
        # SB3's arithmetic (float32 products, then the sum) so the returns agree bit for bit.
        ret = (rewards * self.powers[:k]).sum(dtype=np.float32)
        first, last = window[0], window[-1]
        return first[0], first[1], ret, last[3], last[4], first[5], np.int32(k)

    def clear(self) -> None:
        """Drop every pending step."""
        for window in self.pending:
            window.clear()
