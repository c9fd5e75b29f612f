"""Engine benchmarks: a no-op rerun of 100 episodes, 2 local workers against ``--scheduler sync``, and a store of
1012 small episode groups written by ``pipeline.cache.write_group`` against Zarr's own local store."""
from __future__ import annotations

import shutil
import subprocess
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO / "tests"))

from engine_helpers import env_with, make_project, newest  # noqa: E402


def _cli(root: Path, *args: str) -> float:
    cmd = [sys.executable, "-m", "pipeline.cli", "dataset", "--task", "toy", "--root", str(root), "--quiet", *args]
    t0 = time.perf_counter()
    r = subprocess.run(cmd, env=env_with(REPO / "tests"), capture_output=True, text=True)
    dt = time.perf_counter() - t0
    if r.returncode:
        raise RuntimeError(r.stderr)
    return dt


def run(out: Path) -> dict:
    shutil.rmtree(out, ignore_errors=True)
    res = {}
    # 1. no-op rerun of 100 episodes (whole CLI process: interpreter start, imports, planning), the
    # up-to-date check against planning every key (--full), alternating
    root = make_project(out / "noop", 100)
    first = _cli(root, "--scheduler", "sync")
    planned, checked = [], []
    for _ in range(3):
        planned.append(_cli(root, "--full"))
        checked.append(_cli(root))
    m = newest(root)
    assert all(len(s["computed"]) == 0 for s in m["stages"].values())
    res["noop_100_first_s"] = round(first, 2)
    res["noop_100_rerun_s"] = round(min(checked), 2)
    res["noop_100_planned_s"] = round(min(planned), 2)
    print(f"first build of 100 toy episodes (sync): {first:.2f} s; no-op rerun: {min(checked):.2f} s "
          f"(best of 3, target <= 1 s), planning every key (--full) {min(planned):.2f} s: "
          f"{min(checked) / min(planned):.2f}x")
    # 2. CPU-bound stage, 20 episodes: 2 LocalCluster workers against sync (cluster start-up included)
    work = ["--set", "scale.work=1000000"]
    sync_root, local_root = make_project(out / "sync", 20), make_project(out / "local", 20)
    t_sync = _cli(sync_root, "--scheduler", "sync", *work)
    t_local = _cli(local_root, "--scheduler", "local", "--workers", "2", *work)
    ms, ml = newest(sync_root), newest(local_root)
    per_ep = ms["stages"]["scale"]["task_seconds"] / 20
    warm = ms["wall_s"] / (ml["wall_s"] - ml["executor_start_s"])
    res.update(sync_20_s=round(t_sync, 2), local2_20_s=round(t_local, 2), speedup=round(t_sync / t_local, 2),
               scale_s_per_episode=round(per_ep, 3), cluster_start_s=ml["executor_start_s"],
               speedup_excluding_startup=round(warm, 2))
    print(f"20 episodes, CPU-bound stage {per_ep:.2f} s/episode: sync {t_sync:.2f} s, 2 local workers "
          f"{t_local:.2f} s (start-up included): speed-up {t_sync / t_local:.2f}x (target >= 1.6x); cluster start-up "
          f"{ml['executor_start_s']:.1f} s, speed-up of the run itself {warm:.2f}x")
    # 3. a store's worth of small groups (bread's: 92 demonstrations x 11 augmentations, 3 arrays each):
    # write_group (Zarr encodes in memory; the keys written as files) against Zarr's LocalStore, alternating
    res.update(_group_writes(out / "groups"))
    return res


def _group_writes(out: Path, n: int = 1012) -> dict:
    import json

    import numpy as np
    import zarr

    from pipeline.cache import _chunks, write_group
    from pipeline.hashing import canonical_json

    rng = np.random.default_rng(0)
    groups = [{"object_points": rng.normal(size=(9, 3)).astype(np.float32),
               "actions": rng.normal(size=(64, 10)).astype(np.float32),
               "gravity": rng.normal(size=3).astype(np.float32)} for _ in range(n)]
    attrs = {"source_episode": "ep0000", "quality": {"triangulation_mm": 6.9, "kept": True}, "augmentation": "none"}

    def zarr_local(path: Path, arrays: dict) -> None:
        g = zarr.open_group(str(path), mode="w", zarr_format=3)
        g.attrs.update(json.loads(canonical_json(attrs)))
        for name, a in sorted(arrays.items()):
            g.create_array(name, shape=a.shape, dtype=a.dtype, chunks=_chunks(a), fill_value=0)[...] = a

    times: dict[str, list[float]] = {"write_group": [], "zarr_local": []}
    for _ in range(2):
        for name, fn in (("zarr_local", zarr_local), ("write_group", lambda p, a: write_group(p, a, attrs))):
            shutil.rmtree(out, ignore_errors=True)
            t0 = time.perf_counter()
            for i, arrays in enumerate(groups):
                fn(out / f"ep{i:04d}", arrays)
            times[name].append(time.perf_counter() - t0)
    shutil.rmtree(out, ignore_errors=True)
    ours, theirs = min(times["write_group"]), min(times["zarr_local"])
    print(f"{n} episode groups of 3 small arrays: write_group {ours:.2f} s, Zarr's LocalStore {theirs:.2f} s "
          f"(best of 2, alternating): {theirs / ours:.2f}x")
    return {"groups": n, "write_group_s": round(ours, 2), "zarr_local_s": round(theirs, 2),
            "group_write_speedup": round(theirs / ours, 2)}
