"""Raw recordings: discovery and content digests.

A recording's digest is the sha256 over its files' relative paths and contents
(sorted), so it does not depend on where the folder lies. Digests are memoised by
(absolute path, size, mtime) in ``<cache>/digests.json``: a memo, never a key.
"""
from __future__ import annotations

import hashlib
import os
from pathlib import Path

from .hashing import code_fingerprint, file_digest, hash_parts, read_json_dict, write_json_atomic
from .stage import EpisodeSource


class DigestMemo:
    def __init__(self, path: Path | None):
        self.path = path
        self.data: dict[str, list] = read_json_dict(path) if path is not None else {}
        self.dirty = False

    def file_digest(self, p: Path) -> str:
        st = p.stat()
        k = str(p.resolve())
        hit = self.data.get(k)
        if hit and hit[0] == st.st_size and hit[1] == st.st_mtime_ns:
            return hit[2]
        h = hashlib.sha256()
        with open(p, "rb") as f:
            for block in iter(lambda: f.read(1 << 20), b""):
                h.update(block)
        d = h.hexdigest()
        self.data[k] = [st.st_size, st.st_mtime_ns, d]
        self.dirty = True
        return d

    def save(self) -> None:
        if self.path is None or not self.dirty:
            return
        write_json_atomic(self.path, self.data)
        self.dirty = False


SIDECARS = "sidecars"  # <recording>/sidecars/<name>/: outputs of models run beside a recording


def _digest_files(root: Path, files: list[Path], memo: DigestMemo) -> str:
    h = hashlib.sha256()
    for p in files:
        h.update(p.relative_to(root).as_posix().encode() + b"\0" + memo.file_digest(p).encode() + b"\n")
    return h.hexdigest()


def _visible_files(folder: Path) -> list[Path]:
    return sorted(p for p in folder.rglob("*")
                  if p.is_file() and not any(part.startswith(".") for part in p.relative_to(folder).parts))


def folder_digest(folder: Path, memo: DigestMemo) -> str:
    """Content digest of every file under ``folder`` (hidden files and ``sidecars/`` excluded: a stage that
    reads a sidecar declares it, and its key takes that sidecar's digest, ``sidecar_digests``)."""
    files = [p for p in _visible_files(folder) if p.relative_to(folder).parts[0] != SIDECARS]
    if not files:
        raise FileNotFoundError(f"recording {folder} holds no files")
    return _digest_files(folder, files, memo)


def sidecar_digests(folder: Path, memo: DigestMemo) -> tuple[tuple[str, str], ...]:
    """(name, content digest) of each ``folder/sidecars/<name>/`` that holds files, sorted by name."""
    root = folder / SIDECARS
    if not root.is_dir():
        return ()
    out = []
    for d in sorted(x for x in root.iterdir() if x.is_dir() and not x.name.startswith(".")):
        files = _visible_files(d)
        if files:
            out.append((d.name, _digest_files(d, files, memo)))
    return tuple(out)


def discover_folders(recordings: str, memo: DigestMemo | None = None, params=None) -> list[EpisodeSource]:
    """Default discovery: each sub-folder of ``recordings`` is one episode, id = folder name."""
    root = Path(recordings)
    if not root.is_dir():
        raise FileNotFoundError(f"recordings folder {root} does not exist")
    memo = memo or DigestMemo(None)
    out = []
    for d in sorted(p for p in root.iterdir() if p.is_dir() and not p.name.startswith((".", "_"))):
        out.append(EpisodeSource(episode_id=d.name, path=str(d.resolve()), digest=folder_digest(d, memo)))
    return out


def recordings_signature(recordings: str) -> str:
    """What a discovery can see of a recordings folder, cheaply: each entry's name and resolved path and,
    under it, every file's relative path, size and modification time (stat only, nothing read)."""
    root = Path(recordings)
    parts = []
    for d in sorted(root.iterdir()) if root.is_dir() else ():
        if d.name.startswith((".", "_")):  # skipped by every discovery (a simulated task's .store/ is here)
            continue
        real = d.resolve()
        files = []
        for dirpath, _, names in os.walk(real):  # plain strings: a no-op run stats every recording's files
            rel = os.path.relpath(dirpath, real)
            for n in names:
                try:
                    st = os.stat(os.path.join(dirpath, n))
                except OSError:
                    continue
                files.append((n if rel == "." else os.path.join(rel, n), st.st_size, st.st_mtime_ns))
        parts.append((d.name, str(real), sorted(files)))
    return hash_parts("recordings", str(root.resolve()), parts)


def discover_memoised(disc, recordings: str, memo: DigestMemo, params, path: Path) -> list[EpisodeSource]:
    """``disc(recordings, memo, params)``, reused while the recordings' signature, the discovery's code (its
    module and what that imports) and its parameters are what they were (the memo file ``path``): a no-op
    run then reads no recording."""
    import dataclasses
    import inspect

    try:
        key = hash_parts("discover", f"{disc.__module__}.{disc.__qualname__}", code_fingerprint(disc.__module__),
                         file_digest(Path(inspect.getsourcefile(disc))), params, recordings_signature(recordings))
    except (ImportError, TypeError, OSError):
        return disc(recordings, memo, params)
    saved = read_json_dict(path)
    hit = saved.get(recordings)
    if isinstance(hit, dict) and hit.get("key") == key:
        try:
            return [EpisodeSource(d["episode_id"], d["path"], d["digest"], d["segment"],
                                  tuple(tuple(x) for x in d.get("sidecars", ()))) for d in hit["sources"]]
        except (KeyError, TypeError):
            pass
    srcs = disc(recordings, memo, params)
    saved[recordings] = {"key": key, "sources": [dataclasses.asdict(x) for x in srcs]}
    try:
        write_json_atomic(path, saved)
    except OSError:
        pass  # a memo only
    return srcs
