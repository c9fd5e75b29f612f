"""Per object, the triangulated points' error against the true keypoints (simulated recordings), dev and
test demonstrations apart: the figures by which a stage setting is chosen on dev and reported on test.

Reads the run cache of a store's newest full run (``egozero dataset --task T [--store NAME]``): the
``triangulate`` stage's points (before the shapes stage completes them), in the true first camera frame.

    python -m benchmarks.point_errors --task fruit [--store dataset_a.zarr] [--pool lemon,lime,tangerine]
"""
from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from geometry import se3
from pipeline.cache import CacheStore
from pipeline.runner import manifests
from stages.ground_truth import ground_truth
from stages.report import is_dev

REPO = Path(__file__).resolve().parent.parent


def store_manifest(dataset_dir: Path, store: str) -> dict:
    """The newest full run (not ``--only``) that published ``store``."""
    for p in reversed(manifests(dataset_dir)):
        m = json.loads(p.read_text())
        if not m.get("only") and m.get("published") and Path(m["published"]["path"]).name == store:
            return m
    raise FileNotFoundError(f"{dataset_dir}: no full run published {store}")


def point_errors(cache: CacheStore, manifest: dict) -> dict[tuple[str, str], float]:
    """(episode, label name) -> error (mm) of each triangulated point (NaN where triangulation failed)."""
    keys = {n: manifest["stages"][n]["keys"] for n in ("ingest", "correspondence", "triangulate")}
    out = {}
    for eid, key in sorted(keys["triangulate"].items()):
        if not cache.has("triangulate", key):
            continue  # dropped upstream
        ing, co, tri = cache.open("ingest", keys["ingest"][eid]), cache.open("correspondence", keys["correspondence"][eid]), \
            cache.open("triangulate", key)
        found = ground_truth(Path(ing.attrs["recording_path"]), ing["t_s"], 0.002)
        if found is None:
            raise ValueError(f"episode {eid}: its recording has no ground truth (a real recording)")
        gt, j, demo = found
        T_cam0_world = se3.inv(gt["T_world_cam"][j][0])
        for n, name in enumerate(co.attrs["label_names"]):
            truth = se3.apply(T_cam0_world, np.array(demo["keypoints_world_t0"][name])[None])[0]
            out[(eid, name)] = float(np.linalg.norm(tri["object_points"][n] - truth) * 1e3)
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--task", required=True)
    ap.add_argument("--store", default="dataset.zarr")
    ap.add_argument("--pool", default="", help="objects also reported together (comma-separated)")
    args = ap.parse_args(argv)
    m = store_manifest(REPO / "datasets" / args.task, args.store)
    errs = point_errors(CacheStore(REPO / "cache"), m)
    print(f"{args.task} {args.store} (run of {m['started_utc']}): triangulated points against the truth, mm")
    print("| object | split | points | median | p90 | failed |\n| --- | --- | ---: | ---: | ---: | ---: |")
    groups = {obj: {obj} for obj in sorted({name.split("/")[0] for _, name in errs})}
    if args.pool:
        groups["+".join(args.pool.split(","))] = set(args.pool.split(","))
    for label, objs in groups.items():
        for split in ("dev", "test"):
            e = np.array([v for (eid, name), v in errs.items() if name.split("/")[0] in objs and is_dev(eid) == (split == "dev")])
            ok = e[np.isfinite(e)]
            if len(e):
                print(f"| {label} | {split} | {len(e)} | {np.median(ok):.1f} | {np.percentile(ok, 90):.1f} | {len(e) - len(ok)} |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
