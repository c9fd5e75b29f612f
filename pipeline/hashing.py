"""Canonical hashing: parameters, code fingerprints, array digests.

Keys never depend on absolute paths, dict order, time, process or machine: every
ingredient is reduced to canonical JSON (sorted keys, no whitespace, floats by
``repr``) or to the bytes of project source files read with normalised line endings.
"""
from __future__ import annotations

import ast
import dataclasses
import hashlib
import importlib.util
import json
import math
from pathlib import Path
from typing import Any

import numpy as np

# Engine modules: changing them never invalidates a stage's cached outputs.
ENGINE_MODULES = frozenset(
    f"pipeline.{m}"
    for m in ("hashing", "settings", "stage", "cache", "store", "sources", "executors", "runner", "tasks", "cli",
              "commands", "quiet", "export", "versions")
) | {"pipeline"}
# Top-level packages whose modules are followed when fingerprinting a stage.
PROJECT_PACKAGES = frozenset({"pipeline", "geometry", "stages", "sim_eval", "policies"})


def _canon(obj: Any) -> Any:
    if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        return {f.name: _canon(getattr(obj, f.name)) for f in dataclasses.fields(obj)}
    if isinstance(obj, dict):
        return {str(k): _canon(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_canon(v) for v in obj]
    if isinstance(obj, (np.integer,)):
        return int(obj)
    if isinstance(obj, (float, np.floating)):
        f = float(obj)
        if math.isnan(f) or math.isinf(f):
            return {"__float__": repr(f)}
        return f
    if isinstance(obj, np.ndarray):
        return {"__array__": array_digest(obj)}
    if isinstance(obj, Path):
        raise TypeError(f"paths must not enter a cache key (got {obj}); hash the file content instead")
    if obj is None or isinstance(obj, (bool, int, str)):
        return obj
    raise TypeError(f"cannot canonicalise {type(obj).__name__} for hashing: {obj!r}")


def canonical_json(obj: Any) -> str:
    """Canonical JSON text of ``obj`` (dataclasses become dicts, keys sorted)."""
    return json.dumps(_canon(obj), sort_keys=True, separators=(",", ":"), allow_nan=False)


def sha256_text(text: str) -> str:
    return hashlib.sha256(text.encode("utf-8")).hexdigest()


def hash_parts(*parts: Any) -> str:
    """sha256 of the canonical JSON of ``parts`` (a list)."""
    return sha256_text(canonical_json(list(parts)))


def file_digest(path: Path) -> str:
    """sha256 of a file's bytes; a missing file hashes as such (the stage then fails with its own error)."""
    try:
        return hashlib.sha256(Path(path).read_bytes()).hexdigest()
    except FileNotFoundError:
        return f"missing:{Path(path).name}"


def array_digest(a: np.ndarray) -> str:
    """Digest of an array's dtype, shape and C-order bytes."""
    a = np.ascontiguousarray(a)
    h = hashlib.sha256()
    h.update(f"{a.dtype.str}|{a.shape}|".encode())
    h.update(memoryview(a).cast("B") if a.size else b"")
    return h.hexdigest()


def _read_source(path: Path) -> str:
    return path.read_text(encoding="utf-8").replace("\r\n", "\n")


def _module_file(name: str) -> Path | None:
    """The source file of module ``name`` (None: not a module with Python source, e.g. a name imported from
    a module). A submodule is found in its package's folders without importing it or its parents
    (``importlib.util.find_spec`` of a submodule imports the parents, which for a project package can mean
    SciPy and MuJoCo)."""
    top, _, rest = name.partition(".")
    try:
        spec = importlib.util.find_spec(top)
    except (ImportError, ValueError):
        return None
    if spec is None:
        return None
    if not rest:
        return Path(spec.origin) if spec.origin and spec.origin.endswith(".py") else None
    dirs = [Path(d) for d in (spec.submodule_search_locations or ())]
    *pkgs, leaf = rest.split(".")
    for part in pkgs:
        dirs = [d / part for d in dirs if (d / part).is_dir()]  # a part that is a module: leaf is a name in it
    for d in dirs:
        for cand in (d / leaf / "__init__.py", d / f"{leaf}.py"):
            if cand.is_file():
                return cand
    return None


def _imports_of(module: str, path: Path, followed: frozenset[str]) -> list[str]:
    """Project modules imported by ``module`` (absolute and relative imports)."""
    tree = ast.parse(_read_source(path), filename=str(path))
    is_pkg = path.name == "__init__.py"
    package = module if is_pkg else module.rpartition(".")[0]
    out: list[str] = []
    for node in ast.walk(tree):
        names: list[str] = []
        if isinstance(node, ast.Import):
            names = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")
                base = base[: len(base) - (node.level - 1)] if node.level > 1 else base
                root = ".".join(base + ([node.module] if node.module else []))
            else:
                root = node.module or ""
            names = [root] + [f"{root}.{a.name}" for a in node.names]
        for n in names:
            if n.split(".")[0] in followed and _module_file(n) is not None:
                out.append(n)
    return out


def code_fingerprint(module: str) -> str:
    """Fingerprint of a stage's code.

    Covers the source text of the stage's module and, transitively, of every project
    module it imports (packages in ``PROJECT_PACKAGES`` plus the stage's own top-level
    package), except the engine modules. Not covered: third-party libraries and their
    versions, Python itself. Module names, not file paths, enter the hash.
    """
    memo = _FINGERPRINTS.get(module)
    if memo is not None and all(_digest(p) == d and _module_file(n) == p for n, p, d in memo[0]):
        return memo[1]
    followed = PROJECT_PACKAGES | {module.split(".")[0]}
    seen: dict[str, str] = {}
    covered: list[tuple[str, Path, str]] = []
    todo = [module]
    while todo:
        name = todo.pop()
        if name in seen or name in ENGINE_MODULES:
            continue
        path = _module_file(name)
        if path is None:
            raise ImportError(f"cannot locate the source of module {name!r} for fingerprinting")
        seen[name] = _digest(path)
        covered.append((name, path, seen[name]))
        memo_key = (name, seen[name], followed)
        if memo_key not in _IMPORTS:  # each file parsed once per process (stages share most imports)
            _IMPORTS[memo_key] = _imports_of(name, path, followed)
        todo.extend(_IMPORTS[memo_key])
    fp = hash_parts(sorted(seen.items()))
    _FINGERPRINTS[module] = (covered, fp)
    return fp


# module -> (the (module, file, sha256 of its source) it covered, fingerprint): the import graph is walked
# (parsed) once per module and reused while every covered module resolves to the same file with the same
# text (a recording key takes the simulator's fingerprint once per recording: 100 walks, 1,135 parses, for a
# no-op `make dataset`); load_fingerprints / save_fingerprints carry it from one process to the next
_FINGERPRINTS: dict[str, tuple[list[tuple[str, Path, str]], str]] = {}
_IMPORTS: dict[tuple[str, str, frozenset[str]], list[str]] = {}


def load_fingerprints(path: Path) -> None:
    """Take the fingerprints another process worked out from ``path`` (written by ``save_fingerprints``).
    Each is used only while every module it covered still resolves to the same file with the same text: a
    process then hashes those files instead of parsing them (a no-op ``egozero dataset`` walks 40)."""
    for module, rec in read_json_dict(path).items():
        if module not in _FINGERPRINTS and isinstance(rec, dict):
            try:
                _FINGERPRINTS[module] = ([(n, Path(f), d) for n, f, d in rec["covered"]], str(rec["fingerprint"]))
            except (KeyError, TypeError, ValueError):
                continue


def save_fingerprints(path: Path) -> None:
    """Write this process's fingerprints to ``path`` (atomically), beside those already there."""
    data = read_json_dict(path)
    for module, (covered, fp) in _FINGERPRINTS.items():
        data[module] = {"covered": [[n, str(f), d] for n, f, d in covered], "fingerprint": fp}
    write_json_atomic(path, data)


def read_json_dict(path: Path) -> dict[str, Any]:
    """A memo file's JSON object; {} when it is missing, unreadable or not an object."""
    try:
        data = json.loads(Path(path).read_text())
    except (OSError, ValueError):
        return {}
    return data if isinstance(data, dict) else {}


def write_json_atomic(path: Path, data: Any) -> None:
    """``data`` as JSON at ``path``: written beside it, then renamed over it (a reader never sees half)."""
    import os

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(f".tmp{os.getpid()}")
    tmp.write_text(json.dumps(data))
    os.replace(tmp, path)


def _digest(path: Path) -> str:
    try:
        return hashlib.sha256(_read_source(path).encode()).hexdigest()
    except OSError:
        return ""
