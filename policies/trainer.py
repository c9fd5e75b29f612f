"""Behaviour cloning of the point policy on the final store, content-addressed like a stage.

    egozero train --task bread [--set train.steps=3000 --set policy.width=256 ...]

``runs/<task>/<key>/`` where key = hash(dataset content key, policy config, train config, code): weights.pt,
config.json, losses.json, loss.png, offline.json (held-out next-action error and gripper accuracy),
checkpoint.pt while training (an interrupted training resumes from it), DONE when finished (then reused).
"""
from __future__ import annotations

import dataclasses
import json
import os
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import torch

from pipeline.hashing import code_fingerprint, hash_parts

from .data import Samples, load_store, object_relative_closing, split_by_source
from .model import RELEASE, PointPolicy, PolicyConfig
from .waypoints import resample_by_path


@dataclass(frozen=True)
class TrainConfig:
    steps: int = 3000
    batch: int = 128
    lr: float = 5e-4
    weight_decay: float = 1e-4  # the release
    warmup: int = 100
    seed: int = 0
    val_fraction: float = 0.1
    point_noise_m: float = 0.01  # online object-point noise (the release: N(0, 1 cm) with p = 0.1)
    point_noise_prob: float = 0.1
    augmented: bool = True  # False: only the unaugmented copies (the no-augmentation ablation)
    eval_every: int = 250
    checkpoint_every: int = 250
    threads: int = 2
    store: str = ""  # another store (e.g. one built with other object points); "" = datasets/<task>/dataset.zarr
    # "object": thumb and index labels exchanged where needed so the closing direction has one sign relative
    # to the grasped object (policies.data.object_relative_closing); "label": as the demonstrations are
    closing_sign: str = "object"
    # not in the paper: > 0 re-spaces every demonstration's actions each this many metres of the tips' path
    # instead of at the recording's 10 Hz steps (policies.waypoints); 0: the time steps, as the paper
    waypoint_m: float = 0.0


# fields a run's config.json may lack, written before the field existed: the value such a run was trained with
LEGACY_FIELDS = {"embed_scale": 1.0, "modes": 1}

PRESETS = {"default": PolicyConfig(), "release": RELEASE}


def run_key(content_key: str, pcfg: PolicyConfig, tcfg: TrainConfig) -> str:
    return hash_parts("train", content_key, asdict(pcfg), {k: v for k, v in asdict(tcfg).items() if k != "threads"},
                      code_fingerprint("policies.trainer"))


def load_model(run_dir: Path) -> PointPolicy:
    cfg = json.loads((run_dir / "config.json").read_text())
    model = PointPolicy(PolicyConfig(**{**LEGACY_FIELDS, **cfg["policy"]}))
    model.load_state_dict(torch.load(run_dir / "weights.pt", map_location="cpu", weights_only=True))
    return model.eval()


def _lr(step: int, cfg: TrainConfig) -> float:
    if step < cfg.warmup:
        return cfg.lr * (step + 1) / cfg.warmup
    frac = (step - cfg.warmup) / max(cfg.steps - cfg.warmup, 1)
    return cfg.lr * (0.05 + 0.95 * 0.5 * (1 + np.cos(np.pi * min(frac, 1.0))))


@torch.no_grad()
def offline_check(model: PointPolicy, val: Samples) -> dict[str, float]:
    """On held-out demonstrations: mean error of the predicted next action (cm, thumb and index) and
    gripper accuracy (sign agreement), plus the validation loss."""
    model.eval()
    errs, acc, losses = [], [], []
    for s in range(0, len(val), 1024):
        idx = np.arange(s, min(s + 1024, len(val)))
        p, h, y = (torch.as_tensor(a) for a in val.batch(idx))
        pred = model(p, h)
        losses.append(float(model.training_loss(p, h, y)[0]) * len(idx))
        d = (pred[:, 0, :6] - y[:, 0, :6]).view(-1, 2, 3).norm(dim=-1).mean(-1)
        errs.append(d.numpy())
        acc.append(((pred[:, 0, 6] > 0) == (y[:, 0, 6] > 0)).numpy())
    model.train()
    return {"next_action_error_cm": float(100 * np.concatenate(errs).mean()),
            "gripper_accuracy": float(np.concatenate(acc).mean()), "val_loss": sum(losses) / len(val)}


def plot_losses(path: Path, log: dict) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 4))
    ax.semilogy(log["step"], log["train"], label="train", lw=0.8)
    if log["val_step"]:
        ax.semilogy(log["val_step"], log["val"], "o-", label="validation")
    ax.set_xlabel("step")
    ax.set_ylabel("loss (Gaussian NLL, sigma 0.1)")
    ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def train(store_path: Path, runs_dir: Path, pcfg: PolicyConfig, tcfg: TrainConfig, progress: bool = True) -> Path:
    """Train (or reuse, or resume) -> the run folder."""
    from tqdm import tqdm

    store = load_store(store_path)
    pcfg = dataclasses.replace(pcfg, points=len(store.episodes[0].object_points))
    key = run_key(store.content_key, pcfg, tcfg)
    run = runs_dir / key[:16]
    if (run / "DONE").exists():
        return run
    run.mkdir(parents=True, exist_ok=True)
    torch.manual_seed(tcfg.seed)
    torch.set_num_threads(tcfg.threads)
    rng = np.random.default_rng(tcfg.seed)
    eps = [e for e in store.episodes if tcfg.augmented or not e.augmented]
    closing = {}
    if tcfg.closing_sign == "object":
        eps, closing = object_relative_closing(eps, store.point_names)
    elif tcfg.closing_sign != "label":
        raise ValueError(f"train closing_sign must be 'object' or 'label', got {tcfg.closing_sign!r}")
    if tcfg.waypoint_m > 0:
        eps = [dataclasses.replace(e, actions=resample_by_path(e.actions, tcfg.waypoint_m).astype(np.float32))
               for e in eps]
    elif tcfg.waypoint_m < 0:
        raise ValueError(f"train waypoint_m must be >= 0, got {tcfg.waypoint_m}")
    tr_eps, va_eps = split_by_source(eps, tcfg.val_fraction, tcfg.seed)
    tr = Samples(tr_eps, pcfg.history, pcfg.chunk, pcfg.orient)
    va = Samples(va_eps, pcfg.history, pcfg.chunk, pcfg.orient) if va_eps else None
    model = PointPolicy(pcfg)
    opt = torch.optim.AdamW(model.parameters(), lr=tcfg.lr, weight_decay=tcfg.weight_decay)
    log = {"step": [], "train": [], "val_step": [], "val": [], "samples_per_s": None}
    start = 0
    ck = run / "checkpoint.pt"
    if ck.exists():  # resume
        state = torch.load(ck, map_location="cpu", weights_only=False)
        model.load_state_dict(state["model"])
        opt.load_state_dict(state["opt"])
        start, log = state["step"], state["log"]
        rng.bit_generator.state = state["rng"]
        torch.set_rng_state(state["torch_rng"])
    (run / "config.json").write_text(json.dumps({"policy": pcfg.to_dict(), "train": asdict(tcfg), "key": key,
                                                 "dataset": str(store_path), "dataset_key": store.content_key,
                                                 "task": store.task, "point_names": store.point_names,
                                                 "normalisation": "none (metres, first camera frame)",
                                                 "train_episodes": len(tr_eps), "val_sources": len(va_eps),
                                                 "closing_sign": closing}, indent=1))
    model.train()
    bar = tqdm(range(start, tcfg.steps), initial=start, total=tcfg.steps, desc=f"train {store.task}", disable=not progress)
    t0, n0 = time.perf_counter(), 0
    for step in bar:
        for g in opt.param_groups:
            g["lr"] = _lr(step, tcfg)
        idx = rng.integers(0, len(tr), tcfg.batch)
        p, h, y = (torch.as_tensor(a) for a in tr.batch(idx, rng, tcfg.point_noise_m, tcfg.point_noise_prob))
        loss, parts = model.training_loss(p, h, y)
        opt.zero_grad(set_to_none=True)
        loss.backward()
        torch.nn.utils.clip_grad_norm_(model.parameters(), 1.0)
        opt.step()
        n0 += tcfg.batch
        log["step"].append(step)
        log["train"].append(float(loss.detach()))
        if va is not None and ((step + 1) % tcfg.eval_every == 0 or step + 1 == tcfg.steps):
            m = offline_check(model, va)
            log["val_step"].append(step + 1)
            log["val"].append(m["val_loss"])
            bar.set_postfix(loss=f"{float(loss.detach()):.3f}", val=f"{m['val_loss']:.3f}", err_cm=f"{m['next_action_error_cm']:.2f}")
        elif step % 20 == 0:
            bar.set_postfix(loss=f"{float(loss.detach()):.3f}", pos=f"{parts['position']:.3f}", grip=f"{parts['gripper']:.3f}")
        if (step + 1) % tcfg.checkpoint_every == 0 and step + 1 < tcfg.steps:
            tmp = ck.with_suffix(".tmp")
            torch.save({"model": model.state_dict(), "opt": opt.state_dict(), "step": step + 1, "log": log,
                        "rng": rng.bit_generator.state, "torch_rng": torch.get_rng_state()}, tmp)
            os.replace(tmp, ck)
    log["samples_per_s"] = n0 / max(time.perf_counter() - t0, 1e-9)
    torch.save(model.state_dict(), run / "weights.pt")
    offline = offline_check(model, va) if va is not None else {}
    offline.update({"final_train_loss": float(np.mean(log["train"][-50:])) if log["train"] else None,
                    "samples_per_s": log["samples_per_s"], "steps": tcfg.steps})
    (run / "offline.json").write_text(json.dumps(offline, indent=1))
    (run / "losses.json").write_text(json.dumps(log))
    plot_losses(run / "loss.png", log)
    ck.unlink(missing_ok=True)
    (run / "DONE").write_text(key + "\n")
    return run


def parse_sets(sets: list[str]) -> tuple[PolicyConfig, TrainConfig]:
    """``policy.X=V`` and ``train.X=V`` (``policy.preset=NAME`` first picks the base) -> the two configs."""
    from pipeline.settings import apply_fields, split_sets

    scopes = split_sets(sets, ("policy", "train"))
    pol, tr = scopes.get("policy", {}), scopes.get("train", {})
    preset = str(pol.pop("preset", "default"))
    if preset not in PRESETS:
        raise ValueError(f"unknown policy preset {preset!r}; presets are {sorted(PRESETS)}")
    return apply_fields(PRESETS[preset], pol, "policy"), apply_fields(TrainConfig(), tr, "train")


def cmd_train(args) -> int:
    from pipeline.tasks import Layout

    layout = Layout.from_env(args.root)
    pcfg, tcfg = parse_sets(args.sets)
    store = Path(tcfg.store) if tcfg.store else layout.dataset_dir(args.task) / "dataset.zarr"
    run = train(store, layout.root / "runs" / args.task, pcfg, tcfg, progress=not args.quiet)
    off = json.loads((run / "offline.json").read_text())
    print(f"run {run}")
    if "next_action_error_cm" in off:
        print(f"held-out demonstrations: next-action error {off['next_action_error_cm']:.2f} cm, "
              f"gripper accuracy {100 * off['gripper_accuracy']:.1f} %, validation loss {off['val_loss']:.4f}")
    print(f"final training loss {off['final_train_loss']:.4f}; {off['samples_per_s']:.0f} samples/s")
    return 0


def add_parser(sub) -> None:
    p = sub.add_parser("train", help="train the point policy on datasets/<task>/dataset.zarr (cached by content)")
    p.add_argument("--task", required=True)
    p.add_argument("--root", default=None)
    p.add_argument("--set", dest="sets", action="append", default=[], metavar="train.X=V | policy.X=V")
    p.add_argument("--quiet", action="store_true")
    p.set_defaults(func=cmd_train)
