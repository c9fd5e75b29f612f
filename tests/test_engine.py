"""The engine on a small DAG of real numpy stages: caching, invalidation, atomicity, failures, Dask."""
from __future__ import annotations

import json
import os
import shutil
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from engine_helpers import (copy_toy_package, counts, make_project, newest, run, run_subprocess, store_arrays,
                            env_with)
from pipeline.cache import CacheStore
from pipeline.cli import main as cli_main
from pipeline.hashing import canonical_json, code_fingerprint, hash_parts
from pipeline.store import read_store

STAGES = ["load", "scale", "smooth", "stats", "finish"]


def test_rerun_with_nothing_changed_computes_nothing(tmp_path):
    make_project(tmp_path, 5)
    rc, m1 = run(tmp_path)
    assert rc == 0
    assert counts(m1) == {n: (5, 0) for n in STAGES}
    rc, m2 = run(tmp_path, "--full")  # plans every key (without it the up-to-date check stops first)
    assert rc == 0
    assert counts(m2) == {n: (0, 5) for n in STAGES}
    assert m2["published"]["written"] is False
    assert m2["executor"].endswith("(not started)")  # no cluster, no task for a no-op rerun


def test_a_rerun_with_nothing_changed_stops_at_its_signature_and_any_change_plans_again(tmp_path, capsys):
    make_project(tmp_path, 3)
    runs_dir = tmp_path / "datasets/toy/runs"
    n_manifests = lambda: len(list(runs_dir.glob("*.json")))  # noqa: E731
    assert run(tmp_path)[0] == 0 and n_manifests() == 1
    capsys.readouterr()
    assert run(tmp_path)[0] == 0
    assert "up to date" in capsys.readouterr().out and n_manifests() == 1  # nothing planned, nothing written
    rec = tmp_path / "recordings/toy"
    spec = tmp_path / "datasets/toy/task.toml"
    changes = {
        "a recording's content": lambda: np.save(rec / "ep001/signal.npy", np.zeros(40)),
        "a new recording": lambda: (rec / "ep003").mkdir() or np.save(rec / "ep003/signal.npy", np.ones(40)),
        "the task spec's parameters": lambda: spec.write_text(spec.read_text() + '[params]\n"scale.factor" = 3.0\n'),
        "the published store": lambda: shutil.rmtree(tmp_path / "datasets/toy/dataset.zarr"),
    }
    for what, change in changes.items():
        change()
        before = n_manifests()
        assert run(tmp_path)[0] == 0
        assert n_manifests() == before + 1, what  # a planned run
        assert "up to date" not in capsys.readouterr().out, what
        assert run(tmp_path)[0] == 0 and "up to date" in capsys.readouterr().out, what
    for args in (["--set", "smooth.window=5"], ["--episodes", "2"], ["--full"]):  # other arguments: planned
        before = n_manifests()
        run(tmp_path, *args)
        assert n_manifests() == before + 1 and "up to date" not in capsys.readouterr().out, args
    assert run(tmp_path)[0] == 0 and "up to date" in capsys.readouterr().out  # a clean --full run left its record
    (rec / "ep002/BROKEN").touch()  # a failing run leaves no record: the next one plans again, however alike
    assert run(tmp_path)[0] == 1
    assert not (tmp_path / "datasets/toy/.uptodate.json").exists()
    (rec / "ep002/BROKEN").unlink()
    assert run(tmp_path)[0] == 0 and "up to date" not in capsys.readouterr().out
    m = newest(tmp_path)  # planned: ep002's work from before the marker is found in the cache
    assert not m["failed"] and "ep002" in m["stages"]["load"]["cached"]


def test_parameter_change_recomputes_exactly_the_stage_and_downstream_and_reverting_reuses(tmp_path):
    make_project(tmp_path, 4)
    run(tmp_path)
    before = store_arrays(tmp_path)
    rc, m = run(tmp_path, "--set", "smooth.window=5")
    assert rc == 0
    assert counts(m) == {"load": (0, 4), "scale": (0, 4), "smooth": (4, 0), "stats": (4, 0), "finish": (4, 0)}
    changed = store_arrays(tmp_path)
    assert not np.array_equal(changed["ep000"]["z"], before["ep000"]["z"])
    rc, m = run(tmp_path)  # back to the default: every result is already in the cache
    assert counts(m) == {n: (0, 4) for n in STAGES}
    assert m["published"]["written"] is True  # the store holds the default-parameter data again
    after = store_arrays(tmp_path)
    for e in before:
        np.testing.assert_array_equal(after[e]["z"], before[e]["z"])


def test_dry_run_says_what_and_why_without_computing(tmp_path, capsys):
    make_project(tmp_path, 3)
    run(tmp_path)
    n_manifests = len(list((tmp_path / "datasets/toy/runs").glob("*.json")))
    rc = cli_main(["dataset", "--task", "toy", "--root", str(tmp_path), "--dry-run", "--set", "scale.factor=3"])
    out = capsys.readouterr().out
    assert rc == 0
    assert "scale: 3 to compute" in out and "factor: 2.0 -> 3.0" in out
    assert "smooth: 3 to compute" in out and "upstream changed: scale" in out
    assert "load: 0 to compute, 3 cached" in out
    assert len(list((tmp_path / "datasets/toy/runs").glob("*.json"))) == n_manifests  # nothing was run
    assert counts(run(tmp_path, "--full")[1])["scale"] == (0, 3)  # the dry run computed nothing


def test_editing_a_stage_recomputes_it_and_its_downstream(tmp_path):
    """A code edit recomputes the stage and what follows; the store's content key follows the data only: an
    edit that changes no output (x 1.0) keeps it (the policies trained on it stay valid), one that does (x 2.0)
    changes it. The store is rewritten both times, with the new provenance."""
    pkg = copy_toy_package(tmp_path / "pkg")
    root = make_project(tmp_path / "proj", 3)
    assert run_subprocess(root, pkg).returncode == 0
    store = root / "datasets" / "toy" / "dataset.zarr"
    key0, build0 = (read_store(store)[0][k] for k in ("content_key", "build_key"))
    smooth = pkg / "toy_dag" / "smooth.py"
    source = smooth.read_text()
    smooth.write_text(source.replace("mode=\"same\")", "mode=\"same\") * 1.0"))
    r = run_subprocess(root, pkg)
    assert r.returncode == 0, r.stderr
    m = newest(root)
    assert counts(m) == {"load": (0, 3), "scale": (0, 3), "smooth": (3, 0), "stats": (3, 0), "finish": (3, 0)}
    attrs = read_store(store)[0]
    assert m["published"]["written"] and not m["published"]["content_changed"]
    assert attrs["content_key"] == key0 and attrs["build_key"] != build0
    smooth.write_text(source.replace("mode=\"same\")", "mode=\"same\") * 2.0"))
    assert run_subprocess(root, pkg).returncode == 0
    assert newest(root)["published"]["content_changed"] and read_store(store)[0]["content_key"] != key0


def test_fingerprint_follows_project_imports(tmp_path, monkeypatch):
    pkg = tmp_path / "fp_pkg"
    pkg.mkdir()
    (pkg / "__init__.py").write_text("")
    (pkg / "helper.py").write_text("K = 1\n")
    (pkg / "st.py").write_text("from .helper import K\nimport numpy\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    a = code_fingerprint("fp_pkg.st")
    (pkg / "helper.py").write_text("K = 2\n")
    b = code_fingerprint("fp_pkg.st")
    assert a != b
    (pkg / "helper.py").write_text("K = 1\n")
    assert code_fingerprint("fp_pkg.st") == a


def test_fingerprints_kept_between_processes_are_used_only_for_the_same_files(tmp_path, monkeypatch):
    """The memo a run leaves (cache/fingerprints.json) serves the next process while every covered module
    resolves to the same file with the same text; a memo of another checkout's file, or of an edited one,
    is not used."""
    import pipeline.hashing as hashing

    pkg = tmp_path / "fp_memo"
    pkg.mkdir()
    (pkg / "__init__.py").write_text("")
    (pkg / "st.py").write_text("K = 1\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    monkeypatch.setattr(hashing, "_FINGERPRINTS", {})
    right = code_fingerprint("fp_memo.st")
    memo = tmp_path / "fingerprints.json"
    hashing.save_fingerprints(memo)
    saved = json.loads(memo.read_text())["fp_memo.st"]
    monkeypatch.setattr(hashing, "_FINGERPRINTS", {})
    hashing.load_fingerprints(memo)
    assert code_fingerprint("fp_memo.st") == right
    # the same module name, recorded at another checkout's file with a stale fingerprint: walked again
    other = tmp_path / "other" / "st.py"
    other.parent.mkdir()
    other.write_text("K = 1\n")
    memo.write_text(json.dumps({"fp_memo.st": {"covered": [["fp_memo.st", str(other), saved["covered"][0][2]]],
                                               "fingerprint": "stale"}}))
    monkeypatch.setattr(hashing, "_FINGERPRINTS", {})
    hashing.load_fingerprints(memo)
    assert code_fingerprint("fp_memo.st") == right
    # an edited file: walked again
    hashing.save_fingerprints(memo)
    (pkg / "st.py").write_text("K = 2\n")
    monkeypatch.setattr(hashing, "_FINGERPRINTS", {})
    hashing.load_fingerprints(memo)
    assert code_fingerprint("fp_memo.st") != right


def test_discovery_is_reused_until_the_recordings_change(tmp_path):
    """A no-op run takes its episodes from cache/discover.json; a changed recording or a new one is seen."""
    make_project(tmp_path, 3)
    run(tmp_path)
    assert (tmp_path / "cache" / "discover.json").exists()
    rc, m = run(tmp_path, "--full")  # planned (a plain rerun would stop at the up-to-date check)
    assert counts(m) == {n: (0, 3) for n in STAGES}
    np.save(tmp_path / "recordings/toy/ep001/signal.npy", np.cos(np.arange(40) * 0.3))  # new content
    d = tmp_path / "recordings/toy/ep003"
    d.mkdir()
    np.save(d / "signal.npy", np.arange(40) * 0.01)
    rc, m = run(tmp_path)
    assert rc == 0
    assert sorted(m["stages"]["load"]["computed"]) == ["ep001", "ep003"] and len(m["stages"]["load"]["cached"]) == 2


def test_keys_do_not_depend_on_dict_order_or_location(tmp_path):
    assert canonical_json({"b": 1, "a": [1.5, {"y": 2, "x": 3}]}) == canonical_json({"a": [1.5, {"x": 3, "y": 2}], "b": 1})
    assert hash_parts({"a": 1, "b": 2}) == hash_parts({"b": 2, "a": 1})
    with pytest.raises(TypeError, match="paths must not enter"):
        canonical_json({"p": tmp_path})
    # two projects in different folders with the same recordings produce the same keys
    a, b = make_project(tmp_path / "a", 3), make_project(tmp_path / "b" / "deeper", 3)
    ka = {n: s["keys"] for n, s in run(a)[1]["stages"].items()}
    kb = {n: s["keys"] for n, s in run(b)[1]["stages"].items()}
    assert ka == kb


def test_failing_episode_is_recorded_and_the_others_finish_on_a_local_cluster(tmp_path, capsys):
    make_project(tmp_path, 5)
    (tmp_path / "recordings/toy/ep002/BROKEN").touch()
    rc, m = run(tmp_path, "--workers", "2", scheduler="local")
    assert rc == 1
    assert m["executor"] == "local(2 workers)"
    assert [(f["stage"], f["episode"]) for f in m["failed"]] == [("load", "ep002")]
    assert "recording ep002 is marked broken" in m["failed"][0]["error"]
    assert "signal.npy" in m["failed"][0]["error"]
    assert m["stages"]["scale"]["skipped"] == ["ep002"]
    assert sorted(store_arrays(tmp_path)) == ["ep000", "ep001", "ep003", "ep004"]
    assert "FAILED load / ep002" in capsys.readouterr().out
    (tmp_path / "recordings/toy/ep002/BROKEN").unlink()  # fixed recording: only its work is done
    rc, m = run(tmp_path)
    assert rc == 0
    assert m["stages"]["load"]["computed"] == ["ep002"] and m["stages"]["scale"]["computed"] == ["ep002"]
    assert sorted(store_arrays(tmp_path)) == ["ep000", "ep001", "ep002", "ep003", "ep004"]


def test_a_lost_worker_is_retried(tmp_path):
    make_project(tmp_path, 4)
    (tmp_path / "recordings/toy/ep001/CRASH_ONCE").touch()
    rc, m = run(tmp_path, "--workers", "2", scheduler="local")
    assert rc == 0, m["failed"]
    assert not (tmp_path / "recordings/toy/ep001/CRASH_ONCE").exists()  # the first attempt really died
    assert sorted(store_arrays(tmp_path)) == ["ep000", "ep001", "ep002", "ep003"]


def test_fan_in_drop_excludes_episodes_from_downstream_and_store(tmp_path):
    make_project(tmp_path, 5)  # episode i has mean ~ 2 * i after scaling
    rc, m = run(tmp_path, "--set", "stats.max_mean=5")
    assert rc == 0
    dropped = {d["episode"] for d in m["stages"]["stats"]["dropped"]}
    assert dropped == {"ep003", "ep004"}
    assert sorted(store_arrays(tmp_path)) == ["ep000", "ep001", "ep002"]
    assert set(m["stages"]["finish"]["skipped"]) == dropped


def _committed(root: Path, stage: str) -> set[str]:
    store = CacheStore(root / "cache")
    return {json.loads((p / "commit.json").read_text())["episode"] for s, k, p in store.entries() if s == stage
            and (p / "commit.json").exists()}


def test_sigkill_half_way_then_resume_recomputes_no_finished_work(tmp_path):
    pkg = copy_toy_package(tmp_path / "pkg")
    ref = make_project(tmp_path / "ref", 10)
    assert run_subprocess(ref, pkg, "--set", "scale.sleep_s=0.2").returncode == 0
    root = make_project(tmp_path / "proj", 10)
    cmd = [sys.executable, "-m", "pipeline.cli", "dataset", "--task", "toy", "--root", str(root), "--scheduler",
           "sync", "--quiet", "--set", "scale.sleep_s=0.2"]
    proc = subprocess.Popen(cmd, env=env_with(pkg), stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    deadline = time.time() + 60
    while len(_committed(root, "scale")) < 4 and time.time() < deadline:
        time.sleep(0.02)
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    done_before = {s: _committed(root, s) for s in STAGES}
    assert 4 <= len(done_before["scale"]) < 10, done_before
    r = run_subprocess(root, pkg, "--set", "scale.sleep_s=0.2")
    assert r.returncode == 0, r.stderr
    m = newest(root)
    for s in ("load", "scale", "smooth"):
        computed = set(m["stages"][s]["computed"])
        assert not computed & done_before[s], f"{s} recomputed finished episodes"
        assert computed | done_before[s] == {f"ep{i:03d}" for i in range(10)}
    a, b = store_arrays(ref), store_arrays(root)
    assert sorted(a) == sorted(b)
    for e in a:
        assert a[e]["z"].tobytes() == b[e]["z"].tobytes()


def test_partial_and_corrupt_entries_are_never_read(tmp_path):
    make_project(tmp_path, 3)
    run(tmp_path)
    ref = store_arrays(tmp_path)
    store = CacheStore(tmp_path / "cache")
    # a partial write (no commit record, left in .tmp by a killed writer) and an uncommitted folder in place
    m = newest(tmp_path)
    key = m["stages"]["smooth"]["keys"]["ep001"]
    entry = store.path("smooth", key)
    chunk = next(p for p in sorted((entry / "z").rglob("*")) if p.is_file() and p.name != "zarr.json")
    chunk.write_bytes(b"\x00garbage" * 4)  # corrupt after commit
    rc, m = run(tmp_path, "--force", "finish")
    assert rc == 0
    assert m["stages"]["smooth"]["computed"] == ["ep001"]  # detected on read, recomputed
    out = store_arrays(tmp_path)
    for e in ref:
        np.testing.assert_array_equal(out[e]["z"], ref[e]["z"])
    # an entry without its commit record does not count as cached
    (store.path("scale", m["stages"]["scale"]["keys"]["ep002"]) / "commit.json").unlink()
    rc, m = run(tmp_path, "--full")  # the store is whole, so only a planned run looks into the cache
    assert m["stages"]["scale"]["computed"] == ["ep002"]
    assert m["stages"]["smooth"]["computed"] == []  # same result, same keys downstream


def test_only_runs_one_stage_and_force_recomputes_it(tmp_path):
    make_project(tmp_path, 3)
    rc, m = run(tmp_path, "--only", "scale")
    assert rc == 0 and set(m["stages"]) == {"load", "scale"}
    assert not (tmp_path / "datasets/toy/dataset.zarr").exists()
    rc, m = run(tmp_path, "--only", "scale", "--force", "scale")
    assert counts(m) == {"load": (0, 3), "scale": (3, 0)}


def test_cache_gc_keeps_what_the_latest_run_uses(tmp_path, capsys):
    make_project(tmp_path, 3)
    run(tmp_path, "--set", "smooth.window=5")
    run(tmp_path)
    n_before = len(CacheStore(tmp_path / "cache").entries())
    assert cli_main(["cache", "gc", "--root", str(tmp_path)]) == 0
    left = CacheStore(tmp_path / "cache").entries()
    assert len(left) < n_before
    assert counts(run(tmp_path, "--full")[1]) == {n: (0, 3) for n in STAGES}  # nothing the latest run used was removed
    assert "removed" in capsys.readouterr().out


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_existing_dask_cluster_gives_identical_keys_and_bytes_to_sync(tmp_path):
    pkg = copy_toy_package(tmp_path / "pkg")
    port = _free_port()
    env = env_with(pkg)
    env["OMP_NUM_THREADS"] = "1"
    bindir = Path(sys.executable).parent
    procs = [subprocess.Popen([str(bindir / "dask"), "scheduler", "--host", "127.0.0.1", "--port", str(port),
                               "--no-dashboard"], env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)]
    try:
        addr = f"tcp://127.0.0.1:{port}"
        time.sleep(1.0)
        for _ in range(2):
            procs.append(subprocess.Popen([str(bindir / "dask"), "worker", addr, "--nthreads", "1", "--nworkers", "1",
                                           "--no-dashboard"], env=env, stdout=subprocess.DEVNULL,
                                          stderr=subprocess.DEVNULL))
        from distributed import Client

        with Client(addr, timeout="30s") as c:
            c.wait_for_workers(2, timeout=60)
        a = make_project(tmp_path / "dist", 6)
        b = make_project(tmp_path / "sync", 6)
        ra = run_subprocess(a, pkg, scheduler=addr, timeout=180)
        assert ra.returncode == 0, ra.stderr
        assert run_subprocess(b, pkg).returncode == 0
        ma, mb = newest(a), newest(b)
        assert ma["executor"] == f"dask({addr})"
        assert {n: s["keys"] for n, s in ma["stages"].items()} == {n: s["keys"] for n, s in mb["stages"].items()}
        sa, sb = store_arrays(a), store_arrays(b)
        for e in sb:
            assert sa[e]["z"].tobytes() == sb[e]["z"].tobytes()
        ca = {(s, k): json.loads((p / "commit.json").read_text())["arrays"] for s, k, p in CacheStore(a / "cache").entries()}
        cb = {(s, k): json.loads((p / "commit.json").read_text())["arrays"] for s, k, p in CacheStore(b / "cache").entries()}
        assert ca == cb  # every array of every entry byte-identical (same digests)
    finally:
        for p in reversed(procs):
            p.terminate()
        for p in procs:
            try:
                p.wait(timeout=10)
            except subprocess.TimeoutExpired:
                p.kill()


def test_a_sidecar_enters_only_the_key_of_the_stage_that_reads_it(tmp_path, capsys):
    """``sidecars/<name>/`` beside a recording: left out of the recording's digest (the first stage stays
    cached when one is added or changed) and in the key of the stage that declares it."""
    root = make_project(tmp_path, 3, dag="toy_dag.dag:build_sidecar")
    rc, m = run(root)
    assert rc == 0 and counts(m) == {"load": (3, 0), "scale": (3, 0), "offset": (3, 0)}
    side = root / "recordings/toy/ep001/sidecars/bias"
    side.mkdir(parents=True)
    (side / "value.txt").write_text("5")
    rc = cli_main(["dataset", "--task", "toy", "--root", str(root), "--dry-run"])
    out = capsys.readouterr().out
    assert rc == 0 and "load: 0 to compute, 3 cached" in out and "offset: 1 to compute" in out
    rc, m = run(root)
    assert counts(m) == {"load": (0, 3), "scale": (0, 3), "offset": (1, 2)}
    y = store_arrays(root)
    base = np.load(root / "recordings/toy/ep001/signal.npy") * 2.0
    np.testing.assert_allclose(y["ep001"]["y"], base + 5.0)
    (side / "value.txt").write_text("7")
    rc = cli_main(["dataset", "--task", "toy", "--root", str(root), "--dry-run"])
    assert "sidecar changed: bias" in capsys.readouterr().out
    rc, m = run(root)
    assert counts(m) == {"load": (0, 3), "scale": (0, 3), "offset": (1, 2)}
    np.testing.assert_allclose(store_arrays(root)["ep001"]["y"], base + 7.0)


def _dataset_cmd(root: Path, *args: str) -> list[str]:
    return [sys.executable, "-m", "pipeline.cli", "dataset", "--task", "toy", "--root", str(root),
            "--scheduler", "sync", "--quiet", *args]


def test_two_runs_on_one_cache_at_once_end_with_one_whole_store(tmp_path):
    """Two `egozero dataset` processes on the same project and cache at the same time: both succeed, every
    entry verifies, and a third run finds everything cached and the store up to date."""
    make_project(tmp_path, 12, length=20000)
    env = env_with(Path(__file__).resolve().parent)
    procs = [subprocess.Popen(_dataset_cmd(tmp_path), env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                              text=True) for _ in range(2)]
    outs = [p.communicate(timeout=300) for p in procs]
    assert [p.returncode for p in procs] == [0, 0], [o[1][-2000:] for o in outs]
    cache = CacheStore(tmp_path / "cache")
    entries = cache.entries()
    assert len(entries) == 12 * len(STAGES) + 1  # per stage and episode, and the fan-in stage's task-level entry
    for stage, key, _ in entries:
        e = cache.open(stage, key)
        for name in e.names():
            e[name]  # every array read against its digest
    assert not list((tmp_path / "cache").glob("*/.tmp/*.zarr"))  # no temporary entry left behind
    rc, m = run(tmp_path, "--full")
    assert rc == 0 and all(c == 0 for c, _ in counts(m).values()) and m["published"]["written"] is False
    assert len(store_arrays(tmp_path)) == m["published"]["episodes"]


def test_a_write_that_cannot_complete_fails_its_entry_cleanly_and_the_run_resumes(tmp_path):
    """A write the OS refuses (here a real file-size limit, RLIMIT_FSIZE, standing for a full disk) fails the
    entries being written with a message naming the entry and the cause; nothing half-written is committed or
    left behind, and a run without the limit then computes them."""
    make_project(tmp_path, 3, length=400_000)  # 3.2 MB per episode: beyond the limit below
    script = ("import resource, signal, sys; signal.signal(signal.SIGXFSZ, signal.SIG_IGN); "
              "resource.setrlimit(resource.RLIMIT_FSIZE, (128 * 1024, 128 * 1024)); "
              "from pipeline.cli import main; sys.exit(main(sys.argv[1:]))")
    cmd = _dataset_cmd(tmp_path)
    proc = subprocess.run([sys.executable, "-c", script, *cmd[3:]], env=env_with(Path(__file__).resolve().parent),
                          capture_output=True, text=True, timeout=300)
    assert proc.returncode == 1, proc.stderr[-2000:]
    failed = newest(tmp_path)["failed"]
    assert {f["episode"] for f in failed} == {"ep000", "ep001", "ep002"}
    assert all(f["stage"] == "load" and "cache entry load/" in f["error"] and "nothing was committed" in f["error"]
               and "File too large" in f["error"] for f in failed), failed
    cache = CacheStore(tmp_path / "cache")
    assert not [e for e in cache.entries() if e[0] == "load"]
    assert not list((tmp_path / "cache").glob("*/.tmp/*.zarr"))
    rc, m = run(tmp_path)
    assert rc == 0 and counts(m)["load"] == (3, 0)


def test_a_worker_killed_for_memory_is_retried_then_reported_and_the_batch_goes_on(tmp_path):
    """A recording whose task passes the worker's memory limit: its worker is killed by the nanny each time,
    the task is retried, then recorded as failed with the reason; the other episodes finish and publish."""
    import dask

    make_project(tmp_path, 4)
    (tmp_path / "recordings/toy/ep002/HOG").touch()
    with dask.config.set({"distributed.scheduler.allowed-failures": 1}):
        rc, m = run(tmp_path, "--workers", "2", "--worker-memory", "400MB", scheduler="local")
    assert rc == 1
    assert [(f["stage"], f["episode"]) for f in m["failed"]] == [("load", "ep002")]
    assert "worker lost" in m["failed"][0]["error"] and "memory limit" in m["failed"][0]["error"]
    assert "while it ran alone" in m["failed"][0]["error"]  # the others queued on its worker were run again
    assert sorted(store_arrays(tmp_path)) == ["ep000", "ep001", "ep003"]
    assert "EGOZERO_WORKER_MEMORY" not in os.environ  # the limit was this run's only


def test_store_content_key_follows_the_data_not_where_it_came_from(tmp_path):
    """Same arrays and attributes: same content key, whatever the provenance or the recordings' folder names;
    one changed value: another."""
    from pipeline.store import write_store

    z = np.arange(12, dtype=np.float32).reshape(3, 4)

    def key(name, z, source, provenance):
        write_store(tmp_path / name, {"ep0": ({"z": z}, {"source_recording": source, "n": 3})},
                    {"task": "toy", "provenance": provenance}, episode_build_attrs=("source_recording",))
        return read_store(tmp_path / name)[0]["content_key"]

    k = key("a.zarr", z, "folder-a", {"smooth": "fp1"})
    assert key("b.zarr", z.copy(), "folder-b", {"smooth": "fp2"}) == k
    z2 = z.copy()
    z2[1, 1] += 1e-3
    assert key("c.zarr", z2, "folder-a", {"smooth": "fp1"}) != k


def test_a_group_written_through_memory_holds_the_files_zarr_itself_writes(tmp_path):
    """``write_group`` encodes in memory and writes the keys as files: the same files, byte for byte, as Zarr's
    own local store writes for the same arrays and attributes (large, empty, boolean and integer arrays), and
    they read back through Zarr; a folder already there is replaced, not merged."""
    import zarr

    from pipeline.cache import _chunks, write_group

    rng = np.random.default_rng(3)
    arrays = {"frames": rng.integers(0, 255, (40, 64, 64, 3), dtype=np.uint8),
              "big": rng.normal(size=(9000, 70)), "empty": np.zeros((0, 3), np.float32),
              "mask": rng.random(17) > 0.5, "ids": np.arange(5, dtype=np.int64)}
    attrs = {"b": [1, 2.5, "x"], "a": {"nested": None}}
    (tmp_path / "ours" / "stale").mkdir(parents=True)
    record = write_group(tmp_path / "ours", arrays, attrs)
    ref = zarr.open_group(str(tmp_path / "zarr"), mode="w", zarr_format=3)
    ref.attrs.update(json.loads(canonical_json(attrs)))
    for name, a in sorted(arrays.items()):
        z = ref.create_array(name, shape=a.shape, dtype=a.dtype, chunks=_chunks(a), fill_value=0)
        if a.size:
            z[...] = a

    def files(root):
        return {str(f.relative_to(root)): f.read_bytes() for f in sorted(root.rglob("*")) if f.is_file()}

    ours, theirs = files(tmp_path / "ours"), files(tmp_path / "zarr")
    assert sorted(ours) == sorted(theirs) and len(ours) > 2 * len(arrays)
    assert "big/c/1/0" in ours  # 5 MB: more than one chunk
    assert all(ours[k] == theirs[k] for k in ours)
    g = zarr.open_group(str(tmp_path / "ours"), mode="r")
    assert dict(g.attrs) == json.loads(canonical_json(attrs))
    for name, a in arrays.items():
        assert np.array_equal(g[name][...], a) and g[name].dtype == a.dtype
        assert record[name]["shape"] == list(a.shape)


def test_the_manifest_says_where_the_wall_time_went(tmp_path):
    """Each batch of per-episode stages between fan-ins, each fan-in and the publish step get their wall
    seconds; the batches' computed counts add up to the stages' computed entries."""
    make_project(tmp_path, 4)
    rc, m = run(tmp_path)
    assert rc == 0
    phases = m["phases"]
    assert [p["stages"] for p in phases] == [["load", "scale", "smooth"], ["stats"], ["finish"]]
    assert all(p["wall_s"] >= 0 for p in phases) and m["publish_s"] > 0
    assert sum(p["wall_s"] for p in phases) + m["publish_s"] <= m["wall_s"]
    assert sum(p["computed"] for p in phases) == sum(len(s["computed"]) for s in m["stages"].values()) + 1
    from pipeline.cli import summary

    line = next(x for x in summary(m).splitlines() if x.startswith("wall "))
    assert "s load..smooth" in line and "s stats" in line and "s finish" in line and line.endswith("s publish)")


def test_fingerprinting_finds_each_module_where_the_import_system_would_without_importing_it():
    import importlib.util

    from pipeline.hashing import _module_file

    names = ["pipeline.cli", "stages.dag", "sim_eval.tasks", "sim_eval.tasks.broom", "sim_eval.recorder.record",
             "policies.model", "geometry.se3"]
    code = ("import sys, json; from pipeline.hashing import _module_file, code_fingerprint; "
            f"files = [str(_module_file(n)) for n in {names!r}]; code_fingerprint('sim_eval.tasks.broom'); "
            "print(json.dumps([files, sorted(m for m in sys.modules if m.startswith(('sim_eval', 'scipy', 'mujoco')))]))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True, cwd=Path(__file__).resolve().parents[1])
    files, imported = json.loads(out.stdout)
    assert imported == []  # not the task package (whose base imports SciPy), not MuJoCo
    assert files == [str(Path(importlib.util.find_spec(n).origin)) for n in names]
    assert _module_file("pipeline.no_such_module") is None
