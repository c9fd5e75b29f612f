"""Subcommands and recording providers register themselves; the engine imports no layer above it.

``pyproject.toml`` declares them as entry points:

    [project.entry-points."egozero.commands"]      # name = "module:add_parser" (add_parser(subparsers))
    record = "sim_eval.recorder.record:add_parser"
    [project.entry-points."egozero.recorders"]     # a task spec's `recorder`: ensure(layout, task, ...)
    simulated = "sim_eval.recorder.record:ensure_recordings"

A command's ``add_parser`` adds its subparser and sets ``func``; a recorder makes a task's recordings on
demand before ``egozero dataset`` runs (the simulated world's recorder, for a simulated task).
"""
from __future__ import annotations

from importlib.metadata import entry_points
from typing import Any, Callable


def commands(only: str | None = None) -> dict[str, Callable[[Any], None]]:
    """Registered subcommand name -> its ``add_parser`` (loaded; an import error is an error, not "absent").

    ``only``: load just that one when it is registered (a command's module may import torch: building the
    parser for ``egozero dataset`` need not)."""
    eps = sorted(entry_points(group="egozero.commands"), key=lambda e: e.name)
    if only is not None and any(ep.name == only for ep in eps):
        eps = [ep for ep in eps if ep.name == only]
    return {ep.name: ep.load() for ep in eps}


def recorder(name: str) -> Callable[..., None]:
    found = {ep.name: ep for ep in entry_points(group="egozero.recorders")}
    if name not in found:
        raise ValueError(f"no recorder {name!r} registered (entry points 'egozero.recorders': {sorted(found)})")
    return found[name].load()
