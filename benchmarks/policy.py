"""The policy's design choices, measured where they matter: success in the Franka evaluator.

For each task with a store: train each variant (cached by content: a trained run is reused) and evaluate
it on the same 15 evaluation scenes (cached per episode), printing successes, where the failures stopped,
and the closed-loop grasp error in the store's frame (policies.closed_loop, held-out demonstrations):

  release head + camera frame                    : policy.head=mlp policy.orient=camera (the paper's head and frame)
  pointer head + camera frame                    : policy.orient=camera
  pointer head + gravity frame, recorded labels  : train.closing_sign=label
  pointer head + gravity frame, object closing sign : the default

Every variant keeps the hand-relative inputs (policy.frame=hand) and the default training (3000 steps,
train.closing_sign=object unless it says otherwise).
"""
from __future__ import annotations

import json
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
VARIANTS = {"release head + camera frame": ["policy.head=mlp", "policy.orient=camera"],
            "pointer head + camera frame": ["policy.head=pointer", "policy.orient=camera"],
            "pointer head + gravity frame, recorded labels": ["policy.head=pointer", "policy.orient=gravity",
                                                              "train.closing_sign=label"],
            "pointer head + gravity frame, object closing sign (default)": ["policy.head=pointer",
                                                                            "policy.orient=gravity",
                                                                            "train.closing_sign=object"]}


def run(out: Path, tasks: tuple[str, ...] | None = None, episodes: int = 15) -> dict:
    from policies.closed_loop import grasp_errors
    from policies.data import load_store, split_by_source
    from policies.inference import load_policy
    from policies.train_cli import train_task
    from sim_eval.robot.evaluate import ActorSpec, evaluate, task_params

    from sim_eval.tasks import task_names

    res: dict = {}
    for task in tasks or task_names():
        store = REPO / "datasets" / task / "dataset.zarr"
        if not store.exists():
            print(f"policy {task}: no store (make dataset TASK={task}); skipped")
            continue
        episodes_all = load_store(store).episodes
        for name, sets in VARIANTS.items():
            run_dir = train_task(REPO, task, sets, store=store, progress=False)
            cfg = json.loads((run_dir / "config.json").read_text())
            _, val = split_by_source(episodes_all, cfg["train"]["val_fraction"], cfg["train"]["seed"])
            cl = grasp_errors(load_policy(run_dir), val)
            r = evaluate(task, ActorSpec("policy", str(run_dir)), task_params(REPO, task, [f"eval.episodes={episodes}"]),
                         REPO, progress=False)
            res.setdefault(task, {})[name] = {"successes": r["successes"], "episodes": r["episodes"],
                                              "wilson95": r["wilson95"], "failure_phases": r["failure_phases"],
                                              "grasp_error_cm_median": cl.get("grasp_error_cm_median"),
                                              "run": run_dir.name}
            print(f"policy {task} {name}: {r['successes']}/{r['episodes']} "
                  f"(Wilson {100 * r['wilson95'][0]:.0f}-{100 * r['wilson95'][1]:.0f} %), held-out closed-loop grasp "
                  f"error {cl.get('grasp_error_cm_median', float('nan')):.2f} cm; failures: {r['failure_phases']}")
    return res
