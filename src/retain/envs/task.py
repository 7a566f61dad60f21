"""What the training engine needs of a task: a frozen params object with pure JAX functions,
of one of two kinds.

* :class:`ControlTask`: a model with fixed starts, ``transition(state, action)``, never
  terminating; the engine trains from its task start and evaluates from its task and
  generalization starts. :class:`~retain.envs.magman.MagmanParams` and
  :class:`~retain.envs.pendulum.PendulumParams`; only these can have a near-optimal reference
  and a hypothetical writer (both need the model).
* :class:`EpisodicTask`: what any JAX environment can meet, ``reset(key)`` and ``step(key,
  state, action)`` with terminations and truncations, the state any pytree and the observation
  a vector. The engine resets it at each episode's start and whenever it ends within one, never
  bootstraps through a termination, and evaluates on held-out reset keys
  (:data:`EVALUATION_SEEDS`). :class:`~retain.envs.gymnax_tasks.GymnaxTask` is one.
"""

from __future__ import annotations

import functools
from collections.abc import Callable, Mapping
from typing import Any, ClassVar, Protocol, runtime_checkable

import jax
import jax.numpy as jnp
import numpy as np

from retain.box import Box

Array = jax.Array

__all__ = [
    "EVALUATION_RESETS",
    "EVALUATION_SEEDS",
    "ControlTask",
    "EpisodicTask",
    "float32_tree",
    "has_model",
    "simulator",
    "task_inputs",
    "with_task_inputs",
]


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


@runtime_checkable
class EpisodicTask(Protocol):
    """An episodic task as the engine uses it: any JAX environment. Implementations are
    frozen, hashable dataclasses; the functions are pure (one environment: vmap them). S =
    state_box.dim (the observation's size), A = action_box.dim."""

    @property
    def name(self) -> str:
        """The task's registered name, e.g. "gymnax/Pendulum-v1"."""
        ...

    @property
    def state_box(self) -> Box:
        """The observations' box, S dimensions: what the networks see mapped to [-1, 1], and
        the feature box of KDE retention and the coverage metrics."""
        ...

    @property
    def action_box(self) -> Box:
        """The actions' box, A dimensions."""
        ...

    def reset(self, key: Array) -> tuple[Any, Array]:
        """(state, observation (S,)) of a fresh episode."""
        ...

    def step(self, key: Array, state: Any, action: Array) -> tuple[Any, Array, Array, Array, Array]:
        """(state, observation (S,), reward (), terminated (), truncated ()) after ``action``
        (A,) in the action box. The observation is the true next one, never a reset's."""
        ...


#: Evaluation of an :class:`EpisodicTask`: noise-free episodes from the resets of these seeds
#: ((task, generalization); the training's resets come from the trial's keys instead).
EVALUATION_SEEDS = (2**31 - 1, 2**31 - 2)
#: How many reset keys each evaluation averages over: (task, generalization).
EVALUATION_RESETS = (8, 16)


def float32_tree(tree: Any) -> Any:
    """``tree`` with its floating leaves as float32 and its integer leaves as int32: what an
    adapter returns of a library's state, whatever JAX's x64 mode (the engine runs in it)."""

    def cast(x: Any) -> Array:
        x = jnp.asarray(x)
        if jnp.issubdtype(x.dtype, jnp.floating):
            return x.astype(jnp.float32)
        if jnp.issubdtype(x.dtype, jnp.integer):
            return x.astype(jnp.int32)
        return x

    return jax.tree_util.tree_map(cast, tree)


def score_unit(params: ControlTask | EpisodicTask, steps: int) -> tuple[str, float]:
    """(name, factor) of the task's evaluation score as a user reads it: the engine records the
    mean score per step of ``steps``-step noise-free episodes; a task with a model reports that
    (Magman: the eq. 10 reward per step, the paper's unit), an episodic task its return per
    episode (factor ``steps``: the steps after the episode ends count 0)."""
    if has_model(params):
        name = "eq. 10 reward per step" if params.name == "magman" else "reward per step"
        return name, 1.0
    return f"return per episode of {steps} steps", float(steps)


def evaluation_sets(params: ControlTask | EpisodicTask) -> tuple[str, str]:
    """What the task and the generalization evaluations run for ``params``, in words."""
    if has_model(params):
        starts = len(params.generalization_starts)
        return "from the task start", f"averaged over {starts} generalization starts"
    task, general = EVALUATION_RESETS
    return f"over {task} held-out resets", f"over {general} other held-out resets"


def has_model(params: ControlTask | EpisodicTask) -> bool:
    """Whether ``params`` is a :class:`ControlTask` (fixed starts, a model), rather than only
    an :class:`EpisodicTask`. Read off the class, so no property is evaluated (an adapter's
    properties may import its extra)."""
    return all(
        hasattr(type(params), m) for m in ("transition", "task_start", "generalization_starts")
    )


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
