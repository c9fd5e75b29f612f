"""``egozero eval``: evaluation episodes in parallel on Dask, a report, videos and the phone-frame points plot.

    egozero eval --task bread [--episodes 15] [--checkpoint RUN_DIR] [--actor policy|oracle]
                 [--set eval.X=V scene.X=V control.X=V phone.X=V] [--scheduler local|sync|tcp://..]

Without ``--checkpoint`` the policy is the trainer's run for the task's current store and the given
``--train-set`` options (trained first when missing; a finished run is reused). Results are cached per
episode under ``evals/<task>/<key>/`` where the key hashes the actor (its run key), the evaluation
parameters and the evaluator's code: a rerun recomputes nothing, an interrupted one resumes.
"""
from __future__ import annotations

import argparse
import dataclasses
import json
import os
import time
from collections import Counter
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path

import numpy as np

from pipeline.hashing import code_fingerprint, hash_parts

from .rollout import EvalParams


@dataclass(frozen=True)
class ActorSpec:
    """What acts: ``policy`` (a trained run folder), ``affordance`` / ``vision`` (baselines), ``oracle``
    (scripted, sees the true poses), ``replay`` (a demonstration's own labels), ``human`` (a scripted
    demonstration's true fingertips) or ``noop`` (the robot stays at its start: a control that must fail)."""

    kind: str = "policy"
    run_dir: str = ""

    def key(self) -> str:
        if self.kind in ("policy", "affordance", "vision"):
            return f"{self.kind}:" + json.loads((Path(self.run_dir) / "config.json").read_text())["key"]
        if self.kind == "replay":  # the labels of the store at run_dir
            import zarr

            return ("replay:" + dict(zarr.open_group(self.run_dir, mode="r").attrs)["content_key"] + ":"
                    + code_fingerprint("sim_eval.robot.replay"))
        if self.kind == "human":
            return "human:" + code_fingerprint("sim_eval.robot.replay")
        return self.kind

    def make(self, task: str):
        from .actors import OracleActor, PolicyActor

        if self.kind == "oracle":
            return lambda scene, p: OracleActor(scene, p.control)
        if self.kind == "noop":
            from .actors import NoopActor

            return lambda scene, p: NoopActor(scene, p.control.control_hz)
        if self.kind == "policy":
            import torch

            from policies.inference import load_policy

            torch.set_num_threads(1)
            policy = load_policy(Path(self.run_dir))
            return _with_steps(lambda scene, p, n: PolicyActor(policy, task, p.control, n), Path(self.run_dir))
        if self.kind == "affordance":
            import torch

            from policies.affordance import load_affordance

            from .actors import AffordanceActor

            torch.set_num_threads(1)
            model = load_affordance(Path(self.run_dir))
            return lambda scene, p: AffordanceActor(model, task, p.control.control_hz)
        if self.kind == "vision":
            import torch

            from policies.vision import load_vision

            from .actors import VisionActor

            torch.set_num_threads(1)
            model = load_vision(Path(self.run_dir))
            return _with_steps(lambda scene, p, n: VisionActor(model, task, p.control, n), Path(self.run_dir))
        raise ValueError(f"unknown actor {self.kind!r}: policy, affordance, vision or oracle")


def longest_demonstration(run_dir: Path) -> int:
    """The steps of the longest source demonstration in the store a run was trained on (its config's
    ``dataset``, which must still hold the content the run was trained on). Reads the arrays' shapes only."""
    import zarr

    cfg = json.loads((Path(run_dir) / "config.json").read_text())
    path = cfg.get("dataset")
    if not path or not Path(path).exists():
        raise FileNotFoundError(f"{run_dir}: control.policy_steps=-1 needs the run's training store, {path!r} is not there")
    g = zarr.open_group(str(path), mode="r")
    content_key = dict(g.attrs).get("content_key", "")
    if cfg.get("dataset_key") and content_key != cfg["dataset_key"]:
        raise ValueError(f"{run_dir}: control.policy_steps=-1: the store {path} was rebuilt since this run was trained "
                         f"(content {content_key[:8]}, trained on {cfg['dataset_key'][:8]})")
    eps = g["episodes"]
    return max(eps[e]["actions"].shape[0] for e in eps if dict(eps[e].attrs).get("augmentation", "none") == "none")


@lru_cache(maxsize=8)
def _longest_demonstration_once(run_dir: str) -> int:  # once per worker process and run, not per episode
    return longest_demonstration(Path(run_dir))


def _with_steps(make_actor, run_dir: Path):
    """``make_actor(scene, p, longest_demonstration)`` as an actor factory ``(scene, p)``: the run's longest
    training demonstration read where ``control.policy_steps`` asks for it (-1)."""

    def factory(scene, p):
        n = _longest_demonstration_once(str(run_dir)) if p.control.policy_steps == -1 else None
        return make_actor(scene, p, n)

    return factory


def wilson(k: int, n: int, z: float = 1.96) -> tuple[float, float]:
    """The Wilson score interval (low, high) of a success rate k/n."""
    if n == 0:
        return 0.0, 1.0
    p = k / n
    d = 1 + z * z / n
    c = (p + z * z / (2 * n)) / d
    h = z * np.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / d
    return float(max(0.0, c - h)), float(min(1.0, c + h))


def eval_key(task: str, actor: ActorSpec, p: EvalParams) -> str:
    q = dataclasses.replace(p, episodes=0, video_episodes=0)  # more episodes or videos extend, not change, a run
    from sim_eval.tasks import task_module

    return hash_parts("eval", task, actor.key(), dataclasses.asdict(q), code_fingerprint("sim_eval.robot.rollout"),
                      code_fingerprint(task_module(task)))


def _episode(task: str, index: int, p: EvalParams, actor: ActorSpec, labels_file: str, out_dir: str,
             video: bool) -> dict:
    """One episode in a worker, its result cached as ``episodes/ep<NNN>.json`` (atomic)."""
    out = Path(out_dir) / "episodes" / f"ep{index:03d}.json"
    if out.exists():
        r = json.loads(out.read_text())
        if not video or (r.get("video") and Path(r["video"]).exists()):
            return r
    from .rollout import run_episode

    try:
        layout = None
        if actor.kind == "replay":  # the index-th source demonstration of the store, in its own scene
            from .replay import ReplayActor, demo_scene, replay_ids

            root = Path(labels_file).parents[2]
            ids = replay_ids(root, task, index + 1)
            if index >= len(ids):
                raise IndexError(f"the store holds {len(ids)} source demonstrations, no replay {index}")
            layout, acts, T_wc0 = demo_scene(root, task, ids[index])
            factory = lambda scene, p: ReplayActor(acts, T_wc0, task)  # noqa: E731
        elif actor.kind == "human":  # the true fingertips of a scripted demonstration on this scene
            from .replay import ReplayActor, human_tip_actions

            def factory(scene, p):
                return ReplayActor(human_tip_actions(task, scene.layout, scene.seed), np.eye(4), task)
        else:
            factory = actor.make(task)
        r = run_episode(task, index, p, lambda scene: factory(scene, p), Path(labels_file),
                        Path(out_dir) / "videos" / f"ep{index:03d}.mp4" if video else None, layout=layout)
    except Exception as e:  # one bad episode never stops the evaluation: it fails with its reason, and is
        # not cached (a rerun tries it again)
        return {"task": task, "episode": index, "success": False, "reason": f"error: {type(e).__name__}: {e}",
                "actor": actor.kind}
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = out.with_suffix(".tmp")
    tmp.write_text(json.dumps(r))
    os.replace(tmp, out)
    return r


def evaluate(task: str, actor: ActorSpec, p: EvalParams, root: Path, scheduler: str = "local",
             workers: int | None = None, progress: bool = True, out_dir: Path | None = None) -> dict:
    """Run (or reuse) the split's episodes; write the report; return it."""
    from .rollout import episodes_of

    n_episodes = episodes_of(p)
    from tqdm import tqdm

    from pipeline.executors import LazyExecutor

    labels_file = root / "datasets" / task / "labels.json"
    if not labels_file.exists():
        raise FileNotFoundError(f"no expert labels {labels_file}: make them with `python -m sim_eval.recorder.labels --task {task}`")
    key = eval_key(task, actor, p)
    out = Path(out_dir) if out_dir else root / "evals" / task / key[:16]
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    ex = LazyExecutor(scheduler, workers)
    results = {}
    try:
        todo = []
        for i in range(n_episodes):
            f = out / "episodes" / f"ep{i:03d}.json"
            want_video = i < p.video_episodes
            if f.exists():
                r = json.loads(f.read_text())
                if not want_video or (r.get("video") and Path(r["video"]).exists()):
                    results[i] = r
                    continue
            todo.append(i)
        futs = {ex.submit(_episode, task, i, p, actor, str(labels_file), str(out), i < p.video_episodes,
                          key=f"eval|{key[:10]}|{i}"): i for i in todo}
        for fut in tqdm(ex.as_completed(list(futs)), total=len(futs), desc=f"eval {task}", unit="ep",
                        disable=not progress):
            r = fut.result()
            results[r["episode"]] = r
    finally:
        ex.close()
    eps = [results[i] for i in range(n_episodes)]
    report = summarise(task, actor, p, eps, key, time.perf_counter() - t0, len(todo))
    (out / "report.json").write_text(json.dumps(report, indent=1))
    (out / "report.md").write_text(markdown(report))
    try:
        plot_points(root, task, eps, out / "points.png")
    except (FileNotFoundError, ValueError) as e:  # no store (an oracle evaluation before any dataset)
        report["points_plot"] = f"not drawn: {e}"
    report["dir"] = str(out)
    return report


FAR_POINT_MM = 50.0  # a scene with an object point this far from the truth is counted (the benchmark's target: <= 1 in 30)


def _max_point_error_mm(e: dict) -> float | None:
    err = np.asarray(e.get("point_error_mm") or [], float)
    return float(np.nanmax(err)) if np.isfinite(err).any() else None


def summarise(task: str, actor: ActorSpec, p: EvalParams, eps: list[dict], key: str, wall: float, computed: int
              ) -> dict:
    """The evaluation's report (``report.json``) from its episodes' records ``eps``."""
    k, n = sum(bool(e["success"]) for e in eps), len(eps)
    worst = [_max_point_error_mm(e) for e in eps]
    far = [e for e, m in zip(eps, worst) if m is not None and m > FAR_POINT_MM]
    lo, hi = wilson(k, n)
    fails = Counter(_reason_class(e["reason"]) for e in eps if not e["success"])
    per = [e for e in eps if "point_error_mm_median" in e]
    sps = [e["control_steps_per_s"] for e in per if e.get("control_steps_per_s")]
    return {"task": task, "actor": actor.kind, "split": p.split, "checkpoint": actor.run_dir or None, "key": key,
            "successes": k, "episodes": n, "success_rate": k / max(n, 1), "wilson95": [lo, hi],
            "failure_reasons": dict(fails.most_common()),
            "failure_phases": dict(Counter(e.get("phase", "unknown") for e in eps if not e["success"]).most_common()),
            "point_error_mm_median": float(np.median([e["point_error_mm_median"] for e in per])) if per else None,
            "scenes_far": len(far) if per else None,
            "scenes_far_refused": sum(bool(e.get("perception_failed")) for e in far) if per else None,
            "calibration_mm_max": float(max(e["calibration"]["position_mm"] for e in per)) if per else None,
            "calibration_deg_max": float(max(e["calibration"]["rotation_deg"] for e in per)) if per else None,
            "control_steps_per_s_median": float(np.median(sps)) if sps else None,
            "wall_s": round(wall, 1), "episodes_computed": computed,
            "params": dataclasses.asdict(p),
            "per_episode": [{**{k2: e.get(k2) for k2 in ("episode", "success", "reason", "phase", "target", "table_height",
                                                          "point_error_mm_median", "steps", "video")},
                             "point_error_mm_max": m} for e, m in zip(eps, worst)]}


def _reason_class(reason: str) -> str:
    """Group failure texts: numbers vary per episode, the kind does not."""
    import re

    return re.sub(r"-?\d+(\.\d+)?", "#", reason)


def markdown(r: dict) -> str:
    lo, hi = r["wilson95"]
    lines = [f"# Evaluation: {r['task']} ({r['actor']}, {r.get('split', 'test')} split)", "",
             "| task | actor | split | successes | rate | Wilson 95 % |", "|---|---|---|---|---|---|",
             f"| {r['task']} | {r['actor']} | {r.get('split', 'test')} | {r['successes']}/{r['episodes']} | "
             f"{100 * r['success_rate']:.0f} % | "
             f"{100 * lo:.0f}-{100 * hi:.0f} % |", ""]
    if r.get("failure_phases"):
        lines += ["Where the failures stopped:", ""] + [f"- {k}: {v}" for k, v in r["failure_phases"].items()] + [""]
    if r["failure_reasons"]:
        lines += ["Failure reasons:", ""] + [f"- {k}: {v}" for k, v in r["failure_reasons"].items()] + [""]
    if r["point_error_mm_median"] is not None:
        lines.append(f"Object points on the phone frame: median error {r['point_error_mm_median']:.1f} mm "
                     f"(correspondence + depth against the true keypoints). ArUco calibration: at most "
                     f"{r['calibration_mm_max']:.1f} mm / {r['calibration_deg_max']:.2f} deg from the true phone pose.")
        if r.get("scenes_far") is not None:
            lines.append(f"Scenes with an object point more than {FAR_POINT_MM / 10:.0f} cm off: {r['scenes_far']} of "
                         f"{r['episodes']} ({r['scenes_far_refused']} of them refused: perception failed).")
    if r["control_steps_per_s_median"]:
        lines.append(f"Control: {r['control_steps_per_s_median']:.0f} control steps/s (IK + physics), median over episodes.")
    lines += ["", "| episode | success | phase | reason | point error (mm), median | max |", "|---|---|---|---|---|---|"]
    for e in r["per_episode"]:
        pe, pm = e.get("point_error_mm_median"), e.get("point_error_mm_max")
        lines.append(f"| {e['episode']} | {'yes' if e['success'] else 'no'} | {e.get('phase') or ''} | {e['reason']} | "
                     f"{'' if pe is None else f'{pe:.1f}'} | {'' if pm is None else f'{pm:.1f}'} |")
    return "\n".join(lines) + "\n"


def plot_points(root: Path, task: str, eps: list[dict], path: Path) -> None:
    """The evaluation's phone-frame object points over the training distribution (first camera frames), as
    the paper's figure 3: where the policy is asked to generalise."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from policies.data import load_store

    store = load_store(root / "datasets" / task / "dataset.zarr")
    train = np.concatenate([e.object_points for e in store.episodes if not e.augmented])
    aug = np.concatenate([e.object_points for e in store.episodes if e.augmented]) if any(
        e.augmented for e in store.episodes) else np.zeros((0, 3))
    ev = np.concatenate([np.array(e["points_cam"]) for e in eps if e.get("points_cam")]) if any(
        e.get("points_cam") for e in eps) else np.zeros((0, 3))
    fig = plt.figure(figsize=(6, 5))
    ax = fig.add_subplot(projection="3d")
    if len(aug):
        ax.scatter(*aug[::7].T, s=1, c="0.8", label="training, augmented")
    ax.scatter(*train.T, s=3, c="tab:blue", label="training (first Aria frame)")
    if len(ev):
        ax.scatter(*ev.T, s=12, c="tab:red", label="evaluation (phone frame)")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_zlabel("z (m)")
    ax.set_title(f"{task}: object points, camera frames (OpenCV axes)")
    ax.legend(loc="upper left", fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


# ------------------------------------------------------------------------------------------------ CLI
# scope -> where its fields sit in EvalParams
SET_SCOPES = {"eval": "", "scene": "scene.", "phone": "scene.phone.", "control": "control."}


def params_from_sets(sets: list[str], base: EvalParams | None = None) -> EvalParams:
    """``eval.X=V``, ``scene.X=V``, ``phone.X=V``, ``control.X=V`` -> EvalParams."""
    from pipeline.settings import apply_fields, split_sets

    flat = {SET_SCOPES[scope] + name: v for scope, kw in split_sets(sets, SET_SCOPES).items() for name, v in kw.items()}
    return apply_fields(base or EvalParams(), flat, "eval")


def task_params(root: Path, task: str, sets: list[str]) -> EvalParams:
    """EvalParams of ``task`` under project ``root``: its task.toml [eval] defaults, then ``sets``."""
    from pipeline.tasks import task_eval_sets

    return params_from_sets(task_eval_sets(root, task) + list(sets))


def resolve_policy(root: Path, task: str, checkpoint: str | None, train_sets: list[str], progress: bool) -> Path:
    if checkpoint:
        run = Path(checkpoint)
        if not (run / "weights.pt").exists() and not (run / "DONE").exists():
            raise FileNotFoundError(f"checkpoint {run}: no weights.pt and no DONE (a finished run folder of "
                                    f"`egozero train`, one policy's or an ensemble's)")
        return run
    from policies.train_cli import train_task

    return train_task(root, task, train_sets, progress=progress)  # as `egozero train --task` does


def cmd_eval(args: argparse.Namespace) -> int:
    from pipeline.tasks import Layout

    layout = Layout.from_env(args.root)
    root = layout.root
    p = task_params(root, args.task, args.sets)
    if args.episodes is not None:
        p = dataclasses.replace(p, episodes=args.episodes)
    if args.split is not None:
        p = dataclasses.replace(p, split=args.split)
    if args.actor == "oracle":
        actor = ActorSpec("oracle")
    elif args.actor == "replay":
        actor = ActorSpec("replay", str(root / "datasets" / args.task / "dataset.zarr"))
    elif args.actor in ("human", "noop"):
        actor = ActorSpec(args.actor)
    else:
        actor = ActorSpec("policy", str(resolve_policy(root, args.task, args.checkpoint, args.train_sets,
                                                       not args.quiet)))
    r = evaluate(args.task, actor, p, root, args.scheduler, args.workers, progress=not args.quiet)
    print(markdown(r))
    print(f"report: {r['dir']}/report.md  (json, videos/, points.png beside it); "
          f"{r['episodes_computed']} episodes computed in {r['wall_s']:.0f} s")
    return 0


def add_parser(sub) -> None:
    p = sub.add_parser("eval", help="evaluate a policy (or the scripted oracle) on the simulated Franka")
    p.add_argument("--task", required=True)
    p.add_argument("--episodes", type=int, default=None, help="default: the split's (dev 15, test 30)")
    p.add_argument("--split", choices=("dev", "test"), default=None,
                   help="evaluation scenes: dev (study and tune on it) or test (report it; the default)")
    p.add_argument("--checkpoint", default=None, help="a run folder of `egozero train` (default: the task's run)")
    p.add_argument("--actor", default="policy", choices=("policy", "oracle", "replay", "human", "noop"),
                   help="replay: the store's demonstrations' own action labels, each in its own scene; human: the "
                        "true fingertips of a scripted demonstration on the evaluation scene (retargeting check); noop: the "
                        "robot stays at its start (a control that must fail)")
    p.add_argument("--set", dest="sets", action="append", default=[], metavar="eval.X=V | scene.X=V | ...")
    p.add_argument("--train-set", dest="train_sets", action="append", default=[], metavar="train.X=V | policy.X=V")
    p.add_argument("--scheduler", default="local", help="local (default: LocalCluster), sync, or tcp://HOST:PORT")
    p.add_argument("--workers", type=int, default=None)
    p.add_argument("--root", default=None)
    p.add_argument("--quiet", action="store_true")
    p.set_defaults(func=cmd_eval)
