"""Aria's full resolution: the same 10 bread demonstrations recorded at the default 512 px, 15 fps and at
1408 px, 30 fps (``record.width=1408``, ``record.fps=30``), each put through the whole DAG in one process
(``--scheduler sync``: the peak memory is one worker's).

Printed per resolution: core-seconds per demonstration, stage by stage (the run manifest's task seconds),
the process's peak memory, run-cache bytes per demonstration against the recordings' own, and the dataset
report's figures (the error model scales with the pixel size). Recordings are kept in ``bench_out/resolution``
and reused.

    python -m benchmarks.run --only resolution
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
SETTINGS = {"default": ("512", "15"), "full": ("1408", "30")}
STAGES = ("ingest", "hand_fusion", "actions", "mps_prior", "correspondence", "tracking", "epipolar_filter",
          "triangulate", "shapes", "episode", "outliers", "augment", "quality")


# runs the CLI in this process and prints its peak resident memory: with --scheduler sync, one worker's
_PEAK = ("import resource, sys; from pipeline.cli import main; rc = main(sys.argv[1:]); "
         "print('PEAK_RSS_KB', resource.getrusage(resource.RUSAGE_SELF).ru_maxrss); sys.exit(rc)")


def _cli(*args: str) -> int:
    """Run ``egozero ARGS``; return its peak resident memory (kB)."""
    env = {**os.environ, "MUJOCO_GL": "egl"}
    r = subprocess.run([sys.executable, "-c", _PEAK, *args], capture_output=True, text=True, env=env)
    if r.returncode:
        raise RuntimeError(r.stdout[-2000:] + r.stderr[-2000:])
    return int(r.stdout.rsplit("PEAK_RSS_KB", 1)[1].split()[0])


def _bytes(path: Path) -> int:
    return sum(f.stat().st_size for f in path.rglob("*") if f.is_file() and not f.is_symlink())


def _one(out: Path, name: str, episodes: int) -> dict:
    width, fps = SETTINGS[name]
    root = out / name
    if not (root / "datasets" / DEFAULT_TASK).exists():
        shutil.copytree(REPO / "datasets" / DEFAULT_TASK, root / "datasets" / DEFAULT_TASK,
                        ignore=shutil.ignore_patterns("*.zarr", "runs", "report*"))
    t0 = time.perf_counter()
    _cli("record", "--task", DEFAULT_TASK, "--episodes", str(episodes), "--root", str(root),
         "--set", f"record.width={width}", "--set", f"record.fps={fps}")
    t_record = time.perf_counter() - t0
    shutil.rmtree(root / "cache", ignore_errors=True)
    t0 = time.perf_counter()
    peak_kb = _cli("dataset", "--task", DEFAULT_TASK, "--root", str(root), "--no-record", "--scheduler", "sync",
                   "--quiet")
    wall = time.perf_counter() - t0
    runs = sorted((root / "datasets" / DEFAULT_TASK / "runs").glob("*.json"))
    m = json.loads(runs[-1].read_text())
    per_stage = {s: round(m["stages"][s]["task_seconds"] / episodes, 3)
                 for s in STAGES if s in m["stages"] and m["stages"][s].get("task_seconds")}
    # the recordings this run read (``ep*`` link into the store, which also keeps recordings of earlier keys)
    rec_bytes = sum(_bytes(ep.resolve()) for ep in sorted((root / "recordings" / DEFAULT_TASK).glob("ep*"))[:episodes])
    cache_bytes = _bytes(root / "cache")
    fig = json.loads((root / "datasets" / DEFAULT_TASK / "report" / "summary.json").read_text())
    res = {"width": int(width), "fps": int(fps), "episodes": episodes, "record_wall_s": round(t_record, 1),
           "dag_wall_s": round(wall, 1), "core_s_per_demo": round(sum(per_stage.values()), 2),
           "stage_core_s_per_demo": per_stage,
           "peak_rss_mb": round(peak_kb / 1024, 1),
           "recording_mb_per_demo": round(rec_bytes / episodes / 1e6, 2),
           "cache_mb_per_demo": round(cache_bytes / episodes / 1e6, 2),
           "cache_over_recording": round(cache_bytes / max(rec_bytes, 1), 3),
           "kept": f"{fig['episodes_kept']}/{fig['episodes_total']}",
           "figures": {k: round(v["median"], 3) for k, v in fig["figures"].items()}}
    print(f"{name}: {width} px, {fps} fps, {episodes} demos: recorded in {t_record:.0f} s; DAG {wall:.0f} s wall, "
          f"{res['core_s_per_demo']:.2f} core-s/demo (target at 1408 px <= 15), peak RSS {res['peak_rss_mb']:.0f} MB "
          f"(target <= 2048), cache {res['cache_mb_per_demo']:.1f} MB/demo = {res['cache_over_recording']:.2f}x the "
          f"recording's {res['recording_mb_per_demo']:.1f} MB (target <= 0.5)")
    print("  per stage (core-s/demo): " + ", ".join(f"{s} {v:.2f}" for s, v in per_stage.items()))
    print(f"  kept {res['kept']}; medians: " + ", ".join(f"{k} {v}" for k, v in res["figures"].items()))
    return res


def run(out: Path, episodes: int = 10) -> dict:
    out.mkdir(parents=True, exist_ok=True)
    return {name: _one(out, name, episodes) for name in SETTINGS}
