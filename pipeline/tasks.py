"""Task specs: ``datasets/<task>/task.toml`` and the project's folder layout.

    dag = "stages.dag:build"        # the DAG that builds this task's store
    simulated = true                 # recordings can be made by `egozero record`
    [params]                         # stage.param = value, applied before --set
    "episode.subsample" = 2
"""
from __future__ import annotations

import os
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

DEFAULT_DAG = "stages.dag:build"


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

    def param_sets(self) -> list[str]:
        import json

        return [f"{k}={json.dumps(v)}" for k, v in sorted(self.params.items())]


def load_task(layout: Layout, task: str) -> TaskSpec:
    path = layout.dataset_dir(task) / "task.toml"
    if not path.exists():
        known = sorted(p.parent.name for p in (layout.root / "datasets").glob("*/task.toml"))
        raise FileNotFoundError(f"no task spec {path}; known tasks: {known}")
    with open(path, "rb") as f:
        doc = tomllib.load(f)
    unknown = set(doc) - {"dag", "simulated", "params", "description"}
    if unknown:
        raise ValueError(f"{path}: unknown keys {sorted(unknown)}")
    return TaskSpec(name=task, dag=doc.get("dag", DEFAULT_DAG), simulated=bool(doc.get("simulated", True)),
                    params=dict(doc.get("params", {})), description=str(doc.get("description", "")))
