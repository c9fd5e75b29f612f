"""Task specs: ``datasets/<task>/task.toml`` and the project's folder layout.

    dag = "stages.dag:build"        # the DAG that builds this task's store
    simulated = true                 # recordings can be made by `egozero record`
    [params]                         # stage.param = value, applied before --set
    "episode.subsample" = 2
    [train]                          # policy.X / train.X = value: this task's training defaults, before --set
    "policy.mid_spread" = false
    [eval]                           # eval.X / scene.X / phone.X / control.X = value: its evaluation defaults
    "scene.arm" = "impedance"
"""
from __future__ import annotations

import os
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

DEFAULT_DAG = "stages.dag:build"
# the --set scopes each task.toml table may hold
TABLE_SCOPES = {"train": ("policy", "train"), "eval": ("eval", "scene", "phone", "control")}


@dataclass
class Layout:
    """Where things live, relative to the project root (all generated folders are git-ignored)."""

    root: Path

    @classmethod
    def from_env(cls, root: str | None = None) -> "Layout":
        return cls(Path(root or os.environ.get("EGOZERO_ROOT", ".")).resolve())

    @property
    def cache(self) -> Path:
        return Path(os.environ.get("EGOZERO_CACHE", self.root / "cache"))

    def dataset_dir(self, task: str) -> Path:
        return self.root / "datasets" / task

    def recordings(self, task: str) -> Path:
        return self.root / "recordings" / task


@dataclass
class TaskSpec:
    name: str
    dag: str = DEFAULT_DAG
    simulated: bool = True
    params: dict[str, Any] = field(default_factory=dict)
    description: str = ""  # what the task is, in words (an export's task string)
    train: dict[str, Any] = field(default_factory=dict)  # policy.X / train.X -> value, before the user's --set
    eval: dict[str, Any] = field(default_factory=dict)  # eval.X / scene.X / phone.X / control.X -> value, the same

    def param_sets(self) -> list[str]:
        return _as_sets(self.params)

    def train_sets(self) -> list[str]:
        """This task's training defaults as ``--set`` strings (the user's own --set come after and win)."""
        return _as_sets(self.train)

    def eval_sets(self) -> list[str]:
        """This task's evaluation defaults (the robot's setup for it) as ``--set`` strings, before the user's."""
        return _as_sets(self.eval)


def _as_sets(table: dict[str, Any]) -> list[str]:
    """A task.toml table -> ``key=JSON value`` strings, as ``--set`` takes them, in key order."""
    import json

    return [f"{k}={json.dumps(v)}" for k, v in sorted(table.items())]


def load_task(layout: Layout, task: str) -> TaskSpec:
    path = layout.dataset_dir(task) / "task.toml"
    if not path.exists():
        known = sorted(p.parent.name for p in (layout.root / "datasets").glob("*/task.toml"))
        raise FileNotFoundError(f"no task spec {path}; known tasks: {known}")
    with open(path, "rb") as f:
        doc = tomllib.load(f)
    unknown = set(doc) - {"dag", "simulated", "params", "description", "train", "eval"}
    if unknown:
        raise ValueError(f"{path}: unknown keys {sorted(unknown)}")
    tables = {}
    for table, scopes in TABLE_SCOPES.items():
        tables[table] = dict(doc.get(table, {}))
        bad = sorted(k for k in tables[table] if k.split(".", 1)[0] not in scopes)
        if bad:
            raise ValueError(f"{path}: [{table}] keys must be {' or '.join(s + '.X' for s in scopes)}, got {bad}")
    return TaskSpec(name=task, dag=doc.get("dag", DEFAULT_DAG), simulated=bool(doc.get("simulated", True)),
                    params=dict(doc.get("params", {})), description=str(doc.get("description", "")),
                    train=tables["train"], eval=tables["eval"])


def task_train_sets(root: Path, task: str) -> list[str]:
    """``datasets/<task>/task.toml``'s [train] defaults as --set strings; none for a task without a spec."""
    return _spec_sets(root, task, TaskSpec.train_sets)


def task_eval_sets(root: Path, task: str) -> list[str]:
    """``datasets/<task>/task.toml``'s [eval] defaults as --set strings; none for a task without a spec."""
    return _spec_sets(root, task, TaskSpec.eval_sets)


def _spec_sets(root: Path, task: str, sets) -> list[str]:
    layout = Layout(Path(root))
    if not (layout.dataset_dir(task) / "task.toml").exists():
        return []
    return sets(load_task(layout, task))
