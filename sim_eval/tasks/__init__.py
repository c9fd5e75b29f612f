"""The task registry: a task is one module whose ``TASK`` is a ``sim_eval.tasks.base.Task``.

A task named ``T`` is found, in this order, as the module ``sim_eval.tasks.T``; as an entry point
``T = "module"`` of the group ``egozero.tasks`` (another package's tasks); or as one of the modules listed
in ``$EGOZERO_TASK_MODULES`` (comma-separated, each ``name=module`` or a module whose ``TASK.name`` is the
name; it reaches Dask workers through the environment). Modules are imported by name, never imported
here, so that a recording's key covers its own task module only (``task_module``).
"""
from __future__ import annotations

import importlib
import importlib.util
import os
from functools import lru_cache
from importlib.metadata import entry_points

from .base import Task

DEFAULT_TASK = "bread"  # the README's main job


def _env_modules() -> dict[str, str]:
    out = {}
    for item in filter(None, (s.strip() for s in os.environ.get("EGOZERO_TASK_MODULES", "").split(","))):
        name, eq, mod = item.partition("=")
        if eq:
            out[name] = mod
        else:
            out[_load(item).name] = item
    return out


@lru_cache(maxsize=None)
def _load(module: str) -> Task:
    task = getattr(importlib.import_module(module), "TASK", None)
    if not isinstance(task, Task):
        raise TypeError(f"task module {module!r} has no TASK (a sim_eval.tasks.base.Task)")
    return task


def task_module(name: str) -> str:
    """The module that defines the task ``name``."""
    own = f"{__name__}.{name}"
    if name.isidentifier() and importlib.util.find_spec(own) is not None:
        return own
    eps = {ep.name: ep.value for ep in entry_points(group="egozero.tasks")}
    if name in eps:
        return eps[name]
    env = _env_modules()
    if name in env:
        return env[name]
    raise ValueError(f"unknown simulated task {name!r}; tasks are {task_names()}")


def get_task(name: str) -> Task:
    task = _load(task_module(name))
    if task.name != name:
        raise ValueError(f"task module {task_module(name)!r} defines {task.name!r}, not {name!r}")
    return task


def task_names() -> list[str]:
    here = os.path.dirname(__file__)
    own = [f[:-3] for f in os.listdir(here) if f.endswith(".py") and f not in ("__init__.py", "base.py")]
    return sorted(set(own) | {ep.name for ep in entry_points(group="egozero.tasks")} | set(_env_modules()))
