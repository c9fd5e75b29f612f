"""The evaluator's speed: control steps per second (IK + 50 physics steps of 2 ms per 10 Hz step), for the
scripted oracle and for the trained policy (policy inference + temporal aggregation on top), in the same
run on the same episodes; and the wall time of one evaluation episode, perception included.

The wall time of ``make eval TASK=bread`` from a clean clone is measured by hand (README: it includes the
recording, the stages and the training) and is not repeated here."""
from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from sim_eval.tasks import DEFAULT_TASK

REPO = Path(__file__).resolve().parent.parent


def run(out: Path, task: str = DEFAULT_TASK, episodes: int = 3) -> dict:
    from policies.train_cli import train_task
    from sim_eval.robot.evaluate import ActorSpec
    from sim_eval.robot.actors import OracleActor
    from sim_eval.robot.rollout import EvalParams, run_episode

    out.mkdir(parents=True, exist_ok=True)
    labels = REPO / "datasets" / task / "labels.json"
    p = EvalParams(video_episodes=0)
    res: dict = {"task": task, "episodes": episodes}
    store = REPO / "datasets" / task / "dataset.zarr"
    actors = {"oracle": lambda s: OracleActor(s, p.control)}
    if store.exists():
        run_dir = train_task(REPO, task, [], store=store, progress=False)  # the policy `egozero train --task` makes
        fac = ActorSpec("policy", str(run_dir)).make(task)
        actors["policy"] = lambda s: fac(s, p)
    for name, make in actors.items():
        sps, walls = [], []
        for i in range(episodes):
            t0 = time.perf_counter()
            r = run_episode(task, i, p, make, labels)
            walls.append(time.perf_counter() - t0)
            sps.append(r["control_steps_per_s"])
        res[name] = {"control_steps_per_s": round(float(np.median(sps)), 1),
                     "episode_wall_s": round(float(np.median(walls)), 2)}
        print(f"eval {task} {name}: {res[name]['control_steps_per_s']} control steps/s "
              f"({res[name]['control_steps_per_s'] / p.control.control_hz:.0f}x real time), "
              f"{res[name]['episode_wall_s']} s per episode (median of {episodes})")
    if "policy" in res:
        res["policy_over_oracle"] = round(res["policy"]["control_steps_per_s"] / res["oracle"]["control_steps_per_s"], 3)
        print(f"policy / oracle control rate: {res['policy_over_oracle']}")
    return res
