"""A no-op ``egozero dataset`` without planning: the signature of everything a run reads, checked first.

A run plans every (stage, episode) key before it touches any data, which needs every stage module
imported (SciPy, OpenCV, Zarr: seconds) and every cache entry looked up. When nothing that run reads has
changed since the last run that finished with no failure, its plan is known to be "every entry cached"
and the store it would publish is the one already there, so the command can say so and stop.

The signature covers, cheaply (file stats and digests of small files, no recording read):
- the task spec folder ``datasets/<task>/`` (its files' contents, except what runs write there: stores,
  reports, ``runs/``, hidden files), the command's ``--set`` overrides, ``--episodes``, ``--store``, ``--dag``;
- the code: the DAG module's fingerprint (every project module it imports, transitively, as the stages'
  keys take it) and the engine's own files (``pipeline/*.py``, which stage fingerprints leave out);
- the recordings folder's ``recordings_signature`` (each file's path, size and modification time: a
  touched file counts as changed, which is the safe side) and, where recordings are made on demand, the
  fingerprints a recording's key takes (the simulator's and every module that could define the task: the
  recorder re-records when that key changes);
- the published store itself (its folder's and top-level files' stats: a republished, deleted or
  replaced store is a change).

Anything else a stage might read is outside the keys too (see ``pipeline.hashing.code_fingerprint``).
``--full`` (or ``--force``, ``--only``, ``--dry-run``) always plans everything.
"""
from __future__ import annotations

import os
from pathlib import Path
from typing import Any

from .hashing import code_fingerprint, file_digest, hash_parts, read_json_dict, write_json_atomic
from .sources import recordings_signature

RECORD = ".uptodate.json"  # in datasets/<task>/ (git-ignored; a hidden file, outside the spec signature)


def _written_by_runs(name: str) -> bool:
    """A folder a run writes into a task's folder: stores, their temporary copies, reports, manifests."""
    return name.startswith((".", "report")) or name.endswith(".zarr") or name == "runs"


def _spec_files(task_dir: Path) -> list[tuple[str, str]]:
    out = []
    for dirpath, dirnames, names in os.walk(task_dir):
        rel = Path(dirpath).relative_to(task_dir)
        if rel == Path("."):
            dirnames[:] = [d for d in dirnames if not _written_by_runs(d)]
        dirnames.sort()
        for n in sorted(names):
            if not n.startswith(".") and not n.endswith(".zarr"):
                out.append(((rel / n).as_posix(), file_digest(Path(dirpath) / n)))
    return out


def _engine_files() -> list[tuple[str, str]]:
    here = Path(__file__).resolve().parent
    return [(p.name, file_digest(p)) for p in sorted(here.glob("*.py"))]


def store_stamp(store: Path) -> list[Any] | None:
    """The stats of a store's folder and its top-level entries (None: no store)."""
    try:
        st = store.stat()
        top = sorted([p.name, p.stat().st_size, p.stat().st_mtime_ns] for p in store.iterdir())  # JSON-alike
    except OSError:
        return None
    return [st.st_ino, st.st_mtime_ns, top]


def signature(task_dir: Path, dag_ref: str, recordings: Path, sets: list[str], episodes: int | None,
              store_name: str, record_on_demand: bool, task: str) -> str:
    """The digest of what a dataset run reads (the module docstring)."""
    parts: list[Any] = ["dataset-uptodate", task, dag_ref, code_fingerprint(dag_ref.partition(":")[0]),
                        _engine_files(), _spec_files(task_dir), list(sets), episodes, store_name,
                        str(recordings.resolve()), recordings_signature(str(recordings))]
    if record_on_demand:  # a recording's key: the simulator's fingerprint and its task module's
        parts += [code_fingerprint("sim_eval.recorder.record")]
        parts += [(m, code_fingerprint(m)) for m in _task_module_candidates(task)]
    return hash_parts(*parts)


def _task_module_candidates(task: str) -> list[str]:
    """Every module ``sim_eval.tasks.task_module`` could name for ``task``, found without importing the
    registry (whose ``base`` imports SciPy): its own module, the ``egozero.tasks`` entry points, the modules in
    ``$EGOZERO_TASK_MODULES``. A superset: a change to any of them counts."""
    from importlib.metadata import entry_points

    from .hashing import _module_file

    own = f"sim_eval.tasks.{task}"
    out = [own] if task.isidentifier() and _module_file(own) is not None else []
    out += sorted(ep.value for ep in entry_points(group="egozero.tasks"))
    env = (s.strip() for s in os.environ.get("EGOZERO_TASK_MODULES", "").split(","))
    out += [item.partition("=")[2] or item for item in env if item]
    return out


def check(task_dir: Path, sig: str) -> dict | None:
    """The saved record of the last clean run if ``sig`` is its signature and its store is unchanged."""
    rec = read_json_dict(task_dir / RECORD)
    if rec.get("signature") != sig or not rec.get("store"):
        return None
    if store_stamp(Path(rec["store"])) != rec.get("store_stamp"):
        return None
    return rec


def save(task_dir: Path, sig: str, store: Path, report: Path | None, manifest_started: str) -> None:
    """After a run that finished with no failure and published ``store``."""
    write_json_atomic(task_dir / RECORD, {
        "signature": sig, "store": str(store), "store_stamp": store_stamp(store),
        "report": str(report) if report is not None else None, "run_started_utc": manifest_started})


def forget(task_dir: Path) -> None:
    """A run that did not finish cleanly: the next one plans everything."""
    try:
        (task_dir / RECORD).unlink()
    except FileNotFoundError:
        pass
