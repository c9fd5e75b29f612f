"""Training on this CPU: throughput (samples/s) and the wall time of the default training of the bread
policy on the 100-demonstration store (datasets/bread/dataset.zarr, built by `make dataset`), with the
step at which the validation loss reaches its plateau (within 5 % of its minimum) and the loss there."""
from __future__ import annotations

import json
import shutil
import time
from pathlib import Path

import numpy as np

from sim_eval.tasks import DEFAULT_TASK

REPO = Path(__file__).resolve().parent.parent


def run(out: Path, task: str = DEFAULT_TASK) -> dict:
    from policies.model import PolicyConfig
    from policies.trainer import TrainConfig, train

    store = REPO / "datasets" / task / "dataset.zarr"
    shutil.rmtree(out, ignore_errors=True)
    out.mkdir(parents=True)
    t0 = time.perf_counter()
    run_dir = train(store, out / "runs", PolicyConfig(), TrainConfig(), progress=False)
    wall = time.perf_counter() - t0
    log = json.loads((run_dir / "losses.json").read_text())
    off = json.loads((run_dir / "offline.json").read_text())
    val = np.array(log["val"])
    plateau = int(np.nonzero(val <= 1.05 * val.min())[0][0])
    res = {"task": task, "wall_s": round(wall, 1), "samples_per_s": round(off["samples_per_s"], 1),
           "steps": off["steps"], "plateau_step": int(log["val_step"][plateau]),
           "plateau_val_loss": round(float(val[plateau]), 4), "final_val_loss": round(float(val[-1]), 4),
           "final_train_loss": round(off["final_train_loss"], 4),
           "next_action_error_cm": round(off.get("next_action_error_cm", float("nan")), 3),
           "gripper_accuracy": round(off.get("gripper_accuracy", float("nan")), 4)}
    print(f"train {task}: {res['steps']} steps in {wall:.0f} s ({res['samples_per_s']:.0f} samples/s); validation "
          f"plateau at step {res['plateau_step']} (loss {res['plateau_val_loss']}), final validation loss "
          f"{res['final_val_loss']}; held-out next action {res['next_action_error_cm']:.2f} cm, gripper "
          f"{100 * res['gripper_accuracy']:.1f} %")
    return res
