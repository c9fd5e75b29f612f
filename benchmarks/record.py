"""Recording speed: 100 bread demonstrations at the default 512x512, 15 fps, 2 LocalCluster workers (target:
180 s); 20 of them again with ``record.render_samples=4`` (MuJoCo's multisampling) against the default 0, in
the same run; then the ingest stage over the 100 (2 workers against 1), and the whole DAG on 20 of them with
Dask's default ``MALLOC_TRIM_THRESHOLD_`` against without it."""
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


def _run(*args: str, env: dict | None = None) -> float:
    t0 = time.perf_counter()
    r = subprocess.run([sys.executable, "-m", "pipeline.cli", *args], capture_output=True, text=True,
                       env={**os.environ, "MUJOCO_GL": "egl", **(env or {})})
    if r.returncode:
        raise RuntimeError(r.stderr[-2000:])
    return time.perf_counter() - t0


def run(out: Path, episodes: int = 100) -> dict:
    shutil.rmtree(out, ignore_errors=True)
    (out / "datasets").mkdir(parents=True)
    shutil.copytree(REPO / "datasets/bread", out / "datasets/bread")
    wall = _run("record", "--task", DEFAULT_TASK, "--episodes", str(episodes), "--root", str(out), "--workers", "2")
    s = json.loads((out / "recordings/bread/record_summary.json").read_text())["summary"]
    print(f"recorded {episodes} bread demos (512x512, 15 fps): {s['frames_recorded']} frames in {wall:.1f} s "
          f"= {s['frames_recorded'] / wall:.1f} frames/s on 2 workers (target: 100 demos <= 180 s)")
    ab = {}
    for samples in (4, 0):  # the same 20 seeds, fresh roots
        root = out / f"ab_samples{samples}"
        (root / "datasets").mkdir(parents=True)
        shutil.copytree(REPO / "datasets/bread", root / "datasets/bread")
        ab[samples] = _run("record", "--task", DEFAULT_TASK, "--episodes", "20", "--root", str(root), "--workers", "2",
                           "--set", f"record.render_samples={samples}")
        shutil.rmtree(root)
    print(f"20 demos: render_samples=4 {ab[4]:.1f} s, render_samples=0 (default) {ab[0]:.1f} s: {ab[4] / ab[0]:.2f}x")
    t1 = _run("dataset", "--task", DEFAULT_TASK, "--root", str(out), "--no-record", "--workers", "1", "--quiet", "--only", "ingest")
    shutil.rmtree(out / "cache")
    t2 = _run("dataset", "--task", DEFAULT_TASK, "--root", str(out), "--no-record", "--workers", "2", "--quiet", "--only", "ingest")
    print(f"ingest of {episodes} episodes: 1 worker {t1:.1f} s, 2 workers {t2:.1f} s: {t1 / t2:.2f}x")
    # the whole DAG on 20 of them, 2 workers, fresh caches: with Dask's default MALLOC_TRIM_THRESHOLD_ (set in
    # the environment, which the workers inherit) against without it (the executor unsets it)
    dag = {}
    for trim in ("65536", None):
        shutil.rmtree(out / "cache", ignore_errors=True)
        env = {"MALLOC_TRIM_THRESHOLD_": trim} if trim else {}
        # --full: plan every key (the up-to-date check would otherwise stop the second run before any stage)
        dag[trim] = _run("dataset", "--task", DEFAULT_TASK, "--root", str(out), "--no-record", "--workers", "2",
                         "--quiet", "--episodes", "20", "--full", env=env)
    print(f"the DAG on 20 episodes: MALLOC_TRIM_THRESHOLD_=65536 {dag['65536']:.1f} s, unset (the default here) "
          f"{dag[None]:.1f} s: {dag['65536'] / dag[None]:.2f}x")
    return {"episodes": episodes, "frames": s["frames_recorded"], "record_wall_s": round(wall, 1),
            "record_fps": round(s["frames_recorded"] / wall, 1), "ingest_1w_s": round(t1, 1),
            "ingest_2w_s": round(t2, 1), "ingest_speedup": round(t1 / t2, 2), "samples4_20_s": round(ab[4], 1),
            "samples0_20_s": round(ab[0], 1), "samples_ratio": round(ab[4] / ab[0], 2),
            "dag20_trim_s": round(dag["65536"], 1), "dag20_s": round(dag[None], 1),
            "dag20_trim_ratio": round(dag["65536"] / dag[None], 2)}
