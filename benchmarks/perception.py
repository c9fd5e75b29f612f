"""The phone's perception of a task whose objects one point labels each (a fruit's top): its time and its lone
points' error, with and without their silhouettes (``eval.lone.silhouette.enabled``), on the same scenes.

Each `dev` scene is observed as the evaluation observes it (``rollout.observe``: the arm at its start pose); the
phone's correspondence (``perception.correspondence_points``) is then timed on that frame twice. The task is the
first whose labels hold a one-point group, unless named.

    python -m benchmarks.run --only perception
"""
from __future__ import annotations

import dataclasses
import json
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parent.parent


def lone_task(root: Path = REPO) -> str | None:
    """The first task (by name) whose labels hold a group of one point; None where none does."""
    for labels in sorted((root / "datasets").glob("*/labels.json")):
        if any(len(names) == 1 for names in json.loads(labels.read_text())["groups"].values()):
            return labels.parent.name
    return None


def run(out: Path, task: str | None = None, scenes: int = 6) -> dict:
    from geometry import se3
    from sim_eval.robot.evaluate import task_params
    from sim_eval.robot.perception import correspondence_points, privileged_points
    from sim_eval.robot.rollout import Controller, first_observation, make_scene

    out.mkdir(parents=True, exist_ok=True)
    task = task or lone_task()
    if task is None:
        print("perception: no task has a one-point group")
        return {"skipped": "no task has a one-point group"}
    labels = REPO / "datasets" / task / "labels.json"
    p = dataclasses.replace(task_params(REPO, task, ["eval.lone.silhouette.enabled=true"]), split="dev")
    off = dataclasses.replace(p.lone.silhouette, enabled=False)
    variants = {"matched": dataclasses.replace(p.lone, silhouette=off), "silhouette": p.lone}
    times: dict[str, list[float]] = {k: [] for k in variants}
    errs: dict[str, list[float]] = {k: [] for k in variants}
    for i in range(scenes):
        scene = make_scene(task, i, p)
        _, ob = first_observation(scene, Controller(scene, p.control), p, labels)
        cam = scene.cfg.phone.camera()
        prompt = scene.task.prompt(scene.layout)
        names = ob.points.names
        objects = [n.split("/")[0] for n in names]  # an output object of one point is a lone one
        rows = [k for k, o in enumerate(objects) if objects.count(o) == 1]
        truth_base = se3.apply(ob.T_base_cam, privileged_points(scene, scene.T_world_phone, names)[rows][None])[0]
        for name, lp in variants.items():
            t0 = time.perf_counter()
            pts = correspondence_points(ob.rgb, ob.depth, cam, labels, prompt, T_base_cam=ob.T_base_cam,
                                        placement=p.placement, lone_params=lp)
            times[name].append(time.perf_counter() - t0)
            e = se3.apply(ob.T_base_cam, pts.points_cam[rows][None])[0] - truth_base
            errs[name] += [float(v) for v in 1000 * np.linalg.norm(e[:, :2], axis=1)]
    res: dict = {"task": task, "scenes": scenes}
    for name in variants:
        res[name] = {"seconds_median": round(float(np.median(times[name])), 3),
                     "lone_error_over_table_mm_median": round(float(np.nanmedian(errs[name])), 2)}
    res["silhouette_time_ratio"] = round(res["silhouette"]["seconds_median"] / res["matched"]["seconds_median"], 2)
    print(f"perception {task} ({scenes} dev scenes): as matched {res['matched']['seconds_median']} s, "
          f"lone points {res['matched']['lone_error_over_table_mm_median']} mm over the table; with the silhouettes "
          f"{res['silhouette']['seconds_median']} s ({res['silhouette_time_ratio']}x), "
          f"{res['silhouette']['lone_error_over_table_mm_median']} mm")
    return res
