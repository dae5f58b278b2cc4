"""The tasks, one module each: `lift_box.py` holds the `LiftBox` task and its scripted
expert, `pick_place.py` holds `PickPlace` and its expert, and so on (`packaging.py`,
`wipe_plate.py`, ...).

The package is the registry: every concrete `Task` subclass a module here defines is a task,
found by its `name`, so adding a task is adding a file (see docs/concepts/tasks.md). The
modules are imported when the tasks are first listed or looked up, not before: importing
this package costs numpy only, and listing the tasks builds no model.
"""

from __future__ import annotations

import importlib
import inspect
import pkgutil
from collections.abc import Mapping
from typing import TYPE_CHECKING

from dexdash.errors import DexdashError, UnknownNameError
from dexdash.sim.tasks.base import Expert, Task

if TYPE_CHECKING:
    from dexdash.sim.bimanual_env import BimanualEnv

__all__ = [
    "Expert",
    "Task",
    "check_objects",
    "make_expert",
    "make_task",
    "task_names",
    "task_type",
    "task_types",
]


def task_types() -> Mapping[str, type[Task]]:
    """Every task, by name in alphabetical order: the concrete `Task` subclasses that the
    modules of this package define (a DexdashError where two share a name)."""
    found: dict[str, type[Task]] = {}
    for module_info in pkgutil.iter_modules(__path__):
        module = importlib.import_module(f"{__name__}.{module_info.name}")
        for cls in vars(module).values():
            if not _is_task_of(cls, module.__name__):
                continue
            if not getattr(cls, "description", ""):
                raise DexdashError(
                    f"task {cls.__module__}.{cls.__qualname__} has no `description`: give it "
                    "one sentence, shown in the dashboard's task picker"
                )
            other = found.setdefault(cls.name, cls)
            if other is not cls:
                raise DexdashError(
                    f"task name {cls.name!r} is taken twice: by {other.__module__}."
                    f"{other.__qualname__} and by {cls.__module__}.{cls.__qualname__}"
                )
    return dict(sorted(found.items()))


def _is_task_of(obj: object, module: str) -> bool:
    return (
        isinstance(obj, type)
        and issubclass(obj, Task)
        and obj.__module__ == module
        and not inspect.isabstract(obj)
    )


def task_names() -> tuple[str, ...]:
    """The names of the tasks, in alphabetical order."""
    return tuple(task_types())


def task_type(name: str) -> type[Task]:
    """The task class called `name` (an UnknownNameError listing the tasks otherwise)."""
    return _task_type(name, task_types())


def _task_type(name: str, types: Mapping[str, type[Task]]) -> type[Task]:
    if name not in types:
        raise UnknownNameError("task", name, types)
    return types[name]


def make_task(name: str, *, objects: str = "train") -> Task:
    """A new task `name`, with its default parameters and the object set `objects`."""
    types = task_types()  # listed once: every env a batch builds makes its task here
    _check_objects(name, objects, types)
    cls = _task_type(name, types)
    if cls.object_sets:
        return cls(objects=objects)  # type: ignore[call-arg]
    return cls()


def check_objects(name: str, objects: str) -> None:
    """A ValueError unless task `name` has the object set `objects`: one of its
    `object_sets`, or `train` for a task without sets (the error names those with sets)."""
    _check_objects(name, objects, task_types())


def _check_objects(name: str, objects: str, types: Mapping[str, type[Task]]) -> None:
    cls = _task_type(name, types)
    if cls.object_sets:
        if objects not in cls.object_sets:
            raise UnknownNameError(f"object set of task {name!r}", objects, cls.object_sets)
    elif objects != "train":
        with_sets = [n for n, c in types.items() if c.object_sets]
        raise ValueError(
            f"task {name!r} has one set of objects, so objects must be 'train'; got "
            f"{objects!r} (the tasks with object sets: {', '.join(with_sets) or 'none'})"
        )


def make_expert(env: BimanualEnv) -> Expert:
    """The scripted expert of `env`'s task; call `start_episode()` after each `reset()`."""
    if not type(env.task).has_expert():
        with_expert = [name for name, cls in task_types().items() if cls.has_expert()]
        raise UnknownNameError("task with a scripted expert", env.task.name, with_expert)
    return env.task.expert(env)
