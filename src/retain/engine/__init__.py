"""Training engine: ``train(config, key)`` for one trial, vmapped over trials, and its driver.

Modules: :mod:`~retain.engine.config` (``TrainConfig`` and the named memory layouts),
:mod:`~retain.engine.training` (the pure functions: ``train``, ``block``, ``init_trial``, ...),
:mod:`~retain.engine.driver` (``run``: progress, trial batches), :mod:`~retain.engine.results`
(results directories), :mod:`~retain.engine.profiles` (the open choices as profiles),
:mod:`~retain.engine.tuned` (tuned settings per task and agent).
"""

from retain.engine.config import MEMORY_PRESETS, TrainConfig, paper_learner
from retain.engine.driver import run
from retain.engine.profiles import PROFILES, Factor, apply_overrides, profile_config
from retain.engine.results import RunResult, read_result, write_result
from retain.engine.training import Metrics, train, train_trials
from retain.engine.tuned import tuned_config

__all__ = [
    "MEMORY_PRESETS",
    "PROFILES",
    "Factor",
    "Metrics",
    "RunResult",
    "TrainConfig",
    "apply_overrides",
    "paper_learner",
    "profile_config",
    "read_result",
    "run",
    "train",
    "train_trials",
    "tuned_config",
    "write_result",
]
