"""A tqdm progress bar for SB3's ``learn`` (SB3's own ``progress_bar=True`` needs ``rich``)."""

from __future__ import annotations

from stable_baselines3.common.callbacks import BaseCallback
from tqdm import tqdm


class Progress(BaseCallback):
    """Steps done, steps/s and the mean return of the last training episodes (exploring, so
    below what the greedy policy scores at the end), updated every 100 steps."""

    def __init__(self, total: int, every: int = 100) -> None:
        super().__init__()
        self.total, self.every = total, every

    def _on_training_start(self) -> None:
        self.bar = tqdm(total=self.total, desc="steps", unit="step")

    def _on_step(self) -> bool:
        if self.n_calls % self.every == 0:
            self.bar.update(self.every)
            episodes = self.model.ep_info_buffer
            if episodes:
                mean = sum(e["r"] for e in episodes) / len(episodes)
                self.bar.set_postfix(return_while_exploring=f"{mean:.1f}")
        return True

    def _on_training_end(self) -> None:
        self.bar.update(self.n_calls % self.every)
        self.bar.close()
