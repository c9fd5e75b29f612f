"""The evaluator's table: every actor and condition on the same evaluation scenes, per task and split.

    python -m benchmarks.evaluator [--tasks bread,oven,fruit] [--splits test,dev] [--rows policy,oracle,...]

Rows: the trained policy (its run for the task's store, trained first when missing), the policy without the
phone-side shape completion, the policy with the true keypoints in the phone frame, the scripted oracle,
the store's own labels replayed in their scenes, the true fingertips of a scripted demonstration, the noop
control, and the policy on novel object instances. Every cell's episodes are cached in ``evals/`` like any
evaluation; the table lands in ``bench_out/evaluator/table.{md,json}``."""
from __future__ import annotations

import argparse
import json
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
ROWS = {"policy": ("policy", []), "shapes_off": ("policy", ["eval.shapes=false"]),
        "privileged": ("policy", ["eval.points=privileged"]), "novel": ("policy", ["eval.instances=novel"]),
        "oracle": ("oracle", []), "replay": ("replay", []), "human": ("human", []), "noop": ("noop", [])}


def run(out: Path, tasks: list[str] | None = None, splits: tuple[str, ...] = ("test", "dev"),
        rows: list[str] | None = None, workers: int | None = None) -> dict:
    from sim_eval.robot.evaluate import ActorSpec, evaluate, resolve_policy, task_params, wilson
    from sim_eval.tasks import task_names

    out.mkdir(parents=True, exist_ok=True)
    cells = {}
    for task in tasks or task_names():
        run_dir = None
        for split in splits:
            for row in rows or list(ROWS):
                kind, sets = ROWS[row]
                if kind == "policy":
                    run_dir = run_dir or resolve_policy(REPO, task, None, [], False)
                    actor = ActorSpec("policy", str(run_dir))
                elif kind == "replay":
                    actor = ActorSpec("replay", str(REPO / "datasets" / task / "dataset.zarr"))
                else:
                    actor = ActorSpec(kind)
                p = task_params(REPO, task, [f"eval.split={split}", "eval.video_episodes=0"] + sets)
                r = evaluate(task, actor, p, REPO, "local", workers, progress=False)
                lo, hi = wilson(r["successes"], r["episodes"])
                cells[f"{task}/{split}/{row}"] = {
                    "successes": r["successes"], "episodes": r["episodes"], "wilson95": [lo, hi],
                    "phases": r["failure_phases"], "point_error_mm_median": r["point_error_mm_median"],
                    "dir": r["dir"]}
                print(f"{task:6s} {split:4s} {row:11s} {r['successes']:2d}/{r['episodes']}  "
                      f"({100 * lo:.0f}-{100 * hi:.0f} %)  points {r['point_error_mm_median']}", flush=True)
    (out / "table.json").write_text(json.dumps(cells, indent=1))
    (out / "table.md").write_text(markdown(cells))
    return cells


def markdown(cells: dict) -> str:
    tasks = sorted({k.split("/")[0] for k in cells})
    splits = [s for s in ("test", "dev") if any(k.split("/")[1] == s for k in cells)]
    rows = [r for r in ROWS if any(k.split("/")[2] == r for k in cells)]
    head = "| row | " + " | ".join(f"{t} {s}" for t in tasks for s in splits) + " |"
    lines = [head, "|---|" + "---|" * (len(tasks) * len(splits))]
    for r in rows:
        vals = []
        for t in tasks:
            for s in splits:
                c = cells.get(f"{t}/{s}/{r}")
                vals.append("" if c is None else f"{c['successes']}/{c['episodes']} "
                            f"({100 * c['wilson95'][0]:.0f}-{100 * c['wilson95'][1]:.0f} %)")
        lines.append(f"| {r} | " + " | ".join(vals) + " |")
    return "\n".join(lines) + "\n"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--tasks", default="")
    ap.add_argument("--splits", default="test,dev")
    ap.add_argument("--rows", default="")
    ap.add_argument("--workers", type=int, default=None)
    a = ap.parse_args()
    run(REPO / "bench_out" / "evaluator", [t for t in a.tasks.split(",") if t] or None, tuple(a.splits.split(",")),
        [r for r in a.rows.split(",") if r] or None, a.workers)


if __name__ == "__main__":
    main()
