"""The settings every built-in actor-critic has: networks, optimizers, discount, target rate,
batches, the update ratio and the warm-up.

Each agent owns a config class that extends :class:`LearnerConfig` with its own defaults and
options (:class:`~retain.agents.ddpg.DDPGConfig`: the 2016 paper's settings;
:class:`~retain.agents.td3.TD3Config`, :class:`~retain.agents.sac.SACConfig`: their papers'
and Stable-Baselines3's). The defaults here are the paper's, which DDPG keeps;
:func:`paper_settings` gives any agent's config with them, the learner the 2016-settings
benchmark ran every agent with.
"""

from __future__ import annotations

import dataclasses
from typing import Any, Literal, TypeVar

from retain._checks import require_int, require_number, require_positive

__all__ = [
    "LEARNER_FIELDS",
    "LearnerConfig",
    "SB3LearnerConfig",
    "paper_settings",
    "updates_per_episode",
]


@dataclasses.dataclass(frozen=True)
class LearnerConfig:
    """Networks, Adam learning rates, γ, τ, batches, updates and warm-up of an actor-critic.

    Defaults: the 2016 paper's DDPG (docs/protocol.md, "The learner")."""

    actor_hidden: tuple[int, ...] = (50, 50)
    """Hidden layer sizes of the actor (ReLU)."""
    critic_state_hidden: int | None = 50
    """Size of the critic's state-only first layer (ReLU) before the action joins (DDPG's
    critic); None: the action joins at the critic's input, (s, a) -> critic_hidden (the TD3
    and SAC papers' critic)."""
    critic_hidden: tuple[int, ...] = (50, 20)
    """Hidden layer sizes of the critic after the action joins (ReLU)."""
    actor_lr: float = 1e-4
    """Adam learning rate of the actor."""
    critic_lr: float = 1e-3
    """Adam learning rate of the critic."""
    gamma: float = 0.95
    """Discount factor γ."""
    tau: float = 0.01
    """Target network tracking rate τ (eq. 3-4), applied after every target step."""
    batch_size: int = 16
    """Mini-batch size."""
    updates_per_episode: int | None = 100
    """Gradient steps after every episode; None: one per environment step of the episode
    (SB3's train_freq=1, gradient_steps=1)."""
    learning_starts: int = 0
    """Warm-up: a trial's first this many environment steps take uniformly random actions, and
    no gradient step is taken until that many experiences were collected (SB3's
    learning_starts)."""
    last_layer_init: Literal["small", "fan_in"] = "small"
    """Initialization of each network's output layer: small = U(±3e-3) as in the DDPG paper;
    fan_in = U(±1/√fan_in) like every other layer (Torch's default: SB3's, the authors')."""

    def __post_init__(self) -> None:
        if self.last_layer_init not in ("small", "fan_in"):
            raise ValueError(
                f"last_layer_init must be 'small' or 'fan_in', got {self.last_layer_init!r}"
            )
        for name in ("actor_hidden", "critic_hidden"):
            sizes = getattr(self, name)
            if not isinstance(sizes, tuple) or not sizes:
                raise ValueError(f"{name} must be a non-empty tuple of ints >= 1, got {sizes!r}")
            for size in sizes:
                require_int(f"each of {name}", size, 1)
        if self.critic_state_hidden is not None:
            require_int("critic_state_hidden", self.critic_state_hidden, 1)
        if self.updates_per_episode is not None:
            require_int("updates_per_episode", self.updates_per_episode, 1)
        require_int("batch_size", self.batch_size, 1)
        require_int("learning_starts", self.learning_starts, 0)
        require_positive("actor_lr", self.actor_lr)
        require_positive("critic_lr", self.critic_lr)
        require_number("gamma", self.gamma, 0.0, 1.0, open_high=True)
        require_number("tau", self.tau, 0.0, 1.0, open_low=True)


@dataclasses.dataclass(frozen=True)
class SB3LearnerConfig(LearnerConfig):
    """Stable-Baselines3 2.x's off-policy defaults, which its TD3 and SAC share: the action at
    the critic's input, γ 0.99, τ 0.005, batch 256, one gradient step per environment step
    after 100 warm-up steps, Torch's fan-in init on every layer."""

    critic_state_hidden: int | None = None
    gamma: float = 0.99
    tau: float = 0.005
    batch_size: int = 256
    updates_per_episode: int | None = None
    learning_starts: int = 100
    last_layer_init: Literal["small", "fan_in"] = "fan_in"


#: The names of :class:`LearnerConfig`'s fields, which every built-in agent's config has.
LEARNER_FIELDS: tuple[str, ...] = tuple(f.name for f in dataclasses.fields(LearnerConfig))

Config = TypeVar("Config", bound=LearnerConfig)


def paper_settings(kind: type[Config], **options: Any) -> Config:
    """A ``kind`` config with the 2016 paper's learner settings (:class:`LearnerConfig`'s
    defaults) and the agent's own ``options`` (its defaults where not given)."""
    paper = {name: getattr(LearnerConfig(), name) for name in LEARNER_FIELDS}
    return kind(**{**paper, **options})


def updates_per_episode(config: LearnerConfig, steps: int) -> int:
    """Gradient steps after an episode of ``steps`` environment steps."""
    return steps if config.updates_per_episode is None else config.updates_per_episode
