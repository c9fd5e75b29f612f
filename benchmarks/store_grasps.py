"""Where a store's grasps scatter: at each unaugmented demonstration's first grasp, the offset from the grasped
object's point to the fingertips' midpoint, in the store and in the recording's ground truth, and the two
estimates behind it (the point, the hand), in the grasp's frame (x across the closing axis, y along it,
z down, gravity's). Also the point's error along the first camera's ray and across it, and its first-frame
pixel against the truth (the correspondence). Simulated recordings only (they carry ``ground_truth/``); the
figures of docs/benchmarks.md 2026-12-24 (e).

    python -m benchmarks.store_grasps --task fruit [--store dataset.zarr] [--point NAME] [--pool N1,N2,...]

``--point``: the grasped object's point, a store point name (default: the store's first, the prompt's object);
``--pool``: the points whose ray and pixel errors are pooled (default: ``--point``).
"""
from __future__ import annotations

import argparse
import warnings
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parent.parent


def grasp_frame(thumb: np.ndarray, index: np.ndarray, down: np.ndarray) -> np.ndarray:
    """Rows x, y, z (3, 3): y thumb -> index, z ``down`` made orthogonal to it, x = y cross z."""
    y = (index - thumb) / np.linalg.norm(index - thumb)
    z = down - (down @ y) * y
    z /= np.linalg.norm(z)
    return np.array([np.cross(y, z), y, z])


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--task", required=True)
    ap.add_argument("--store", default="dataset.zarr")
    ap.add_argument("--point", default=None)
    ap.add_argument("--pool", default=None)
    a = ap.parse_args(argv)
    warnings.filterwarnings("ignore", module="zarr")

    import zarr

    from geometry import se3
    from geometry.camera import Camera
    from geometry.hands import INDEX_TIP, THUMB_TIP
    from sim_eval.view import _entries
    from stages.ground_truth import ground_truth

    g = zarr.open_group(str(REPO / "datasets" / a.task / a.store), mode="r")
    names = list(g.attrs["point_names"])
    n = names.index(a.point) if a.point else 0
    pool = [names.index(p) for p in a.pool.split(",")] if a.pool else [n]
    rows: dict[str, list[np.ndarray]] = {k: [] for k in ("store", "truth", "point", "hand", "ray", "px")}
    for eid in sorted(g["episodes"]):
        ep = g["episodes"][eid]
        if dict(ep.attrs).get("augmentation", "none") != "none":
            continue
        e = _entries(REPO, a.task, eid, a.store)
        ing, q, co, epi = e["ingest"], e["quality"], e["correspondence"], e["episode"]
        found = ground_truth(Path(ing.attrs["recording_path"]), ing.group["t_s"][:], 0.002)
        if found is None:
            raise SystemExit(f"{eid}: its recording has no ground truth (a simulated recording's ground_truth/)")
        gt, j, _ = found
        A, P, grav = ep["actions"][:], ep["object_points"][:], ep["gravity"][:]
        c = int(np.argmax(A[:, 6] > 0))
        T_cam0_world = se3.inv(gt["T_world_cam"][j[0]])
        hand = se3.apply(T_cam0_world, gt["hand_kp_world"][j[epi.group["frame_index"][c]]][None])[0]
        true_point = q.group["object_points_true"][n]
        down = grav / np.linalg.norm(grav)
        F = grasp_frame(A[c, 0:3], A[c, 3:6], down)
        F_true = grasp_frame(hand[THUMB_TIP], hand[INDEX_TIP], down)
        mid, mid_true = 0.5 * (A[c, 0:3] + A[c, 3:6]), 0.5 * (hand[THUMB_TIP] + hand[INDEX_TIP])
        rows["store"].append(F @ (P[n] - mid))
        rows["truth"].append(F_true @ (true_point - mid_true))
        rows["point"].append(F @ (P[n] - true_point))
        rows["hand"].append(F @ (mid - mid_true))
        for i in pool:
            t = q.group["object_points_true"][i]
            err, ray = P[i] - t, t / np.linalg.norm(t)
            rows["ray"].append(np.array([err @ ray, np.linalg.norm(err - (err @ ray) * ray)]))
            rows["px"].append(co.group["uv0"][i] - q.group["uv0_true"][i])
    R = {k: 1e3 * np.array(v) for k, v in rows.items()}
    width = Camera.from_dict(ing.attrs["camera"]).width
    print(f"{a.task} {a.store}: {len(R['store'])} demonstrations, point {names[n]}, at the first grasp, mm")
    print("| | mean (x, y, z) | standard deviation (x, y, z) |\n| --- | --- | --- |")
    for k, label in (("store", "the store: point -> fingertips' midpoint"), ("truth", "the truth: the same"),
                     ("point", "the store's point against the true one"),
                     ("hand", "the store's fingertips' midpoint against the true one")):
        print(f"| {label} | {', '.join(f'{v:.1f}' for v in R[k].mean(0))} | "
              f"{', '.join(f'{v:.1f}' for v in R[k].std(0))} |")
    ray = R["ray"]
    px = R["px"] / 1e3
    print(f"{len(ray)} points ({', '.join(names[i] for i in pool)}) along the first camera's ray: median |{np.median(np.abs(ray[:, 0])):.1f}| mm, "
          f"standard deviation {ray[:, 0].std():.1f}; across it median {np.median(ray[:, 1]):.1f} mm")
    print(f"their first-frame pixels against the truth ({width} px): median {np.median(px[:, 0]):+.2f} px right, "
          f"{np.median(px[:, 1]):+.2f} px down")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
