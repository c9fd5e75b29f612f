"""Helpers for the engine tests: a throwaway project with toy recordings."""
from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np

from pipeline.cli import main as cli_main
from pipeline.runner import latest_manifest, manifests

TESTS = Path(__file__).resolve().parent
REPO = TESTS.parent


def make_project(root: Path, n: int, dag: str = "toy_dag.dag:build", length: int = 40) -> Path:
    (root / "datasets" / "toy").mkdir(parents=True, exist_ok=True)
    (root / "datasets" / "toy" / "task.toml").write_text(f'dag = "{dag}"\nsimulated = false\n')
    for i in range(n):
        d = root / "recordings" / "toy" / f"ep{i:03d}"
        d.mkdir(parents=True, exist_ok=True)
        np.save(d / "signal.npy", np.sin(np.arange(length) * 0.1 * (i + 1)) + i)
    return root


def copy_toy_package(dest: Path) -> Path:
    shutil.copytree(TESTS / "toy_dag", dest / "toy_dag", ignore=shutil.ignore_patterns("__pycache__"))
    return dest


def run(root: Path, *args: str, scheduler: str = "sync") -> tuple[int, dict]:
    """Run ``egozero dataset`` in-process; return (exit code, the newest manifest)."""
    rc = cli_main(["dataset", "--task", "toy", "--root", str(root), "--scheduler", scheduler, "--quiet", *args])
    return rc, newest(root)


def newest(root: Path) -> dict:
    return json.loads(manifests(root / "datasets" / "toy")[-1].read_text())


def env_with(pythonpath: Path) -> dict:
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join([str(pythonpath), str(REPO)])
    env.pop("EGOZERO_CACHE", None)
    return env


def run_subprocess(root: Path, pythonpath: Path, *args: str, scheduler: str = "sync", **kw) -> subprocess.CompletedProcess:
    cmd = [sys.executable, "-m", "pipeline.cli", "dataset", "--task", "toy", "--root", str(root),
           "--scheduler", scheduler, "--quiet", *args]
    return subprocess.run(cmd, env=env_with(pythonpath), capture_output=True, text=True, **kw)


def counts(m: dict) -> dict[str, tuple[int, int]]:
    return {n: (len(s["computed"]), len(s["cached"])) for n, s in m["stages"].items()}


def store_arrays(root: Path) -> dict:
    from pipeline.store import read_store

    return read_store(root / "datasets" / "toy" / "dataset.zarr")[1]


__all__ = ["make_project", "copy_toy_package", "run", "newest", "run_subprocess", "counts", "store_arrays",
           "latest_manifest"]
