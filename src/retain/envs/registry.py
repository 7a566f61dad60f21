"""Tasks by name: the one place that knows every task, so that no task needs to know another.

The built-in tasks are registered here; a user's task registers itself with
:func:`register_task` (by its class's ``name``) and is then a name like the built-in ones.
"""

from __future__ import annotations

from retain.envs.magman import MagmanParams
from retain.envs.pendulum import PendulumParams
from retain.envs.task import ControlTask

__all__ = ["register_task", "task_names", "task_params"]

_TASKS: dict[str, type] = {}


def register_task(cls: type) -> type:
    """Register a task's params class under its ``name`` (a class attribute); returns ``cls``
    so it can decorate the class. ValueError if the name is taken by another class."""
    name = getattr(cls, "name", None)
    if not isinstance(name, str) or not name:
        raise ValueError(f"a task class needs a non-empty str `name`, {cls.__name__} has {name!r}")
    if _TASKS.get(name, cls) is not cls:
        raise ValueError(f"task name {name!r} is taken by {_TASKS[name].__qualname__}")
    _TASKS[name] = cls
    return cls


def task_names() -> tuple[str, ...]:
    """The registered task names, sorted."""
    return tuple(sorted(_TASKS))


def task_params(name: str) -> ControlTask:
    """The default params of the task registered as ``name`` (e.g. "magman", "pendulum")."""
    if name not in _TASKS:
        raise ValueError(f"unknown task {name!r}; choose one of {list(task_names())}")
    return _TASKS[name]()


register_task(MagmanParams)
register_task(PendulumParams)
