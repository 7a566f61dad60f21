"""Training engine: ``train(config, key)`` for one trial, vmapped over trials, and its driver."""

from retain.engine.config import TrainConfig
from retain.engine.profiles import PROFILES, Factor, apply_overrides, profile_config
from retain.engine.run import RunResult, read_result, run, write_result
from retain.engine.train import Metrics, train, train_trials

__all__ = [
    "PROFILES",
    "Factor",
    "Metrics",
    "RunResult",
    "TrainConfig",
    "apply_overrides",
    "profile_config",
    "read_result",
    "run",
    "train",
    "train_trials",
    "write_result",
]
