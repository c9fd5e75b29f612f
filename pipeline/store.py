"""The final store ``datasets/<task>/dataset.zarr``, written atomically (temporary folder, then rename).

Layout: ``episodes/<id>/<array>`` with per-episode attributes; root attributes hold
the task, the provenance (every stage's fingerprint and parameters, each episode's
keys) and anything the DAG's publish step adds.
"""
from __future__ import annotations

import os
import shutil
import uuid
from pathlib import Path
from typing import Any

import numpy as np

from .cache import write_group
from .hashing import hash_parts
import zarr


# root attributes that say how a store was made, not what it holds: left out of its content key
BUILD_ATTRS = ("content_key", "build_key", "provenance", "episode_keys", "versions")


def content_key(records: dict[str, dict[str, Any]], episode_attrs: dict[str, dict[str, Any]],
                root_attrs: dict[str, Any], episode_build_attrs: tuple[str, ...] = ()) -> str:
    """A store's content key: the digest of what it holds (every episode's arrays, by their digests, and
    attributes but ``episode_build_attrs``; the root attributes but ``BUILD_ATTRS``), not of how it was made.
    A stage edit that changes no output (a refactor, a speed-up) keeps it, so the policies trained on the
    store stay valid."""
    return hash_parts("store-content",
                      sorted((e, r, {k: v for k, v in episode_attrs[e].items() if k not in episode_build_attrs})
                             for e, r in records.items()),
                      {k: v for k, v in root_attrs.items() if k not in BUILD_ATTRS})


def write_store(path: Path, episodes: dict[str, tuple[dict[str, np.ndarray], dict[str, Any]]],
                root_attrs: dict[str, Any], episode_build_attrs: tuple[str, ...] = ()) -> None:
    """Write ``episodes`` (id -> (arrays, attrs)) and ``root_attrs`` to ``path``, replacing it atomically.
    The root attribute ``content_key`` is computed here (``content_key``) unless ``root_attrs`` gives one;
    ``episode_build_attrs``: episode attributes that name where an episode came from (a recording's folder),
    left out of it."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.parent / f".{path.name}.tmp-{uuid.uuid4().hex}"
    try:
        root = zarr.open_group(str(tmp), mode="w", zarr_format=3)
        root.create_group("episodes")
        records = {}
        for eid, (arrays, attrs) in sorted(episodes.items()):
            records[eid] = write_group(tmp / "episodes" / eid, arrays, attrs)
        if "content_key" not in root_attrs:
            root_attrs = {**root_attrs, "content_key": content_key(records, {e: a for e, (_, a) in episodes.items()},
                                                                   root_attrs, episode_build_attrs)}
        root.attrs.update(root_attrs)
        swap_in(tmp, path)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise


def swap_in(tmp: Path, path: Path, tries: int = 20) -> None:
    """Rename ``tmp`` onto ``path``, moving the present one aside first. Two runs publishing at once (the
    same content key, so the same content) both end with a whole store at ``path``: if the other one moved
    or replaced it in between, move again."""
    for _ in range(tries):
        old = path.parent / f".{path.name}.old-{uuid.uuid4().hex}"
        try:
            os.rename(path, old)
        except FileNotFoundError:
            pass
        try:
            os.rename(tmp, path)
        except OSError:  # another writer's store landed at path after we moved the previous one
            shutil.rmtree(old, ignore_errors=True)
            continue
        shutil.rmtree(old, ignore_errors=True)
        return
    raise OSError(f"{path}: could not be replaced (another writer kept replacing it)")


def read_store(path: Path) -> tuple[dict[str, Any], dict[str, dict[str, np.ndarray]], dict[str, dict[str, Any]]]:
    """(root attrs, episode id -> arrays, episode id -> attrs)."""
    root = zarr.open_group(str(path), mode="r")
    eps = root["episodes"]
    arrays, attrs = {}, {}
    for eid in sorted(eps.group_keys()):
        g = eps[eid]
        arrays[eid] = {n: g[n][...] for n in sorted(g.array_keys())}
        attrs[eid] = dict(g.attrs)
    return dict(root.attrs), arrays, attrs
