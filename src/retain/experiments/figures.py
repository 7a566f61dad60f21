"""The paper's experiments (docs/protocol.md, "Memories and experiments"): which configurations
each figure needs, at three scales.

A *run* is one named :class:`~retain.engine.config.TrainConfig`; a figure is a tuple of runs.
Runs shared by two figures (FIFO is α = 0 of Fig. 3 and the baseline of Fig. 5) are trained once.

Scales:
    paper: the paper's protocol, 30 trials x 2000 episodes, ε = 0.998^k.
    quick: the same configurations, 10 trials x 300 episodes, the decay compressed so that ε
           still reaches 0.05 three quarters of the way through (<= 15 minutes on 2 cores).
    smoke: 2 trials x 6 episodes of 40 steps, for tests (<= 1 minute of training).
"""

from __future__ import annotations

import dataclasses
from typing import Literal

from retain.agents.ddpg import DDPGConfig
from retain.engine.config import TrainConfig
from retain.engine.exploration import ExplorationConfig
from retain.engine.profiles import profile_config

Scale = Literal["smoke", "quick", "paper"]
Figure = Literal["fig3", "fig4", "fig5"]
FIGURES: tuple[str, ...] = ("fig3", "fig4", "fig5")
SCALES: tuple[str, ...] = ("smoke", "quick", "paper")


@dataclasses.dataclass(frozen=True)
class Run:
    """One configuration of an experiment: a file-safe name, a legend label, its config."""

    name: str
    label: str
    config: TrainConfig


@dataclasses.dataclass(frozen=True)
class ScaleSpec:
    """How big every run of a scale is: of the paper's figures, of a study, of the selection
    table."""

    trials: int
    episodes: int
    eval_every: int
    trial_batch: int
    """Trials per job: a job's results are written (and resumed) as one unit."""
    steps: int = 200
    updates_per_episode: int = 100
    capacity: int = 2000
    """Experiences in each memory (the paper's 2,000; the 2018 selection table's 10,000)."""

    def base(self, seed: int) -> TrainConfig:
        """The default config at this scale; exploration decays to 0.05 at 75% of training."""
        decay = 0.998 if self.episodes == 2000 else 0.05 ** (1.0 / (0.75 * self.episodes))
        return TrainConfig(
            capacity=self.capacity,
            trials=self.trials,
            episodes=self.episodes,
            eval_every=self.eval_every,
            steps=self.steps,
            seed=seed,
            ddpg=DDPGConfig(updates_per_episode=self.updates_per_episode),
            exploration=ExplorationConfig(decay=decay),
        )


SCALE_SPECS: dict[str, ScaleSpec] = {
    "paper": ScaleSpec(trials=30, episodes=2000, eval_every=20, trial_batch=10),
    "quick": ScaleSpec(trials=10, episodes=300, eval_every=10, trial_batch=10),
    "smoke": ScaleSpec(
        trials=2, episodes=6, eval_every=2, trial_batch=2, steps=40, updates_per_episode=10
    ),
}


def runs(figure: str, scale: str, seed: int = 0, profile: str = "paper-text") -> tuple[Run, ...]:
    """The runs ``figure`` needs at ``scale``, under ``profile`` (docs/protocol.md)."""
    if figure not in FIGURES:
        raise ValueError(f"unknown figure {figure!r}; choose from {FIGURES} or 'all'")
    if scale not in SCALE_SPECS:
        raise ValueError(f"unknown scale {scale!r}; choose from {SCALES}")
    base = profile_config(SCALE_SPECS[scale].base(seed), profile)
    with_ = lambda **changes: dataclasses.replace(base, **changes)  # noqa: E731
    fifo = Run("fifo", "FIFO", base)
    if figure == "fig3":
        return (
            Run("fifo", "FIFO (α = 0)", base),
            Run("hypothetical-a0.5", "α = 0.5", with_(memory="hypothetical", alpha=0.5)),
            Run("hypothetical-a1", "α = 1", with_(memory="hypothetical", alpha=1.0)),
        )
    if figure == "fig4":
        return (Run("fig4-passive", "FIFO learner, passive memories", with_(passive=True)),)
    return (
        fifo,
        Run("tde", "TDE", with_(memory="tde")),
        Run("dual-b0.25", "FIFO + KDE, β = 0.25", with_(memory="dual", beta=0.25)),
        Run("dual-b0.5", "FIFO + KDE, β = 0.5", with_(memory="dual", beta=0.5)),
        Run("dual-b0.75", "FIFO + KDE, β = 0.75", with_(memory="dual", beta=0.75)),
        Run("fifo-4000", "FIFO, 4000 (same total memory)", with_(capacity=4000)),
    )


def figures(which: str) -> tuple[str, ...]:
    """The figures that ``which`` ("fig3", "fig4", "fig5" or "all") names."""
    if which == "all":
        return FIGURES
    if which not in FIGURES:
        raise ValueError(f"unknown figure {which!r}; choose from {FIGURES} or 'all'")
    return (which,)


def all_runs(which: str, scale: str, seed: int = 0, profile: str = "paper-text") -> tuple[Run, ...]:
    """Every distinct run the named figures need, each once, in a stable order."""
    seen: dict[str, Run] = {}
    for figure in figures(which):
        for run in runs(figure, scale, seed, profile):
            if run.name in seen and seen[run.name].config != run.config:
                raise AssertionError(f"run {run.name} defined twice differently")
            seen.setdefault(run.name, run)
    return tuple(seen.values())
