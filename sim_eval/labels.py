"""Expert labels for a simulated task: one reference frame and the 2D position of every named point on it.

For real recordings a person clicks these points once per task (the paper's expert labels). Here the
reference is the first frame of a recording with a dedicated seed (never used for training or evaluation),
and the labels are the true keypoints projected into it. Writes ``datasets/<task>/labels.json`` and
``datasets/<task>/reference.png``:

    {"task", "image": "reference.png", "camera": {...}, "point_names": [...],
     "groups": {name: [point, ...]}    # points matched together (one object, or one planar part of it)
     "points": {point: [u, v]},        # pixels in the reference image
     "regions": {group: [[u, v], ...]}, # polygon of each group on the reference image
     "prompt_objects": [...]}          # optional: objects the prompt chooses between (fruit)

    python -m sim_eval.labels --task bread
"""
from __future__ import annotations

import argparse
import json
import tempfile
from pathlib import Path

import numpy as np

REFERENCE_SEED = 990_001  # recording seeds are SeedSequence draws; this one is reserved for the labels

# points matched together: each object, with the oven's top split from its front
GROUPS = {
    "bread": {"bread": ["bread/corner_fl", "bread/corner_fr", "bread/corner_bl", "bread/corner_br", "bread/centre",
                        "bread/edge_f"],
              "plate": ["plate/centre", "plate/rim_n", "plate/rim_s", "plate/rim_e", "plate/rim_w"]},
    "oven": {"oven_top": ["oven/top_fl", "oven/top_fr", "oven/top_bl"],
             "oven_front": ["oven/knob", "oven/handle_l", "oven/handle_r", "oven/door_tl", "oven/door_tr",
                            "oven/handle_c"]},
    "fruit": {"lemon": ["lemon/top"], "lime": ["lime/top"], "tangerine": ["tangerine/top"],
              "bowl": ["bowl/centre", "bowl/rim_n", "bowl/rim_s", "bowl/rim_e", "bowl/rim_w"]},
}
PROMPT_OBJECTS = {"fruit": ["lemon", "lime", "tangerine"]}
# a part whose region is its surface's outline (object frame), not the hull of its points: the oven's top
# points sit inside its corners, and their hull would leave the matcher a third of the top
def _box_top_outline(spec) -> list[tuple[float, float, float]]:
    """The four corners of the top face of an object's first geom (a box), object frame."""
    g = spec.geoms[0]
    (hx, hy, hz), (x, y, z) = g.size, g.pos
    return [(x + sx * hx, y + sy * hy, z + hz) for sx, sy in ((-1, -1), (-1, 1), (1, 1), (1, -1))]


PART_OUTLINES = {"oven_top": ("oven", _box_top_outline)}


def silhouette_world(spec, T_world_obj: np.ndarray, n: int = 24) -> np.ndarray:
    """Points (M, 3) on the surface of every geom of an object (box corners, cylinder rims, ellipsoid and
    sphere rings), in world: their projected hull is the object's silhouette."""
    from scipy.spatial.transform import Rotation

    pts = []
    a = np.linspace(0, 2 * np.pi, n, endpoint=False)
    for g in spec.geoms:
        s = np.asarray(g.size, float)
        if g.type == "box":
            local = np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)]) * s
        elif g.type == "cylinder":
            ring = np.stack([s[0] * np.cos(a), s[0] * np.sin(a)], 1)
            local = np.concatenate([np.c_[ring, np.full(n, z)] for z in (-s[1], s[1])])
        elif g.type in ("ellipsoid", "sphere"):
            r = s if g.type == "ellipsoid" else np.repeat(s[0], 3)
            local = np.concatenate([np.c_[r[0] * np.cos(a) * np.cos(e), r[1] * np.sin(a) * np.cos(e),
                                          np.full(n, r[2] * np.sin(e))] for e in np.linspace(-1.4, 1.4, 7)])
        else:
            continue
        R = Rotation.from_euler("xyz", g.euler).as_matrix()
        q = local @ R.T + np.asarray(g.pos)
        pts.append(q @ T_world_obj[:3, :3].T + T_world_obj[:3, 3])
    return np.concatenate(pts)


def make_labels(task: str, out_dir: Path, seed: int = REFERENCE_SEED, width: int = 512) -> dict:
    import cv2

    from pipeline import se3
    from pipeline.camera import Camera

    from .record import RecordParams, record_episode
    from .tasks import get_task

    with tempfile.TemporaryDirectory() as tmp:
        rec = Path(tmp) / "ref"
        record_episode(task, seed, RecordParams(width=width), rec)
        meta = json.loads((rec / "ground_truth/episode.json").read_text())
        gt = np.load(rec / "ground_truth/frames.npz")
        cap = cv2.VideoCapture(str(rec / "rgb/frames.avi"))
        ok, img = cap.read()
        cap.release()
    if not ok:
        raise RuntimeError("could not read the reference frame")
    cam = Camera.from_dict(meta["camera"])
    kw = meta["demos"][0]["keypoints_world_t0"]
    names = meta["point_names"]
    pts_cam = se3.apply(se3.inv(gt["T_world_cam"][0]), np.array([kw[n] for n in names])[None])[0]
    uv, vis = cam.project(pts_cam)
    if not vis.all():
        raise RuntimeError(f"reference seed {seed}: points outside the image: {[n for n, v in zip(names, vis) if not v]}")
    groups = GROUPS[task]
    grouped = sorted(p for g in groups.values() for p in g)
    if grouped != sorted(names):
        raise RuntimeError(f"labels groups for {task} do not cover its points: {sorted(set(names) ^ set(grouped))}")
    # the region of each group on the reference image (what the matcher compares): a whole object's
    # silhouette, or the hull of a part's points (three or more)
    lut = dict(zip(names, uv))
    regions = {}
    poses = {k: np.array(v) for k, v in meta["demos"][0]["object_poses_t0"].items()}
    spec = get_task(task)
    spec_names = {o.name for o in spec.objects}
    for g, pts in groups.items():
        if g in spec_names:
            sil = silhouette_world(spec.spec(g), poses[g])
            q, ok = cam.project(se3.apply(se3.inv(gt["T_world_cam"][0]), sil[None])[0])
            hull = cv2.convexHull(q[ok].astype(np.float32))[:, 0]
        elif g in PART_OUTLINES:
            obj, outline_of = PART_OUTLINES[g]
            outline = outline_of(spec.spec(obj))
            T_cam_obj = se3.inv(gt["T_world_cam"][0]) @ poses[obj]
            q, ok = cam.project(se3.apply(T_cam_obj, np.array(outline, float)[None])[0])
            hull = cv2.convexHull(q[ok].astype(np.float32))[:, 0]
        elif len(pts) >= 3:
            hull = cv2.convexHull(np.array([lut[p] for p in pts]).astype(np.float32))[:, 0]
        else:
            raise RuntimeError(f"labels group {g!r} of {task}: a part needs >= 3 points, or name a whole object")
        regions[g] = [[round(float(u), 2), round(float(v), 2)] for u, v in hull]
    out_dir.mkdir(parents=True, exist_ok=True)
    cv2.imwrite(str(out_dir / "reference.png"), img)
    labels = {"task": task, "image": "reference.png", "camera": cam.to_dict(), "point_names": names,
              "groups": groups, "points": {n: [round(float(u), 2), round(float(v), 2)] for n, (u, v) in zip(names, uv)},
              "regions": regions,
              "prompt_objects": PROMPT_OBJECTS.get(task, []),
              "source": f"simulated: first frame of the recording with seed {seed}, true keypoints projected"}
    (out_dir / "labels.json").write_text(json.dumps(labels, indent=1) + "\n")
    return labels


def main(argv: list[str] | None = None) -> int:
    import os

    os.environ.setdefault("MUJOCO_GL", "egl")
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--task", required=True)
    ap.add_argument("--out", default=None, help="default: datasets/<task>")
    a = ap.parse_args(argv)
    out = Path(a.out) if a.out else Path(__file__).resolve().parents[1] / "datasets" / a.task
    labels = make_labels(a.task, out)
    print(f"{a.task}: {len(labels['points'])} labelled points -> {out / 'labels.json'}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
