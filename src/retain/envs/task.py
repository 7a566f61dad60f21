"""What the training engine needs of a control task: a frozen params object with pure JAX
dynamics. :class:`~retain.envs.magman.MagmanParams` and
:class:`~retain.envs.pendulum.PendulumParams` are the two built in."""

from __future__ import annotations

import functools
from collections.abc import Callable, Mapping
from typing import Any, ClassVar, Protocol, runtime_checkable

import jax
import numpy as np

from retain.box import Box

Array = jax.Array

__all__ = ["ControlTask", "simulator", "task_inputs", "with_task_inputs"]


@runtime_checkable
class ControlTask(Protocol):
    """A control task as the engine, the vector env and the planner use it.

    Implementations are frozen, hashable dataclasses (static arguments of ``jax.jit``); the
    functions are pure and broadcast over leading batch axes. S = state_box.dim,
    A = action_box.dim.
    """

    name: ClassVar[str]

    @property
    def state_box(self) -> Box:
        """Normalization box of the states, S dimensions (mapped to [-1, 1] for the networks)."""
        ...

    @property
    def action_box(self) -> Box:
        """The actions' box, A dimensions."""
        ...

    @property
    def task_start(self) -> tuple[float, ...]:
        """Start state of training episodes and of the task evaluation, (S,)."""
        ...

    @property
    def generalization_starts(self) -> tuple[tuple[float, ...], ...]:
        """Start states of the generalization evaluation, (G, S)."""
        ...

    def transition(self, state: Array, action: Array) -> tuple[Array, Array]:
        """(next_state (..., S), the learner's reward (...)) from (..., S) and (..., A)."""
        ...

    def score(self, state: Array, action: Array, next_state: Array) -> Array:
        """The evaluation measure of one step (what learning curves report), (...)."""
        ...

    def check_action(self, action: Any, shape: tuple[int, ...]) -> np.ndarray:
        """``action`` as float64 of ``shape`` or ValueError naming what is wrong."""
        ...

    def start_states(self, value: Any, what: str, batch: int | None = None) -> np.ndarray:
        """Start state(s) as float64, (S,) or (batch, S), or ValueError."""
        ...


def task_inputs(params: ControlTask) -> dict[str, np.ndarray]:
    """The constants of ``params`` that compiled programs may take as inputs, by name (numpy
    scalars): those of its ``inputs()`` method, none if the task has no such method (see
    :attr:`~retain.envs.magman.MagmanParams.INPUTS`)."""
    inputs = getattr(params, "inputs", None)
    return {} if inputs is None else dict(inputs())


def with_task_inputs(params: ControlTask, values: Mapping[str, Any]) -> ControlTask:
    """``params`` with its :func:`task_inputs` set to ``values`` (e.g. tracers), for the pure
    functions inside a compiled program; ``params`` itself if ``values`` is empty."""
    return params.with_inputs(values) if values else params


@functools.cache
def simulator(params: ControlTask) -> Callable[[Array, Array], tuple[Array, Array]]:
    """``params.transition`` as ``(state, action) -> (next_state, reward)``, the same object
    for equal params (so memory layouts holding it compare and hash by value). The tasks'
    own ``magman.simulator`` / ``pendulum.simulator`` are this one cache."""
    return params.transition
