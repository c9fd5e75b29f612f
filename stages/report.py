"""The final store and the dataset report (the DAG's publish step).

``datasets/<task>/dataset.zarr`` (the contract ``policies/`` and ``sim_eval/`` read):
  episodes/<id>/object_points (N, 3) float32 and episodes/<id>/actions (T, 7) float32, both in that
  episode's first camera frame (OpenCV axes, metres); actions = thumb xyz, index xyz, gripper (+1 closed);
  episodes/<id>/gravity (3,) float32, the unit direction of gravity in that frame (from MPS's gravity_world;
  an augmented copy's is rotated with it).
  <id> is the source episode for the unaugmented copy, <id>-a<k> for augmented copy k.
  Episode attributes: source_episode, source_recording, augmentation ("none" or {seed, rotation_deg,
  axis, translation_m}), quality (figures of the source episode).
  Root attributes: task, point_names, frame, action_keys, provenance (every stage's fingerprint and
  parameters), episode_keys, dropped (episode -> stage and reason), outliers (MAD thresholds), report.

``datasets/<task>/report/``: summary.json, summary.md, object_points.png (the 3D distribution of the
object points across the dataset, the paper's figure 3), first_frames.png (labels carried to first frames).
"""
from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
from scipy.spatial.transform import Rotation

from pipeline.store import write_store

FRAME = "first camera frame of each episode: OpenCV axes (x right, y down, z forward), metres"
ACTION_KEYS = ["thumb_x", "thumb_y", "thumb_z", "index_x", "index_y", "index_z", "gripper"]
FIGURES = [("correspondence_error_px", "correspondence error (px)"), ("tracking_error_px", "tracking error (px)"),
           ("triangulation_error_mm", "triangulation error (mm)"),
           ("object_point_error_mm", "object point error, the pinched points placed over the pinch (mm)"),
           ("action_error_cm", "action label error (cm)"),
           ("thumb_error_cm", "thumb error (cm)"), ("index_error_cm", "index error (cm)"),
           ("reproj_error_px", "mean inlier reprojection error (px)"),
           ("reproj_error_px_1408", "mean inlier reprojection error at 1408 px (px)")]


def _stats(vals: list[float | None]) -> dict[str, float] | None:
    # a figure that does not apply (the variants' reprojection error) is stored as NaN, which JSON attributes
    # carry as the string "NaN": only finite numbers count
    v = np.array([x for x in vals if isinstance(x, (int, float)) and not isinstance(x, bool) and np.isfinite(x)],
                 float)
    if not len(v):
        return None
    return {"median": float(np.median(v)), "mean": float(v.mean()), "p90": float(np.percentile(v, 90)),
            "max": float(v.max()), "n": int(len(v))}


# Settings chosen by ground-truth error are chosen on the dev demonstrations (the first 40 recordings of a
# task: every earlier sweep of this project used them); the figures reported are the rest's, the test ones.
DEV_DEMONSTRATIONS = 40


def is_dev(episode_id: str) -> bool:
    """Is a demonstration in the dev subset: its recording's index (``ep0012``, ``ep0012-s1``) < 40?"""
    import re

    m = re.search(r"\d+", episode_id)
    return bool(m) and int(m.group()) < DEV_DEMONSTRATIONS


def summarise(figures: dict[str, dict[str, Any]], dropped: dict[str, dict[str, str]], total: int) -> dict[str, Any]:
    """Kept fraction over every demonstration; each figure over all, over the dev subset (``figures_dev``)
    and over the rest (``figures_test``, the one to report)."""
    out = {"episodes_total": total, "episodes_kept": len(figures),
           "kept_fraction": len(figures) / total if total else 0.0,
           "dropped": dropped, "figures": {}, "figures_dev": {}, "figures_test": {},
           "dev_rule": f"dev = recordings ep0000-ep{DEV_DEMONSTRATIONS - 1:04d}; test = the rest"}
    for part, keep in (("figures", lambda e: True), ("figures_dev", is_dev), ("figures_test", lambda e: not is_dev(e))):
        for k, _ in FIGURES:
            st = _stats([f.get(k) for e, f in figures.items() if keep(e)])
            if st:
                out[part][k] = st
    return out


def fan_in_notes(task_level: dict[str, Any]) -> list[str]:
    """What the fan-in rules say they did not do: ``outliers`` skipped, ``shapes`` objects without a shape."""
    notes = []
    if "outliers" in task_level and task_level["outliers"].attrs.get("skipped"):
        notes.append(task_level["outliers"].attrs["skipped"])
    if "shapes" in task_level:
        notes += [f"{o}: {why}" for o, why in sorted(task_level["shapes"].attrs.get("unshaped", {}).items())]
    return notes


def markdown(task: str, s: dict[str, Any]) -> str:
    lines = [f"## Dataset report: {task}", "",
             f"{s['episodes_kept']} of {s['episodes_total']} demonstrations kept ({100 * s['kept_fraction']:.0f} %)", "",
             (f"Figures over the test demonstrations ({s.get('dev_rule', '')}); the dev median beside them."
              if s.get("figures_test") else
              "Figures over every demonstration: none lies beyond the dev subset (the first "
              f"{DEV_DEMONSTRATIONS} recordings), so none is held out."), "",
             "| figure | median | mean | p90 | max | dev median |", "| --- | ---: | ---: | ---: | ---: | ---: |"]
    shown = s.get("figures_test") or s["figures"]
    for k, label in FIGURES:
        f = shown.get(k)
        d = s.get("figures_dev", {}).get(k)
        if f:
            lines.append(f"| {label} | {f['median']:.2f} | {f['mean']:.2f} | {f['p90']:.2f} | {f['max']:.2f} | "
                         f"{'' if d is None else format(d['median'], '.2f')} |")
    if s.get("notes"):
        lines += ["", "Rules not applied:", ""] + [f"- {n}" for n in s["notes"]]
    if s["dropped"]:
        lines += ["", "Dropped demonstrations:", ""]
        lines += [f"- {e} (at {d['stage']}): {d['reason']}" for e, d in sorted(s["dropped"].items())]
    return "\n".join(lines) + "\n"


def plot_points(path: Path, points: dict[str, np.ndarray], names: list[str], title: str) -> None:
    """Scatter of every episode's object points (episode id -> (N, 3)), one colour per named point."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    P = np.stack(list(points.values()))  # (E, N, 3)
    fig = plt.figure(figsize=(11, 5))
    ax = fig.add_subplot(1, 2, 1, projection="3d")
    ax2 = fig.add_subplot(1, 2, 2)
    cmap = plt.get_cmap("tab20")
    for n, name in enumerate(names):
        ax.scatter(P[:, n, 0], P[:, n, 2], -P[:, n, 1], s=6, color=cmap(n % 20), label=name)
        ax2.scatter(P[:, n, 0], P[:, n, 2], s=6, color=cmap(n % 20))
    ax.set_xlabel("x (m)")
    ax.set_ylabel("z (m, forward)")
    ax.set_zlabel("-y (m, up)")
    ax2.set_xlabel("x (m)")
    ax2.set_ylabel("z (m, forward)")
    ax2.set_aspect("equal")
    ax2.set_title("top view")
    ax.legend(fontsize=6, loc="upper left", markerscale=2)
    fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def plot_first_frames(path: Path, frames: list[tuple[str, np.ndarray, np.ndarray, np.ndarray | None]]) -> None:
    """A grid of first frames (id, image, uv (N, 2) found, uv (N, 2) true or None): found as circles,
    truth as crosses."""
    import cv2

    tiles = []
    for eid, img, uv, uv_true in frames[:8]:
        im = np.ascontiguousarray(img[..., ::-1]).copy()
        for i, p in enumerate(uv):
            if np.isfinite(p).all():
                cv2.circle(im, tuple(np.round(p).astype(int)), 5, (0, 255, 0), 1, cv2.LINE_AA)
            if uv_true is not None and np.isfinite(uv_true[i]).all():
                cv2.drawMarker(im, tuple(np.round(uv_true[i]).astype(int)), (0, 0, 255), cv2.MARKER_CROSS, 7, 1)
        cv2.putText(im, eid, (8, 20), cv2.FONT_HERSHEY_SIMPLEX, 0.6, (255, 255, 255), 1, cv2.LINE_AA)
        tiles.append(cv2.resize(im, (256, 256), interpolation=cv2.INTER_AREA))
    while len(tiles) % 4:
        tiles.append(np.zeros_like(tiles[0]))
    rows = [np.hstack(tiles[i:i + 4]) for i in range(0, len(tiles), 4)]
    cv2.imwrite(str(path), np.vstack(rows))


def report_dir(store: Path) -> Path:
    """``report/`` beside ``dataset.zarr``; ``report-<name>/`` beside a variant store ``<name>.zarr``."""
    return store.parent / ("report" if store.name == "dataset.zarr" else f"report-{store.name.removesuffix('.zarr')}")


def publish(path: Path, entries: dict[str, dict[str, Any]], task_level: dict[str, Any], attrs: dict[str, Any]) -> None:
    episodes, figures, names = {}, {}, []
    for eid, es in sorted(entries.items()):
        aug, q, ing = es["augment"], es["quality"], es["ingest"]
        names = aug.attrs["point_names"]
        pts, acts, Rs, ts = aug["object_points"], aug["actions"], aug["rotation"], aug["translation"]
        gravity_cam0 = ing["T_world_cam"][0, :3, :3].T @ ing["gravity_world"]  # (3,) unit, first camera frame
        fig = q.attrs["figures"]
        figures[eid] = fig
        base = {"source_episode": eid, "source_recording": ing.attrs["recording"], "quality": fig}
        for k in range(len(pts)):
            if k == 0:
                a: Any = "none"
            else:
                rv = Rotation.from_matrix(Rs[k]).as_rotvec()
                a = {"seed": int(aug.attrs["seeds"][k]), "rotation_deg": float(np.degrees(np.linalg.norm(rv))),
                     "axis": (rv / max(np.linalg.norm(rv), 1e-12)).tolist(), "translation_m": ts[k].tolist(),
                     "rotation": Rs[k].tolist()}
            episodes[eid if k == 0 else f"{eid}-a{k}"] = (
                {"object_points": pts[k].astype(np.float32), "actions": acts[k].astype(np.float32),
                 "gravity": (Rs[k] @ gravity_cam0).astype(np.float32)},
                {**base, "augmentation": a})
    total = len(set(entries) | set(attrs.get("dropped", {})))
    summary = summarise(figures, attrs.get("dropped", {}), total)
    notes = fan_in_notes(task_level)
    if notes:  # a rule that did not apply (too few demonstrations) says so
        summary["notes"] = notes
    out_attrs = {**attrs, "point_names": names, "frame": FRAME, "action_keys": ACTION_KEYS,
                 "report": summary}
    if "outliers" in task_level:
        o = task_level["outliers"]
        out_attrs["outliers"] = {"threshold_m": o["threshold"].tolist(), "median_m": o["median"].tolist(),
                                 "mad_m": o["mad"].tolist(), "rejected": o.attrs["rejected"]}
    # the recording's folder name says where an episode came from (for a simulated one, a key that follows
    # the simulator's code), not what it holds: it stays out of the content key
    write_store(path, episodes, out_attrs, episode_build_attrs=("source_recording",))
    # the report beside the store
    rep = report_dir(Path(path))
    rep.mkdir(exist_ok=True)
    task = attrs.get("task", "")
    (rep / "summary.json").write_text(json.dumps(summary, indent=1))
    (rep / "summary.md").write_text(markdown(task, summary))
    if entries:
        plot_points(rep / "object_points.png", {e: es["augment"]["object_points"][0] for e, es in entries.items()},
                    names, f"{task}: object points of {len(entries)} demonstrations (first camera frames)")
        frames = []
        for eid, es in sorted(entries.items())[:8]:
            q = es["quality"]
            frames.append((eid, es["ingest"]["first_rgb"], es["correspondence"]["uv0"],
                           q["uv0_true"] if "uv0_true" in q else None))
        plot_first_frames(rep / "first_frames.png", frames)
