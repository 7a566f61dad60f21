"""The KDE's state-action box from SB3's spaces: the observation space's bounds, then SB3's
scaled [-1, 1] actions; :class:`~retain.memory.retention.RunningKDE` where the observations are
unbounded and no bounds are given."""

from __future__ import annotations

from typing import Any, Literal

import numpy as np
from gymnasium import spaces

from retain.box import Box
from retain.memory.retention import KDE, RunningKDE

__all__ = ["flat_dims", "kde_box", "kde_retention"]


def flat_dims(observation_space: spaces.Space, action_space: spaces.Space) -> tuple[int, int]:
    """(obs_dim, action_dim), the flattened sizes; ValueError unless both spaces are Boxes."""
    if not isinstance(observation_space, spaces.Box):
        raise ValueError(
            f"retain's SB3 buffers need a Box observation space, got {observation_space}"
        )
    if not isinstance(action_space, spaces.Box):
        raise ValueError(f"retain's SB3 buffers need a Box action space, got {action_space}")
    return int(np.prod(observation_space.shape)), int(np.prod(action_space.shape))


def kde_box(
    observation_space: spaces.Box,
    action_space: spaces.Box,
    low: Any = None,
    high: Any = None,
) -> Box:
    """The KDE's state-action :class:`~retain.box.Box`, obs_dim + action_dim dimensions.

    Defaults: the observation space's bounds, then [-1, 1] per action dimension (SB3's scaled
    actions). Raises ValueError when a default bound is infinite.
    """
    obs_dim, act_dim = flat_dims(observation_space, action_space)
    defaults = {
        "low": np.concatenate([observation_space.low.ravel(), -np.ones(act_dim)]),
        "high": np.concatenate([observation_space.high.ravel(), np.ones(act_dim)]),
    }
    bounds = {}
    for name, given in (("low", low), ("high", high)):
        if given is None:
            infinite = np.flatnonzero(~np.isfinite(defaults[name])).tolist()
            if infinite:
                raise ValueError(
                    f"observation dimension(s) {infinite} are unbounded in {observation_space}; "
                    f"pass replay_buffer_kwargs=dict(low=..., high=...) with {obs_dim + act_dim} "
                    f"values each ({obs_dim} observation, then {act_dim} action dimensions)"
                )
            given = defaults[name]
        values = np.ravel(np.asarray(given, dtype=object))
        if values.shape != (obs_dim + act_dim,):
            raise ValueError(
                f"KDE {name} must have {obs_dim + act_dim} values ({obs_dim} observation, then "
                f"{act_dim} action dimensions), got {values.shape[0]}"
            )
        bounds[name] = values
    return Box.of(bounds["low"], bounds["high"], "KDE")


def kde_retention(
    observation_space: spaces.Box,
    action_space: spaces.Box,
    low: Any = None,
    high: Any = None,
    C: float | Literal["auto"] = 10.0,
) -> KDE | RunningKDE:
    """The buffers' retention: :class:`KDE` over :func:`kde_box` where the box is known (given,
    or every observation dimension bounded); :class:`RunningKDE` (running-range normalization)
    where an observation dimension is unbounded and no ``low``/``high`` are given."""
    flat_dims(observation_space, action_space)  # both must be Boxes
    unbounded = not (
        np.all(np.isfinite(observation_space.low)) and np.all(np.isfinite(observation_space.high))
    )
    if low is None and high is None and unbounded:
        return RunningKDE(C=C)
    return KDE.from_box(kde_box(observation_space, action_space, low, high), C=C)
