"""``egozero train``: the trainer's command with the task's own training defaults.

``datasets/<task>/task.toml`` may hold a ``[train]`` table (``"policy.X" = V``, ``"train.X" = V``,
``"ensemble.members" = K``): they enter before the user's ``--set`` (which win), as ``[params]`` do for the
stages. ``egozero eval`` and ``egozero table`` resolve their policies the same way (``train_task``). Kept apart
from ``policies.trainer``, whose source is part of every run's key.
"""
from __future__ import annotations

import json
from pathlib import Path


def _split(sets: list[str]) -> tuple[list[str], list[str]]:
    """--set strings -> (the ``ensemble.*`` ones, the rest)."""
    ens = [s for s in sets if s.split("=", 1)[0].split(".", 1)[0] == "ensemble"]
    return ens, [s for s in sets if s not in ens]


def ensemble_config(sets: list[str]):
    """``ensemble.X=V`` strings -> ``EnsembleConfig``; other scopes are left to ``trainer.parse_sets``."""
    from pipeline.settings import apply_fields, split_sets

    from .ensemble import EnsembleConfig

    return apply_fields(EnsembleConfig(), split_sets(_split(sets)[0], ("ensemble",)).get("ensemble", {}), "ensemble")


def _task_sets(root: Path, task: str, sets: list[str]) -> list[str]:
    from pipeline.tasks import task_train_sets

    return task_train_sets(root, task) + list(sets)


def task_configs(root: Path, task: str, sets: list[str]):
    """(PolicyConfig, TrainConfig) of ``task`` under project ``root``: its [train] defaults, then ``sets``
    (``ensemble.*`` left out: ``train_task`` reads them)."""
    from .trainer import parse_sets

    return parse_sets(_split(_task_sets(root, task, sets))[1])


def train_task(root: Path, task: str, sets: list[str], store: Path | None = None, progress: bool = True) -> Path:
    """Train (or reuse) ``task``'s policy as ``egozero train --task`` does -> its run folder (an ensemble's
    where ``ensemble.members`` > 1). ``store``: default ``train.store`` or datasets/<task>/dataset.zarr."""
    from .ensemble import train_ensemble
    from .trainer import parse_sets

    ens, rest = _split(_task_sets(root, task, sets))
    pcfg, tcfg = parse_sets(rest)
    if store is None:
        store = Path(tcfg.store) if tcfg.store else Path(root) / "datasets" / task / "dataset.zarr"
    return train_ensemble(Path(store), Path(root) / "runs" / task, pcfg, tcfg, ensemble_config(ens), progress=progress)


def cmd_train(args) -> int:
    from pipeline.tasks import Layout

    root = Layout.from_env(args.root).root
    run = train_task(root, args.task, args.sets, progress=not args.quiet)
    print(f"run {run}")
    off = json.loads((run / "offline.json").read_text())
    for i, o in enumerate(off if isinstance(off, list) else [off]):
        who = f"member {i}: " if isinstance(off, list) else ""
        if "next_action_error_cm" in o:
            print(f"{who}held-out demonstrations: next-action error {o['next_action_error_cm']:.2f} cm, "
                  f"gripper accuracy {100 * o['gripper_accuracy']:.1f} %, validation loss {o['val_loss']:.4f}")
        print(f"{who}final training loss {o['final_train_loss']:.4f}; {o['samples_per_s']:.0f} samples/s")
    return 0


def add_parser(sub) -> None:
    from .trainer import add_parser as trainer_parser

    trainer_parser(sub)  # the trainer's own arguments
    sub.choices["train"].set_defaults(func=cmd_train)
