"""``egozero table``: the paper's Table 1 in simulation. Every row is a configuration of the same pipeline,
trainer and evaluator (nothing is copied): which store the policy learns from, which trainer options, which
actor, and where the evaluation's object points come from. Every row runs on the same evaluation seeds.

    egozero table [--tasks bread,oven,fruit] [--episodes N] [--set eval.split=test]

Stores it needs (``make table`` builds them first, each reusing the stage cache):
``datasets/<task>/dataset.zarr`` (EgoZero), ``dataset_mono.zarr`` (``--dag stages.dag:build_mono``),
``dataset_privileged.zarr`` (``--dag stages.dag:build_privileged``).
"""
from __future__ import annotations

import argparse
import dataclasses
import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .evaluate import ActorSpec, evaluate, params_from_sets, task_params, wilson



def paper_figures(tasks: list[str], rows) -> dict[str, dict[str, int] | None]:
    """Row -> task -> the paper's real-robot successes out of 15 (each task module's ``paper``; facts.md
    section 1); None where the paper has no such row."""
    from sim_eval.tasks import get_task

    out = {}
    for r in rows:
        cells = {t: get_task(t).paper[r.name] for t in tasks if get_task(t).paper.get(r.name) is not None}
        out[r.name] = cells or None
    return out


@dataclass(frozen=True)
class Row:
    name: str
    title: str
    actor: str = "policy"  # policy | affordance | vision
    store: str = "dataset.zarr"
    train_sets: tuple[str, ...] = ()
    points: str = "correspondence"  # the evaluation's object points
    notes: str = ""


ROWS = (
    Row("vision", "From vision (BAKU-like, first frame)", actor="vision"),
    Row("affordance", "From affordances (grasp + release, open loop)", actor="affordance"),
    Row("no_augmentation", "EgoZero without 3D augmentation", train_sets=("train.augmented=false",)),
    Row("mono_depth", "EgoZero with monocular depth (simulated)", store="dataset_mono.zarr", points="mono_depth"),
    Row("egozero", "EgoZero"),
    Row("privileged", "EgoZero with privileged object points", store="dataset_privileged.zarr", points="privileged"),
)


def actor_for(row: Row, root: Path, task: str, progress: bool) -> ActorSpec:
    store = root / "datasets" / task / row.store
    if not store.exists():
        raise FileNotFoundError(f"row {row.name!r} needs the store {store}; build it with `make table` or "
                                f"`egozero dataset --task {task} --dag ... --store {row.store}`")
    runs = root / "runs" / task
    if row.actor == "vision":
        from policies.vision import train_vision

        return ActorSpec("vision", str(train_vision(store, root / "cache", runs, progress=progress)))
    if row.actor == "affordance":
        from policies.affordance import train_affordance

        return ActorSpec("affordance", str(train_affordance(store, runs)))
    from policies.train_cli import train_task

    return ActorSpec("policy", str(train_task(root, task, row.train_sets, store=store, progress=progress)))


def run_table(root: Path, tasks: list[str], rows: list[Row], base_sets: list[str], episodes: int | None,
              scheduler: str, workers: int | None, progress: bool = True) -> dict:
    """Every row on every task, on the same evaluation scenes (``eval.split``: test unless set; ``episodes``
    None: the split's default)."""
    cells = {}
    for task in tasks:
        for row in rows:
            actor = actor_for(row, root, task, progress)
            p = task_params(root, task, base_sets + [f"eval.points={row.points}"])
            p = dataclasses.replace(p, episodes=episodes or p.episodes, video_episodes=min(p.video_episodes, 1))
            r = evaluate(task, actor, p, root, scheduler, workers, progress=progress)
            lo, hi = wilson(r["successes"], r["episodes"])
            cells[f"{row.name}/{task}"] = {"row": row.name, "task": task, "successes": r["successes"],
                                           "episodes": r["episodes"], "wilson95": [lo, hi], "eval_dir": r["dir"],
                                           "failure_reasons": r["failure_reasons"], "actor": actor.key(),
                                           "point_error_mm_median": r["point_error_mm_median"]}
            print(f"{task:6s} {row.name:16s} {r['successes']}/{r['episodes']}")
    split = params_from_sets(base_sets).split
    return {"tasks": tasks, "rows": [dataclasses.asdict(r) for r in rows], "split": split,
            "episodes": next((c["episodes"] for c in cells.values()), episodes),
            "eval_sets": base_sets, "cells": cells, "paper": paper_figures(tasks, rows)}


def markdown(t: dict) -> str:
    tasks = t["tasks"]
    head = "| method | " + " | ".join(f"{x} (sim)" for x in tasks) + " | " + " | ".join(f"{x} (paper)" for x in tasks) + " |"
    lines = [f"# Table 1 in simulation ({t.get('split', 'test')} split): successes out of {t['episodes']} "
             "(Wilson 95 % interval)", "", head,
             "|---|" + "---|" * (2 * len(tasks))]
    for row in t["rows"]:
        sim = []
        for task in tasks:
            c = t["cells"].get(f"{row['name']}/{task}")
            sim.append("" if c is None else f"{c['successes']}/{c['episodes']} ({100 * c['wilson95'][0]:.0f}-"
                                            f"{100 * c['wilson95'][1]:.0f} %)")
        paper = t["paper"].get(row["name"])
        pap = [("-" if paper is None or task not in paper else f"{paper[task]}/15") for task in tasks]
        lines.append(f"| {row['title']} | " + " | ".join(sim) + " | " + " | ".join(pap) + " |")
    return "\n".join(lines) + "\n"


def bar_plot(t: dict, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    tasks, rows = t["tasks"], t["rows"]
    fig, ax = plt.subplots(figsize=(8, 3.6))
    w = 0.8 / len(rows)
    for k, row in enumerate(rows):
        xs = np.arange(len(tasks)) + (k - (len(rows) - 1) / 2) * w
        cs = [t["cells"].get(f"{row['name']}/{task}") for task in tasks]
        rate = [0 if c is None else c["successes"] / c["episodes"] for c in cs]
        err = np.array([[0, 0] if c is None else [rate[i] - c["wilson95"][0], c["wilson95"][1] - rate[i]]
                        for i, c in enumerate(cs)]).T
        ax.bar(xs, rate, w, yerr=err, capsize=2, label=row["title"])
    ax.set_xticks(np.arange(len(tasks)), tasks)
    ax.set_ylim(0, 1.05)
    ax.set_ylabel("success rate")
    ax.legend(fontsize=6, ncol=2, loc="upper center", bbox_to_anchor=(0.5, -0.12))
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def cmd_table(args: argparse.Namespace) -> int:
    from pipeline.tasks import Layout

    root = Layout.from_env(args.root).root
    from sim_eval.tasks import task_names

    tasks = [x for x in args.tasks.split(",") if x] or task_names()
    wanted = [x for x in args.rows.split(",") if x] if args.rows else [r.name for r in ROWS]
    unknown = set(wanted) - {r.name for r in ROWS}
    if unknown:
        raise ValueError(f"unknown rows {sorted(unknown)}; rows are {[r.name for r in ROWS]}")
    rows = [r for r in ROWS if r.name in wanted]
    t = run_table(root, tasks, rows, list(args.sets), args.episodes, args.scheduler, args.workers, not args.quiet)
    out = root / "tables"
    out.mkdir(exist_ok=True)
    (out / "table.json").write_text(json.dumps(t, indent=1))
    (out / "table.md").write_text(markdown(t))
    bar_plot(t, out / "table.png")
    print(markdown(t))
    print(f"written: {out}/table.md, table.json, table.png")
    return 0


def add_parser(sub) -> None:
    p = sub.add_parser("table", help="the paper's Table 1 in simulation (baselines and ablations)")
    p.add_argument("--tasks", default="", help="comma-separated (default: every registered task)")
    p.add_argument("--rows", default="", help="comma-separated subset of: " + ",".join(r.name for r in ROWS))
    p.add_argument("--episodes", type=int, default=None, help="default: the split's (test 30)")
    p.add_argument("--set", dest="sets", action="append", default=[], metavar="eval.X=V | scene.X=V | ...")
    p.add_argument("--scheduler", default="local")
    p.add_argument("--workers", type=int, default=None)
    p.add_argument("--root", default=None)
    p.add_argument("--quiet", action="store_true")
    p.set_defaults(func=cmd_table)


__all__ = ["ROWS", "Row", "run_table", "markdown"]
