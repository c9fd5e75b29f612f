"""The phone's matches on evaluation scenes against the truth: the figures by which the phone-side rules of the
fruit (``eval.lone.*``, ``eval.turn.*``) were chosen on `dev` (docs/benchmarks.md 2026-12-24 (d)).

Each scene is observed as the evaluation observes it (the arm at its start pose, ``rollout.observe``), once without
the lone objects' rule and once with the task's settings; no policy runs. Printed: objects labelled by one point
more than 12 px from their true pixel, without and with the rule (fixed, broken); scenes with a point more than
5 cm off, and with the placement turned by its colours (``perception.turn_by_colour``) applied after; per
upright object, its yaw about the table's normal against the truth where a point is more than 5 cm off.

    python -m benchmarks.phone_matches --task fruit --split dev --start 0 --end 150 [--set eval.X=V ...]
"""
from __future__ import annotations

import argparse
import dataclasses
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

from sim_eval.robot.evaluate import FAR_POINT_MM

REPO = Path(__file__).resolve().parent.parent
OFF_PX = 12.0  # a match this far from its true pixel is counted off
OFF_M = FAR_POINT_MM / 1000.0  # a scene with a point this far off is counted (as the evaluation's report counts it)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--task", required=True)
    ap.add_argument("--split", default="dev")
    ap.add_argument("--start", type=int, default=0)
    ap.add_argument("--end", type=int, default=150)
    ap.add_argument("--set", action="append", default=[], dest="sets", metavar="eval.X=V")
    a = ap.parse_args(argv)

    from tqdm import tqdm

    from sim_eval.robot.evaluate import task_params
    from sim_eval.robot.perception import privileged_points, store_up_axes, turn_by_colour
    from sim_eval.robot.rollout import Controller, first_observation, make_scene
    from stages.shapes import kabsch

    p = dataclasses.replace(task_params(REPO, a.task, a.sets), split=a.split)
    without = dataclasses.replace(p, lone=dataclasses.replace(p.lone, enabled=False))
    labels_file = REPO / "datasets" / a.task / "labels.json"
    store = labels_file.parent / "dataset.zarr"
    turn = dataclasses.replace(p.turn, enabled=True) if not p.turn.enabled else p.turn
    lone_off = lone_on = fixed = broken = 0
    far = far_turned = 0
    yaws: list[tuple[int, str, float]] = []
    for i in tqdm(range(a.start, a.end), desc=f"phone {a.task}", unit="scene"):
        seen = {}
        for name, q in (("without", without), ("with", p)):
            scene = make_scene(a.task, i, q)
            seen[name] = (scene, first_observation(scene, Controller(scene, q.control), q, labels_file)[1])
        scene, ob = seen["with"]
        pts, cam = ob.points, scene.cfg.phone.camera()
        truth = privileged_points(scene, scene.T_world_phone, pts.names)
        uv_true = cam.project(truth)[0]
        groups = {n.split("/")[0]: [k for k, m in enumerate(pts.names) if m.split("/")[0] == n.split("/")[0]]
                  for n in pts.names}
        for k in (rows[0] for rows in groups.values() if len(rows) == 1):
            b = np.linalg.norm(seen["without"][1].points.uv[k] - uv_true[k]) > OFF_PX
            w = np.linalg.norm(pts.uv[k] - uv_true[k]) > OFF_PX
            lone_off, lone_on, fixed, broken = lone_off + b, lone_on + w, fixed + (b and not w), broken + (w and not b)
        err = np.linalg.norm(pts.points_cam - truth, axis=1)
        turned = turn_by_colour(pts, ob.rgb, cam, labels_file, scene.task.prompt(scene.layout), store, ob.T_base_cam,
                                turn)
        far += bool(np.nanmax(err) > OFF_M)
        far_turned += bool(np.nanmax(np.linalg.norm(turned.points_cam - truth, axis=1)) > OFF_M)
        up = ob.T_base_cam[2, :3]
        for obj in store_up_axes(str(store), tuple(pts.names), p.pixel_fit.max_up_spread_deg):
            rows = groups.get(obj, [])
            if len(rows) >= 3 and np.isfinite(pts.points_cam[rows]).all() and np.max(err[rows]) > OFF_M:
                R, _ = kabsch(truth[rows] - truth[rows].mean(0), pts.points_cam[rows] - pts.points_cam[rows].mean(0))
                yaws.append((i, obj, float(np.degrees(Rotation.from_matrix(R).as_rotvec() @ up))))
    n = a.end - a.start
    print(f"{a.task} {a.split} scenes {a.start}-{a.end - 1} ({n})")
    print(f"one-point objects > {OFF_PX:.0f} px off: {lone_off} -> {lone_on} with eval.lone "
          f"({fixed} fixed, {broken} broken)")
    print(f"scenes with a point > {OFF_M * 100:.0f} cm off: {far}; with the turn by colour (margin {turn.margin}): {far_turned}")
    for obj in sorted({o for _, o, _ in yaws}):
        y = [v for _, o, v in yaws if o == obj]
        print(f"{obj}: {len(y)} scenes with a point > {OFF_M * 100:.0f} cm off; yaw against the truth (deg): "
              + ", ".join(f"{v:+.0f}" for v in sorted(y)))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
