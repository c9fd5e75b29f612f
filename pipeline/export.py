"""``egozero export``: the final store as a LeRobot dataset (codebase v3.0), or as the native Zarr store.

    egozero export --task bread --format lerobot --out exports/bread_lerobot
    egozero export --task bread --format zarr --out exports/bread.zarr

LeRobot layout written here with pyarrow and numpy alone (LeRobot itself is not a dependency; the test
suite loads the export with LeRobot 0.4.4's own ``LeRobotDataset``):

- ``meta/info.json``: codebase_version "v3.0", fps, features, path templates, totals, splits;
- ``meta/stats.json``: min, max, mean, std, count, q01, q10, q50, q90, q99 per numeric feature;
- ``meta/tasks.parquet``: the task's description as the index, ``task_index`` its column;
- ``meta/episodes/chunk-000/file-000.parquet``: one row per episode (its row range in the data file, and
  the EgoZero episode id, source demonstration and augmentation);
- ``data/chunk-000/file-000.parquet``: one row per step.

Features of a step t of an episode whose store arrays are ``object_points`` (N, 3) and ``actions`` (T, 7):

- ``observation.environment_state`` (3N,): the object points, flattened point by point (x, y, z), the
  same for every step of the episode (EgoZero finds them once, before the grasp);
- ``observation.state`` (7,): the hand's action point at t, ``actions[t]`` (thumb xyz, index xyz, gripper);
- ``action`` (7,): the next action point, ``actions[t + 1]`` (the last one repeated at the end);
- ``observation.gravity`` (3,): the unit gravity direction in the episode's frame, where the store has it.

So EgoZero's training sample at t (a history of h action points ending at t, a chunk of l actions after
it) is ``delta_timestamps={"observation.state": [-(h-1)/fps, ..., 0], "action": [0, ..., (l-1)/fps]}``.
Every array is in its episode's first camera frame (OpenCV axes, metres), as in the store. The action
points are spatial steps (stationary ones removed, subsampled), not samples of a clock: ``fps`` (10) is a
nominal policy rate that makes LeRobot's timestamps and windows line up with step indices.
"""
from __future__ import annotations

import argparse
import json
import shutil
import uuid
from pathlib import Path
from typing import Any

import numpy as np


CODEBASE_VERSION = "v3.0"
NOMINAL_FPS = 10
QUANTILES = (0.01, 0.10, 0.50, 0.90, 0.99)
DATA_PATH = "data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet"


def _vector_features(point_names: list[str], action_keys: list[str], with_gravity: bool) -> dict[str, dict]:
    feats = {
        "observation.environment_state": {
            "dtype": "float32", "shape": [3 * len(point_names)],
            "names": [f"{p}.{a}" for p in point_names for a in "xyz"]},
        "observation.state": {"dtype": "float32", "shape": [len(action_keys)], "names": list(action_keys)},
        "action": {"dtype": "float32", "shape": [len(action_keys)], "names": list(action_keys)},
    }
    if with_gravity:
        feats["observation.gravity"] = {"dtype": "float32", "shape": [3], "names": ["x", "y", "z"]}
    return feats


SCALAR_FEATURES = {
    "timestamp": {"dtype": "float32", "shape": [1], "names": None},
    "frame_index": {"dtype": "int64", "shape": [1], "names": None},
    "episode_index": {"dtype": "int64", "shape": [1], "names": None},
    "index": {"dtype": "int64", "shape": [1], "names": None},
    "task_index": {"dtype": "int64", "shape": [1], "names": None},
}


def episode_rows(object_points: np.ndarray, actions: np.ndarray, gravity: np.ndarray | None) -> dict[str, np.ndarray]:
    """One episode's per-step feature arrays: each (T, D) float32 (see the module docstring).

    object_points: (N, 3); actions: (T, 7); gravity: (3,) or None."""
    T = len(actions)
    if T < 1:
        raise ValueError("an episode with no actions cannot be exported")
    nxt = np.concatenate([actions[1:], actions[-1:]], axis=0)
    rows = {
        "observation.environment_state": np.repeat(object_points.reshape(1, -1), T, axis=0),
        "observation.state": actions,
        "action": nxt,
    }
    if gravity is not None:
        rows["observation.gravity"] = np.repeat(np.asarray(gravity).reshape(1, 3), T, axis=0)
    return {k: np.ascontiguousarray(v, dtype=np.float32) for k, v in rows.items()}


def feature_stats(values: np.ndarray) -> dict[str, list]:
    """LeRobot's per-feature statistics of ``values`` (M, D): each a list of D numbers (count: [M])."""
    v = np.asarray(values, dtype=np.float64).reshape(len(values), -1)
    out = {"min": v.min(0), "max": v.max(0), "mean": v.mean(0), "std": v.std(0)}
    for q in QUANTILES:
        out[f"q{int(round(q * 100)):02d}"] = np.quantile(v, q, axis=0)
    res = {k: x.tolist() for k, x in out.items()}
    res["count"] = [int(len(v))]
    return res


def write_lerobot(store_path: Path, out: Path, description: str | None = None, repo_id: str | None = None,
                  fps: int = NOMINAL_FPS, cache_root: Path | None = None, frames: bool = False,
                  augmented: bool = True) -> dict[str, Any]:
    """Write the store at ``store_path`` as a LeRobot v3.0 dataset folder ``out`` (replaced atomically);
    ``description`` is LeRobot's task string (default: the task's name). ``frames``: every step also carries
    its source demonstration's first Aria RGB frame (``observation.images.aria_first_frame``, JPEG, read from
    the run cache at ``cache_root`` through the store's provenance). ``augmented=False``: the source
    demonstrations only (an augmented copy's points are rotated; its frame would not be).

    Returns the info.json dictionary."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    from .store import read_store

    store_path, out = Path(store_path), Path(out)
    if not store_path.exists():
        raise FileNotFoundError(f"no dataset store {store_path}: build it with `egozero dataset --task <task>`")
    attrs, arrays, ep_attrs = read_store(store_path)
    if not arrays:
        raise ValueError(f"{store_path}: the store holds no episodes")
    point_names = list(attrs.get("point_names") or [])
    action_keys = list(attrs.get("action_keys") or [])
    task = str(attrs.get("task", ""))
    description = description or task
    ids = sorted(e for e in arrays if augmented or ep_attrs[e].get("augmentation", "none") == "none")
    if not ids:
        raise ValueError(f"{store_path}: no unaugmented episodes to export")
    with_gravity = all("gravity" in arrays[e] for e in ids)
    first_frames = _first_frames(store_path, attrs, ep_attrs, ids, cache_root) if frames else None
    for eid in ids:
        a = arrays[eid]
        for name in ("object_points", "actions"):
            if name not in a:
                raise ValueError(f"{store_path}: episode {eid} lacks {name!r}")
        if a["object_points"].shape != (len(point_names), 3):
            raise ValueError(f"{store_path}: episode {eid} object_points {a['object_points'].shape}, "
                             f"expected ({len(point_names)}, 3) from point_names")
        if a["actions"].ndim != 2 or a["actions"].shape[1] != len(action_keys):
            raise ValueError(f"{store_path}: episode {eid} actions {a['actions'].shape}, expected (T, {len(action_keys)})")
    vec_feats = _vector_features(point_names, action_keys, with_gravity)
    image_feats = {}
    if first_frames is not None:
        h, w = next(iter(first_frames.values()))[1].shape[:2]
        image_feats[IMAGE_KEY] = {"dtype": "image", "shape": [h, w, 3], "names": ["height", "width", "channel"]}

    columns: dict[str, list[np.ndarray]] = {k: [] for k in vec_feats}
    scalars: dict[str, list[np.ndarray]] = {k: [] for k in SCALAR_FEATURES}
    images: list[bytes] = []
    episodes = []
    start = 0
    for i, eid in enumerate(ids):
        a = arrays[eid]
        rows = episode_rows(a["object_points"], a["actions"], a.get("gravity") if with_gravity else None)
        T = len(a["actions"])
        for k in vec_feats:
            columns[k].append(rows[k])
        scalars["frame_index"].append(np.arange(T, dtype=np.int64))
        scalars["timestamp"].append((np.arange(T) / fps).astype(np.float32))
        scalars["episode_index"].append(np.full(T, i, np.int64))
        scalars["index"].append(np.arange(start, start + T, dtype=np.int64))
        scalars["task_index"].append(np.zeros(T, np.int64))
        if first_frames is not None:
            images.extend([first_frames[str(ep_attrs[eid].get("source_episode", eid))][0]] * T)
        at = ep_attrs[eid]
        episodes.append({
            "episode_index": i, "tasks": [description], "length": T,
            "data/chunk_index": 0, "data/file_index": 0,
            "dataset_from_index": start, "dataset_to_index": start + T,
            "meta/episodes/chunk_index": 0, "meta/episodes/file_index": 0,
            "egozero/episode_id": eid, "egozero/source_episode": str(at.get("source_episode", eid)),
            "egozero/augmentation": str(at.get("augmentation", "none"))})
        start += T

    tmp = out.parent / f".{out.name}.tmp-{uuid.uuid4().hex}"
    try:
        (tmp / "meta" / "episodes" / "chunk-000").mkdir(parents=True)
        (tmp / "data" / "chunk-000").mkdir(parents=True)
        data_cols: dict[str, pa.Array] = {}
        stats: dict[str, dict] = {}
        for k, parts in columns.items():
            v = np.concatenate(parts, axis=0)
            data_cols[k] = pa.FixedSizeListArray.from_arrays(pa.array(v.reshape(-1), pa.float32()), v.shape[1])
            stats[k] = feature_stats(v)
        for k, parts in scalars.items():
            v = np.concatenate(parts)
            data_cols[k] = pa.array(v)
            stats[k] = feature_stats(v.reshape(-1, 1))
        if first_frames is not None:
            data_cols[IMAGE_KEY] = pa.StructArray.from_arrays(
                [pa.array(images, pa.binary()), pa.array([None] * len(images), pa.string())], ["bytes", "path"])
            stats[IMAGE_KEY] = _image_stats([rgb for _, rgb in first_frames.values()])
        pq.write_table(pa.table(data_cols), tmp / DATA_PATH.format(chunk_index=0, file_index=0))
        ep_table = pa.table({k: [e[k] for e in episodes] for k in episodes[0]})
        pq.write_table(ep_table, tmp / "meta" / "episodes" / "chunk-000" / "file-000.parquet")
        # tasks.parquet: the task string is the (pandas) index, task_index its column
        tasks = pa.table({"task_index": pa.array([0], pa.int64()), "task": pa.array([description])})
        tasks = tasks.replace_schema_metadata({b"pandas": json.dumps({
            "index_columns": ["task"], "column_indexes": [], "columns": [
                {"name": "task_index", "field_name": "task_index", "pandas_type": "int64", "numpy_type": "int64",
                 "metadata": None},
                {"name": "task", "field_name": "task", "pandas_type": "unicode", "numpy_type": "object",
                 "metadata": None}], "pandas_version": "2.0.0"}).encode()})
        pq.write_table(tasks, tmp / "meta" / "tasks.parquet")
        info = {
            "codebase_version": CODEBASE_VERSION, "robot_type": "egozero_hand_points",
            "total_episodes": len(ids), "total_frames": start, "total_tasks": 1,
            "chunks_size": 1000, "data_files_size_in_mb": 100, "video_files_size_in_mb": 200,
            "fps": fps, "splits": {"train": f"0:{len(ids)}"},
            "data_path": DATA_PATH, "video_path": None,
            "features": {**vec_feats, **image_feats, **SCALAR_FEATURES},
            "egozero": {"task": task, "store": str(store_path), "store_content_key": attrs.get("content_key", ""),
                        "frame": attrs.get("frame", ""), "point_names": point_names,
                        "repo_id": repo_id or f"egozero/{task}"},
        }
        (tmp / "meta" / "info.json").write_text(json.dumps(info, indent=2))
        (tmp / "meta" / "stats.json").write_text(json.dumps(stats))
        from .store import swap_in  # Zarr: imported only where a store is written (a CLI start stays light)

        swap_in(tmp, out)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return info


IMAGE_KEY = "observation.images.aria_first_frame"


def _first_frames(store_path: Path, attrs: dict, ep_attrs: dict, ids: list[str], cache_root: Path | None
                  ) -> dict[str, tuple[bytes, np.ndarray]]:
    """Source demonstration id -> (its first RGB frame as JPEG bytes, the frame (H, W, 3) uint8)."""
    from .cache import CacheStore

    if cache_root is None:
        raise ValueError("the first frames come from the run cache: give its folder (cache_root)")
    keys = attrs.get("episode_keys") or {}
    cache = CacheStore(cache_root)
    out = {}
    for src in sorted({str(ep_attrs[e].get("source_episode", e)) for e in ids}):
        key = keys.get(src, {}).get("ingest")
        if key is None or not cache.has("ingest", key):
            raise FileNotFoundError(f"{store_path}: episode {src}'s ingest entry is not in the cache {cache_root} "
                                    "(rebuild it with `egozero dataset`, or export without --frames)")
        rgb = np.asarray(cache.open("ingest", key)["first_rgb"])
        out[src] = (jpeg_bytes(rgb), rgb)
    return out


def jpeg_bytes(rgb: np.ndarray, quality: int = 90) -> bytes:
    """An RGB image (H, W, 3) uint8 as JPEG bytes."""
    import cv2

    ok, buf = cv2.imencode(".jpg", np.ascontiguousarray(rgb[..., ::-1]), [cv2.IMWRITE_JPEG_QUALITY, quality])
    if not ok:
        raise RuntimeError(f"JPEG encoding of a {rgb.shape} image failed")
    return buf.tobytes()


def _image_stats(frames: list[np.ndarray]) -> dict[str, list]:
    """LeRobot's per-channel image statistics (each (3, 1, 1), values in [0, 1]) of the frames (H, W, 3)
    uint8, from every 8th pixel along each axis (LeRobot samples images for its statistics too)."""
    pixels = np.concatenate([f[::8, ::8].reshape(-1, 3) for f in frames]) / 255.0
    res = {k: np.reshape(v, (3, 1, 1)).tolist() for k, v in feature_stats(pixels).items() if k != "count"}
    res["count"] = [int(len(frames))]
    return res


def write_zarr(store_path: Path, out: Path) -> None:
    """Copy the native store to ``out`` (replaced atomically)."""
    store_path, out = Path(store_path), Path(out)
    if not store_path.exists():
        raise FileNotFoundError(f"no dataset store {store_path}: build it with `egozero dataset --task <task>`")
    tmp = out.parent / f".{out.name}.tmp-{uuid.uuid4().hex}"
    try:
        shutil.copytree(store_path, tmp)
        from .store import swap_in

        swap_in(tmp, out)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise


def cmd_export(args: argparse.Namespace) -> int:
    from .tasks import Layout

    layout = Layout.from_env(args.root)
    store = layout.dataset_dir(args.task) / args.store
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    if args.format == "lerobot":
        from .tasks import load_task

        info = write_lerobot(store, out, load_task(layout, args.task).description or None, args.repo_id, cache_root=layout.cache, frames=args.frames,
                             augmented=not args.unaugmented)
        print(f"wrote {out}: LeRobot {info['codebase_version']}, {info['total_episodes']} episodes, "
              f"{info['total_frames']} frames (load: LeRobotDataset({info['egozero']['repo_id']!r}, root={str(out)!r}))")
    else:
        write_zarr(store, out)
        print(f"wrote {out}: the native Zarr store")
    return 0


def add_parser(sub: Any) -> None:
    p = sub.add_parser("export", help="write a task's final store as a LeRobot v3.0 dataset (or copy the Zarr store)")
    p.add_argument("--task", required=True)
    p.add_argument("--root", default=None, help="project root (default: . or $EGOZERO_ROOT)")
    p.add_argument("--store", default="dataset.zarr", help="the store's name in datasets/<task>/")
    p.add_argument("--format", choices=("lerobot", "zarr"), default="lerobot")
    p.add_argument("--out", required=True, help="the folder to write (replaced)")
    p.add_argument("--repo-id", default=None, help="the repo id recorded in info.json (default egozero/<task>)")
    p.add_argument("--frames", action="store_true",
                   help="every step also carries its demonstration's first Aria frame (JPEG; ~50 kB per step at 512 px)")
    p.add_argument("--unaugmented", action="store_true", help="the source demonstrations only, not their augmented copies")
    p.set_defaults(func=cmd_export)
