"""Tasks by name: the one place that knows every task, so that no task needs to know another.

The built-in tasks are registered here: magman, pendulum, gymnax's ``gymnax/Pendulum-v1`` and
``gymnax/MountainCarContinuous-v0``, and Brax's ``brax/inverted_pendulum``,
``brax/inverted_double_pendulum`` and ``brax/reacher`` (the adapters need their library only
when one of its tasks is used). A
user's task registers itself with :func:`register_task` and is then a name like them
(``TrainConfig(task=...)``, ``retain train --task ...``).
"""

from __future__ import annotations

import functools
from collections.abc import Callable
from typing import Any

from retain.envs.brax_tasks import BRAX_TASKS, BraxTask
from retain.envs.gymnax_tasks import GYMNAX_TASKS, GymnaxTask
from retain.envs.magman import MagmanParams
from retain.envs.pendulum import PendulumParams

__all__ = ["register_task", "task_names", "task_params"]

_TASKS: dict[str, Callable[[], Any]] = {}


def register_task(cls: Callable[[], Any], name: str | None = None) -> Callable[[], Any]:
    """Register a task under ``name`` (default: ``cls.name``, a class attribute): ``cls()``
    builds its default params, a :class:`~retain.envs.task.ControlTask` or an
    :class:`~retain.envs.task.EpisodicTask`. Returns ``cls``, so it can decorate a class.
    ValueError if the name is empty or taken by another class (the same one again: a no-op)."""
    name = getattr(cls, "name", None) if name is None else name
    if not isinstance(name, str) or not name:
        what = getattr(cls, "__name__", repr(cls))
        raise ValueError(f"a task needs a non-empty str `name`, {what} has {name!r}")
    if _TASKS.get(name, cls) != cls:
        taken = _TASKS[name]
        raise ValueError(f"task name {name!r} is taken by {getattr(taken, '__qualname__', taken)}")
    _TASKS[name] = cls
    return cls


def task_names() -> tuple[str, ...]:
    """The registered task names, sorted."""
    return tuple(sorted(_TASKS))


def task_params(name: str) -> Any:
    """The default params of the task registered as ``name`` (e.g. "magman", "pendulum",
    "gymnax/Pendulum-v1")."""
    if name not in _TASKS:
        raise ValueError(f"unknown task {name!r}; choose one of {list(task_names())}")
    return _TASKS[name]()


register_task(MagmanParams)
register_task(PendulumParams)
for _env_id in GYMNAX_TASKS:
    register_task(functools.partial(GymnaxTask, _env_id), name=f"gymnax/{_env_id}")
for _env_name in BRAX_TASKS:
    register_task(functools.partial(BraxTask, _env_name), name=f"brax/{_env_name}")
