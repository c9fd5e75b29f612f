"""Expert labels for a simulated task: one reference frame and the 2D position of every named point on it.

For real recordings a person clicks these points once per task (the paper's expert labels). Here the
reference is the first frame of a recording with a dedicated seed (never used for training or evaluation),
and the labels are the true keypoints projected into it. Writes ``datasets/<task>/labels.json`` and
``datasets/<task>/reference.png``:

    {"task", "image": "reference.png", "camera": {...}, "point_names": [...],
     "groups": {name: [point, ...]}    # points matched together (one object, or one planar part of it)
     "points": {point: [u, v]},        # pixels in the reference image
     "regions": {group: [[u, v], ...]}, # polygon of each group on the reference image
     "prompt_objects": [...],          # optional: objects the prompt chooses between (fruit)
     "views": [{"image", "groups", "points", "regions"}, ...]}  # optional: further reference frames
                                       # labelling some groups again, seen from other sides

    python -m sim_eval.recorder.labels --task bread
    python -m sim_eval.recorder.labels --task bread --check   # do the committed ones match today's render?

The groups, further views and part outlines are the task module's (``label_groups``, ``extra_views``,
``part_outlines``).
"""
from __future__ import annotations

import argparse
import dataclasses
import json
import tempfile
from pathlib import Path

import numpy as np

REFERENCE_SEED = 990_001  # recording seeds are SeedSequence draws; this one is reserved for the labels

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


def _reference(task: str, seed: int, width: int, params=None):
    """The first frame (H, W, 3) BGR of the recording with ``seed``, its camera, the object poses (world)
    and every true keypoint in that frame's camera: (img, cam, poses, names, pts_cam)."""
    import cv2

    from geometry import se3
    from geometry.camera import Camera

    from .record import RecordParams, record_episode

    with tempfile.TemporaryDirectory() as tmp:
        rec = Path(tmp) / "ref"
        record_episode(task, seed, dataclasses.replace(params or RecordParams(), width=width), rec)
        meta = json.loads((rec / "ground_truth/episode.json").read_text())
        gt = np.load(rec / "ground_truth/frames.npz")
        cap = cv2.VideoCapture(str(rec / "rgb/frames.avi"))
        ok, img = cap.read()
        cap.release()
    if not ok:
        raise RuntimeError(f"could not read the reference frame of seed {seed}")
    cam = Camera.from_dict(meta["camera"])
    kw = meta["demos"][0]["keypoints_world_t0"]
    names = meta["point_names"]
    T_cam_world = se3.inv(gt["T_world_cam"][0])
    pts_cam = se3.apply(T_cam_world, np.array([kw[n] for n in names])[None])[0]
    poses = {k: T_cam_world @ np.array(v) for k, v in meta["demos"][0]["object_poses_t0"].items()}  # camera frame
    return img, cam, poses, names, pts_cam


def _regions(task: str, groups: dict[str, list[str]], cam, poses_cam: dict, lut: dict) -> dict:
    """The region of each group on a reference image (what the matcher compares): a whole object's
    silhouette, a part's outline, or the hull of a part's points (three or more)."""
    import cv2

    from geometry import se3
    from sim_eval.tasks import get_task

    spec = get_task(task)
    spec_names = {o.name for o in spec.objects}
    regions = {}
    for g, pts in groups.items():
        if g in spec_names:
            q, ok = cam.project(silhouette_world(spec.spec(g), poses_cam[g]))
            hull = cv2.convexHull(q[ok].astype(np.float32))[:, 0]
        elif g in spec.part_outlines:
            obj, outline_of = spec.part_outlines[g]
            q, ok = cam.project(se3.apply(poses_cam[obj], np.array(outline_of(spec.spec(obj)), float)[None])[0])
            hull = cv2.convexHull(q[ok].astype(np.float32))[:, 0]
        elif len(pts) >= 3:
            hull = cv2.convexHull(np.array([lut[p] for p in pts]).astype(np.float32))[:, 0]
        else:
            raise RuntimeError(f"labels group {g!r} of {task}: a part needs >= 3 points, or name a whole object")
        regions[g] = [[round(float(u), 2), round(float(v), 2)] for u, v in hull]
    return regions


def view_azimuths(spec, groups, poses_cam: dict) -> np.ndarray:
    """(G,) the azimuth (rad) of the camera seen from each group's object, in that object's frame (x towards
    y); ``poses_cam``: T_cam_object per object. A group is an object, or a part (``part_outlines``) of one."""
    out = []
    for g in groups:
        obj = spec.part_outlines[g][0] if g in spec.part_outlines else g
        p_obj_cam = np.linalg.inv(poses_cam[obj])[:3, 3]  # the camera's centre in the object's frame
        out.append(np.arctan2(p_obj_cam[1], p_obj_cam[0]))
    return np.array(out)


def _uv_json(names, uv) -> dict:
    return {n: [round(float(u), 2), round(float(v), 2)] for n, (u, v) in zip(names, uv)}


def make_labels(task: str, out_dir: Path, seed: int = REFERENCE_SEED, width: int = 512, params=None) -> dict:
    import cv2

    from sim_eval.tasks import get_task

    spec = get_task(task)
    img, cam, poses, names, pts_cam = _reference(task, seed, width, params)
    uv, vis = cam.project(pts_cam)
    if not vis.all():
        raise RuntimeError(f"reference seed {seed}: points outside the image: {[n for n, v in zip(names, vis) if not v]}")
    groups = spec.label_groups
    grouped = sorted(p for g in groups.values() for p in g)
    if grouped != sorted(names):
        raise RuntimeError(f"labels groups for {task} do not cover its points: {sorted(set(names) ^ set(grouped))}")
    regions = _regions(task, groups, cam, poses, dict(zip(names, uv)))
    out_dir.mkdir(parents=True, exist_ok=True)
    cv2.imwrite(str(out_dir / "reference.png"), img)
    labels = {"task": task, "image": "reference.png", "camera": cam.to_dict(), "point_names": names,
              "groups": groups, "points": _uv_json(names, uv), "regions": regions,
              "prompt_objects": list(spec.prompt_objects),
              "source": f"simulated: first frame of the recording with seed {seed}, true keypoints projected"}
    view_groups, count = spec.extra_views
    mine = [n for g in view_groups for n in groups[g]]  # the points the further views label
    sub = {g: groups[g] for g in view_groups}
    # optional: each further view sees the groups' objects from an azimuth (in the object's frame) at least this
    # far from every view already taken, the main reference's included (0: the next seeds that show them)
    spread = np.radians(getattr(spec, "extra_view_spread_deg", 0.0))
    taken = [view_azimuths(spec, view_groups, poses)]
    views, s = [], seed
    while len(views) < count:  # the next reserved seeds whose first frame shows every one of those points
        s += 1
        if s > seed + 4 * count + 8 + (40 if spread else 0):
            raise RuntimeError(f"{task}: only {len(views)} of {count} further reference views show {view_groups}")
        v_img, v_cam, v_poses, v_names, v_pts = _reference(task, s, width, params)
        v_uv, v_vis = v_cam.project(v_pts[[v_names.index(n) for n in mine]])
        if not v_vis.all():
            continue
        az = view_azimuths(spec, view_groups, v_poses)
        if spread and any(np.min(np.abs(np.angle(np.exp(1j * (az - t))))) < spread for t in taken):
            continue
        taken.append(az)
        image = f"reference_{len(views) + 1}.png"
        cv2.imwrite(str(out_dir / image), v_img)
        views.append({"image": image, "groups": list(view_groups), "points": _uv_json(mine, v_uv),
                      "regions": _regions(task, sub, v_cam, v_poses, dict(zip(mine, v_uv))),
                      "source": f"simulated: first frame of the recording with seed {s}"})
    if views:
        labels["views"] = views
    (out_dir / "labels.json").write_text(json.dumps(labels, indent=1) + "\n")
    return labels


def compare_labels(committed: Path, rendered: Path) -> list[str]:
    """One line per labels file and reference image of the folder ``committed`` against the same names in
    ``rendered``: "<name>: same", or what differs (the labelled points and outlines that moved and by how many
    px at most; an image's share of differing pixels and the largest difference in grey levels)."""
    import cv2

    def points_of(d: dict) -> dict[str, list]:
        views = [d] + list(d.get("views", []))
        return {f"{k}:{kind}:{name}": val for k, v in enumerate(views) for kind in ("points", "regions")
                for name, val in v.get(kind, {}).items()}

    old, new = (json.loads((f / "labels.json").read_text()) for f in (committed, rendered))
    a, b = points_of(old), points_of(new)
    common = sorted(set(a) & set(b))
    reshaped = [n for n in common if np.shape(a[n]) != np.shape(b[n])]  # an outline with more or fewer corners
    moved = {n: float(np.max(np.abs(np.asarray(a[n], float) - np.asarray(b[n], float))))
             for n in common if n not in reshaped and not np.allclose(a[n], b[n])}
    only = sorted(set(a) ^ set(b))
    lines = ["labels.json: same" if not (moved or reshaped or only) else
             "labels.json: " + "; ".join([f"{n} moved {d:.2f} px" for n, d in moved.items()]
                                        + [f"{n} has another number of corners" for n in reshaped]
                                        + [f"{n} in one only" for n in only])]
    for image in [new.get("image", "reference.png")] + [v["image"] for v in new.get("views", [])]:
        x, y = cv2.imread(str(committed / image)), cv2.imread(str(rendered / image))
        if x is None or x.shape != y.shape:
            lines.append(f"{image}: {'missing' if x is None else f'size {x.shape} against {y.shape}'}")
            continue
        d = np.abs(x.astype(int) - y.astype(int)).max(axis=2)
        lines.append(f"{image}: same" if not d.any() else
                     f"{image}: {100 * float((d > 0).mean()):.1f} % of the pixels differ, by at most {int(d.max())}")
    return lines


def main(argv: list[str] | None = None) -> int:
    import os

    os.environ.setdefault("MUJOCO_GL", "egl")
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--task", required=True)
    ap.add_argument("--out", default=None, help="default: datasets/<task>")
    ap.add_argument("--set", dest="sets", action="append", default=[], metavar="record.PARAM=VALUE",
                    help="the reference recordings' parameters (as egozero record takes them)")
    ap.add_argument("--check", action="store_true",
                    help="render the labels anew into a temporary folder and compare them with --out's; exit 1 "
                         "where a labelled point, an outline or a pixel of a reference image differs")
    a = ap.parse_args(argv)
    out = Path(a.out) if a.out else Path(__file__).resolve().parents[2] / "datasets" / a.task
    from .record import params_from_sets

    if a.check:
        with tempfile.TemporaryDirectory() as tmp:
            make_labels(a.task, Path(tmp), params=params_from_sets(a.sets))
            lines = compare_labels(out, Path(tmp))
        for line in lines:
            print(line)
        return 0 if all(line.endswith(": same") for line in lines) else 1
    labels = make_labels(a.task, out, params=params_from_sets(a.sets))
    print(f"{a.task}: {len(labels['points'])} labelled points -> {out / 'labels.json'}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
