"""The run cache: one Zarr v3 group per (stage, key), written atomically.

Layout: ``<root>/<stage>/<key[:2]>/<key>.zarr/`` with the arrays, the attributes in the
group's attributes, and ``commit.json`` (written last, before the rename) holding each
array's shape, dtype and content digest. An entry exists only once renamed into place
with a readable commit record; reads verify each array against its digest, so a
corrupt entry raises ``CorruptEntry`` and is recomputed instead of read.
"""
from __future__ import annotations

import contextlib
import json
import os
import shutil
import time
import uuid
from pathlib import Path
from typing import Any

import numpy as np
import zarr
from zarr.storage import MemoryStore

from .hashing import array_digest, canonical_json, sha256_text
from .stage import Output

COMMIT = "commit.json"


class CorruptEntry(RuntimeError):
    def __init__(self, path: Path, cause: str):
        super().__init__(f"corrupt cache entry {path}: {cause}")
        self.path = path


def _chunks(a: np.ndarray) -> tuple[int, ...]:
    """Chunk along the first axis so that a chunk is about 4 MB."""
    if a.ndim == 0:
        return ()
    row = max(1, a[0].nbytes if a.shape[0] else 1)
    n = int(max(1, min(a.shape[0], (4 << 20) // row)))
    return (n,) + tuple(max(1, s) for s in a.shape[1:])


def write_group(path: Path, arrays: dict[str, np.ndarray], attrs: dict[str, Any]) -> dict[str, Any]:
    """Write arrays and attrs as a Zarr v3 group at ``path`` (a folder that does not yet exist, or is
    replaced); return their digest record. Zarr encodes the group in memory and its keys are then written as
    the files a ``LocalStore`` would hold: Zarr's local store costs a thread round trip a file, 3-5 ms of CPU an
    array, which made publishing a store of a thousand episodes take 17 s (docs/benchmarks.md)."""
    encoded: dict[str, Any] = {}
    g = zarr.create_group(MemoryStore(encoded), zarr_format=3, attributes=json.loads(canonical_json(attrs)))
    record = {}
    for name, a in sorted(arrays.items()):
        a = np.asarray(a)
        if a.dtype == object:
            raise TypeError(f"array {name!r} has dtype object; stages must return numeric arrays")
        g.create_array(name, data=a, chunks=_chunks(a), fill_value=0)
        record[name] = {"shape": list(a.shape), "dtype": a.dtype.str, "digest": array_digest(a)}
    path = Path(path)
    shutil.rmtree(path, ignore_errors=True)
    for key in sorted(encoded):  # "zarr.json", "<array>/zarr.json", "<array>/c/0/0", ...
        f = path / key
        f.parent.mkdir(parents=True, exist_ok=True)
        f.write_bytes(encoded[key].to_bytes())
    return record


class Entry:
    """A committed cache entry. ``entry["name"]`` reads and verifies one array."""

    def __init__(self, path: Path, commit: dict[str, Any]):
        self.path = path
        self.commit = commit
        self._group = None

    @property
    def key(self) -> str:
        return self.commit["key"]

    @property
    def drop(self) -> str | None:
        return self.commit.get("drop")

    @property
    def group(self) -> zarr.Group:
        if self._group is None:
            self._group = zarr.open_group(str(self.path), mode="r", zarr_format=3)
        return self._group

    @property
    def attrs(self) -> dict[str, Any]:
        try:
            attrs = dict(self.group.attrs)
        except Exception as e:  # noqa: BLE001 - any read failure means corruption
            raise CorruptEntry(self.path, f"attributes unreadable ({e})") from e
        if sha256_text(canonical_json(attrs)) != self.commit["attrs_digest"]:
            raise CorruptEntry(self.path, "attributes differ from the commit record")
        return attrs

    def names(self) -> list[str]:
        return sorted(self.commit["arrays"])

    def __contains__(self, name: str) -> bool:
        return name in self.commit["arrays"]

    def __getitem__(self, name: str) -> np.ndarray:
        rec = self.commit["arrays"].get(name)
        if rec is None:
            raise KeyError(f"entry {self.path} has no array {name!r}; it has {self.names()}")
        try:
            a = self.group[name][...]
        except Exception as e:  # noqa: BLE001
            raise CorruptEntry(self.path, f"array {name!r} unreadable ({type(e).__name__}: {e})") from e
        a = np.asarray(a).reshape(rec["shape"])
        if array_digest(a) != rec["digest"]:
            raise CorruptEntry(self.path, f"array {name!r} does not match its digest")
        return a

    def arrays(self) -> dict[str, np.ndarray]:
        return {n: self[n] for n in self.names()}


class CacheStore:
    def __init__(self, root: str | os.PathLike):
        self.root = Path(root)

    def path(self, stage: str, key: str) -> Path:
        return self.root / stage / key[:2] / f"{key}.zarr"

    def lookup(self, stage: str, key: str) -> dict[str, Any] | None:
        """The commit record of a committed entry, else None (missing, partial or unreadable)."""
        p = self.path(stage, key) / COMMIT
        try:
            commit = json.loads(p.read_text())
        except (FileNotFoundError, NotADirectoryError):
            return None
        except (json.JSONDecodeError, UnicodeDecodeError, OSError):
            return None
        return commit if commit.get("key") == key else None

    def has(self, stage: str, key: str) -> bool:
        return self.lookup(stage, key) is not None

    def open(self, stage: str, key: str) -> Entry:
        commit = self.lookup(stage, key)
        if commit is None:
            raise KeyError(f"no committed entry for stage {stage!r} key {key[:12]}")
        return Entry(self.path(stage, key), commit)

    def write(self, stage: str, key: str, out: Output, meta: dict[str, Any], overwrite: bool = False) -> Entry:
        """Write ``out`` atomically: into a temporary folder, commit record last, then rename."""
        final = self.path(stage, key)
        tmp_dir = self.root / stage / ".tmp"
        tmp_dir.mkdir(parents=True, exist_ok=True)
        tmp = tmp_dir / f"{key}-{uuid.uuid4().hex}.zarr"
        try:
            record = write_group(tmp, out.arrays, out.attrs)
            commit = {
                "key": key,
                "stage": stage,
                "arrays": record,
                "attrs_digest": sha256_text(canonical_json(out.attrs)),
                "drop": out.drop,
                **meta,
            }
            with open(tmp / COMMIT, "w") as f:
                json.dump(commit, f, sort_keys=True)
                f.flush()
                os.fsync(f.fileno())
            final.parent.mkdir(parents=True, exist_ok=True)
            if final.exists():
                if not overwrite and self.has(stage, key):
                    shutil.rmtree(tmp, ignore_errors=True)  # someone else committed the same key
                    return self.open(stage, key)
                trash = tmp_dir / f"trash-{uuid.uuid4().hex}"
                with contextlib.suppress(FileNotFoundError):  # another writer may have moved it first
                    os.rename(final, trash)
                placed = self._rename_into_place(tmp, final, stage, key)
                shutil.rmtree(trash, ignore_errors=True)
            else:
                placed = self._rename_into_place(tmp, final, stage, key)
        except OSError as e:
            shutil.rmtree(tmp, ignore_errors=True)
            if self.has(stage, key) and not overwrite:  # a concurrent run committed the same key: same content
                return self.open(stage, key)
            raise OSError(e.errno, f"cache entry {stage}/{key[:16]}: not written under {self.root} "
                                   f"({e.strerror or e}; a full disk or a file-size limit?): nothing was committed "
                                   "and the run can be resumed") from e
        except BaseException:
            shutil.rmtree(tmp, ignore_errors=True)
            raise
        return Entry(final, commit) if placed else self.open(stage, key)

    def _rename_into_place(self, tmp: Path, final: Path, stage: str, key: str) -> bool:
        """``tmp`` -> ``final`` (True); when another run put the same key there first, its entry stands (same
        key, same content) and ``tmp`` is discarded (False)."""
        try:
            os.rename(tmp, final)
            return True
        except OSError:
            if self.has(stage, key):
                shutil.rmtree(tmp, ignore_errors=True)
                return False
            raise

    def delete(self, stage: str, key: str) -> None:
        p = self.path(stage, key)
        if p.exists():
            trash = self.root / stage / ".tmp" / f"trash-{uuid.uuid4().hex}"
            trash.parent.mkdir(parents=True, exist_ok=True)
            os.rename(p, trash)
            shutil.rmtree(trash, ignore_errors=True)

    def entries(self) -> list[tuple[str, str, Path]]:
        """All committed-looking entries as (stage, key, path)."""
        out = []
        if not self.root.exists():
            return out
        for stage_dir in sorted(p for p in self.root.iterdir() if p.is_dir()):
            for p in sorted(stage_dir.glob("??/*.zarr")):
                out.append((stage_dir.name, p.name[: -len(".zarr")], p))
        return out

    def gc(self, keep: set[tuple[str, str]], tmp_age_s: float = 3600.0, dry_run: bool = False) -> dict[str, int]:
        """Delete entries not in ``keep`` and abandoned temporary folders older than ``tmp_age_s``."""
        removed = kept = tmp = 0
        freed = 0
        for stage, key, p in self.entries():
            if (stage, key) in keep:
                kept += 1
                continue
            freed += sum(f.stat().st_size for f in p.rglob("*") if f.is_file())
            removed += 1
            if not dry_run:
                self.delete(stage, key)
        now = time.time()
        for t in self.root.glob("*/.tmp/*"):
            if now - t.stat().st_mtime > tmp_age_s:
                tmp += 1
                if not dry_run:
                    shutil.rmtree(t, ignore_errors=True)
        return {"removed": removed, "kept": kept, "tmp_removed": tmp, "bytes_freed": freed}
