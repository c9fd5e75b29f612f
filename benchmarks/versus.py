"""Today's recorder and DAG against an earlier revision's, in the same run (this machine's speed drifts by up to
1.75x between hours, so a figure from another day is no baseline).

The earlier code is checked out with ``git worktree`` (default ``BASELINE_REV``, the code of 2026-12-15 on which
the full-resolution issue measured 6.8-8.9 core-s a demonstration and about 5 minutes for 100 recordings) and run
unchanged with this ``.venv``. Each side, on a fresh root and cache of its own, records the same 20 bread seeds
(2 workers) and runs its whole DAG on them; the recordings are timed the earlier code first, the DAG today's
first. Task seconds come from each run's manifest.

    python -m benchmarks.run --only versus        (BENCH_BASELINE_REV=<rev> for another revision)
"""
from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

from sim_eval.tasks import DEFAULT_TASK

REPO = Path(__file__).resolve().parent.parent
BASELINE_REV = "6346b65"
EPISODES = 20


def _cli(code: Path, root: Path, *args: str) -> float:
    """Wall seconds of ``python -m pipeline.cli ARGS --root ROOT`` on the code tree ``code``."""
    t0 = time.perf_counter()
    r = subprocess.run([sys.executable, "-m", "pipeline.cli", *args, "--root", str(root)], cwd=code,
                       capture_output=True, text=True,
                       env={**os.environ, "MUJOCO_GL": "egl", "PYTHONPATH": str(code)})
    if r.returncode:
        raise RuntimeError(f"{code}: pipeline.cli {' '.join(args)} failed:\n{r.stderr[-2000:]}")
    return time.perf_counter() - t0


def _task_seconds(root: Path) -> float:
    """The newest run manifest's task seconds, all stages together."""
    m = json.loads(sorted((root / "datasets" / DEFAULT_TASK / "runs").glob("*.json"))[-1].read_text())
    return sum(v["task_seconds"] for v in m["stages"].values())


def run(out: Path, rev: str | None = None) -> dict:
    rev = rev or os.environ.get("BENCH_BASELINE_REV", BASELINE_REV)
    out = out.resolve()  # the earlier code runs in its own folder
    shutil.rmtree(out, ignore_errors=True)
    out.mkdir(parents=True)
    old_code = out / "baseline_code"
    subprocess.run(["git", "-C", str(REPO), "worktree", "prune"], check=True)  # an interrupted run's registration
    subprocess.run(["git", "-C", str(REPO), "worktree", "add", "--detach", str(old_code), rev], check=True,
                   capture_output=True)
    try:
        sides = {"baseline": old_code, "now": REPO}
        roots = {}
        for side, code in sides.items():
            roots[side] = out / f"root_{side}"
            shutil.copytree(code / "datasets" / DEFAULT_TASK, roots[side] / "datasets" / DEFAULT_TASK,
                            ignore=shutil.ignore_patterns("*.zarr", "runs", "report*"))
        rec, dag, task_s = {}, {}, {}
        for side in ("baseline", "now"):
            rec[side] = _cli(sides[side], roots[side], "record", "--task", DEFAULT_TASK, "--episodes", str(EPISODES),
                             "--workers", "2")
        for side in ("now", "baseline"):
            dag[side] = _cli(sides[side], roots[side], "dataset", "--task", DEFAULT_TASK, "--episodes", str(EPISODES),
                             "--workers", "2", "--no-record", "--quiet")
            task_s[side] = _task_seconds(roots[side])
    finally:
        subprocess.run(["git", "-C", str(REPO), "worktree", "remove", "--force", str(old_code)], capture_output=True)
    print(f"{EPISODES} {DEFAULT_TASK} demonstrations, 2 workers, the code of {rev} against today's, the same run:")
    print(f"  recording: {rec['baseline']:.1f} s against {rec['now']:.1f} s: {rec['baseline'] / rec['now']:.2f}x")
    print(f"  the DAG (fresh caches): {dag['baseline']:.1f} s against {dag['now']:.1f} s of wall time: "
          f"{dag['baseline'] / dag['now']:.2f}x; {task_s['baseline'] / EPISODES:.2f} against "
          f"{task_s['now'] / EPISODES:.2f} core-s a demonstration: {task_s['baseline'] / task_s['now']:.2f}x")
    return {"baseline_rev": rev, "episodes": EPISODES,
            "record_baseline_s": round(rec["baseline"], 1), "record_now_s": round(rec["now"], 1),
            "record_ratio": round(rec["baseline"] / rec["now"], 2),
            "dag_baseline_s": round(dag["baseline"], 1), "dag_now_s": round(dag["now"], 1),
            "dag_ratio": round(dag["baseline"] / dag["now"], 2),
            "core_s_baseline": round(task_s["baseline"] / EPISODES, 2), "core_s_now": round(task_s["now"] / EPISODES, 2),
            "core_s_ratio": round(task_s["baseline"] / task_s["now"], 2)}
