"""Brax's continuous-control tasks as :class:`~retain.envs.task.EpisodicTask` (``pip install
retain[brax]``): ``brax/inverted_pendulum``, ``brax/inverted_double_pendulum`` and
``brax/reacher``.

The adapter calls the bare Brax environment's ``reset`` and ``step``, without Brax's training
wrappers: the engine resets itself (so an experience keeps the true next observation) and cuts
its own episodes (a truncation: the critic bootstraps through it). Brax's ``done`` is the
task's own end (the pendulums falling), so it is *terminated*; the bare tasks have no step
limit, so *truncated* is always False. Actions are Brax's, in [-1, 1] per actuator.

Each task runs on :data:`BRAX_BACKEND`, the physics pipeline that was cheapest on a 2-core CPU
(benchmarks/tasks.py measures them all). Brax runs in float32 whatever JAX's x64 mode (the
engine runs in it): its pipelines' loops do not trace in x64 mode, so the adapter traces Brax
with x64 off.

Brax observations are unbounded, and a task needs a box to normalize them for the networks and
for KDE retention's features: :data:`OBSERVATION_BOXES` declares one per task, from the
observation's definition where it is bounded (positions on a limited joint, sines and cosines,
velocities Brax clips) and otherwise from the range measured over random-action rollouts
(docs/protocol.md, "Brax tasks"). Observations outside the box are not clipped.
"""

from __future__ import annotations

import contextlib
import dataclasses
import functools
import io
from typing import Any

import jax
import jax.numpy as jnp

from retain.box import Box
from retain.envs.task import float32_tree

Array = jax.Array

__all__ = ["BRAX_BACKEND", "BRAX_TASKS", "OBSERVATION_BOXES", "BraxTask"]

#: The Brax physics pipeline the tasks run on (one of Brax's "generalized", "positional",
#: "spring", "mjx"): the cheapest per trial-step on a 2-core CPU for all three tasks (measured,
#: docs/protocol.md "Brax tasks"). The pipelines' dynamics differ (their own approximations of
#: the same MuJoCo model), so a task's results belong to its backend.
BRAX_BACKEND = "spring"

#: Per task, the observation box: (low, high) per observation dimension, in Brax's order.
OBSERVATION_BOXES: dict[str, tuple[tuple[float, ...], tuple[float, ...]]] = {
    # cart x (slider range ±1 m), pole angle (terminates beyond ±0.2 rad), their velocities
    "inverted_pendulum": ((-1.0, -0.25, -4.0, -6.0), (1.0, 0.25, 4.0, 6.0)),
    # cart x, sin and cos of both hinges, the three velocities (Brax clips them to ±10)
    "inverted_double_pendulum": (
        (-1.0, -1.0, -1.0, -1.0, -1.0, -10.0, -10.0, -10.0),
        (1.0, 1.0, 1.0, 1.0, 1.0, 10.0, 10.0, 10.0),
    ),
    # cos and sin of both joints, the target (within 0.2 m of the centre), the tip's planar
    # velocity, tip to target (the arm reaches 0.21 m)
    "reacher": (
        (-1.0, -1.0, -1.0, -1.0, -0.2, -0.2, -3.0, -3.0, -0.41, -0.41, -0.05),
        (1.0, 1.0, 1.0, 1.0, 0.2, 0.2, 3.0, 3.0, 0.41, 0.41, 0.05),
    ),
}

#: The Brax environments the adapter supports, by their Brax name.
BRAX_TASKS = tuple(OBSERVATION_BOXES)


@functools.cache
def _make(env_name: str, backend: str) -> Any:
    """Brax's environment ``env_name`` on ``backend`` (ImportError naming the extra)."""
    try:
        # MuJoCo's MJX prints to stdout that its optional GPU backend (warp) is missing
        with contextlib.redirect_stdout(io.StringIO()):
            from brax import envs
    except ImportError as error:  # pragma: no cover - depends on the extra
        raise ImportError(
            f"task 'brax/{env_name}' needs brax ({error}): pip install 'retain[brax]'"
        ) from error
    # its model's arrays constants and float32, even when first built inside a traced function
    with jax.ensure_compile_time_eval(), jax.enable_x64(False):
        return envs.get_environment(env_name, backend=backend)


@dataclasses.dataclass(frozen=True)
class BraxTask:
    """The Brax environment ``env_name`` (one of :data:`BRAX_TASKS`) on ``backend``, as an
    episodic task. Frozen and hashable: a static argument of ``jax.jit``."""

    env_name: str = "inverted_pendulum"
    backend: str = BRAX_BACKEND

    def __post_init__(self) -> None:
        if self.env_name not in BRAX_TASKS:
            raise ValueError(
                f"brax task {self.env_name!r} is not supported; choose one of {list(BRAX_TASKS)}"
            )
        backends = ("generalized", "positional", "spring", "mjx")
        if self.backend not in backends:
            raise ValueError(f"brax backend must be one of {list(backends)}, got {self.backend!r}")

    @property
    def name(self) -> str:
        """The task's name in retain: ``brax/<env_name>``."""
        return f"brax/{self.env_name}"

    @property
    def env(self) -> Any:
        """The bare Brax environment."""
        return _make(self.env_name, self.backend)

    @property
    def state_box(self) -> Box:
        """The declared observation box (:data:`OBSERVATION_BOXES`)."""
        low, high = OBSERVATION_BOXES[self.env_name]
        return Box(low, high)

    @property
    def action_box(self) -> Box:
        """[-1, 1] per actuator (Brax scales to the actuators' ranges itself)."""
        size = self.env.action_size
        return Box((-1.0,) * size, (1.0,) * size)

    def reset(self, key: Array) -> tuple[Any, Array]:
        """(Brax state, observation (S,)) of a fresh episode: Brax's ``reset``."""
        with jax.enable_x64(False):
            state = float32_tree(self.env.reset(key))
        return state, state.obs

    def step(self, key: Array, state: Any, action: Array) -> tuple[Any, Array, Array, Array, Array]:
        """Brax's ``step``: (state, observation (S,), reward (), terminated (), truncated ()).
        ``action`` (A,) in [-1, 1]; ``key`` is unused (Brax's dynamics are deterministic)."""
        with jax.enable_x64(False):
            state = float32_tree(self.env.step(state, jnp.asarray(action, jnp.float32)))
        return state, state.obs, state.reward, state.done > 0.5, jnp.asarray(False)
