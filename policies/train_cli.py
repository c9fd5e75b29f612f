"""``egozero train``: the trainer's command with the task's own training defaults.

``datasets/<task>/task.toml`` may hold a ``[train]`` table (``"policy.X" = V``, ``"train.X" = V``): they
enter before the user's ``--set`` (which win), as ``[params]`` do for the stages. ``egozero eval`` and
``egozero table`` resolve their policies the same way (``pipeline.tasks.task_train_sets``). Kept apart from
``policies.trainer``, whose source is part of every run's key.
"""
from __future__ import annotations

from pathlib import Path


def task_configs(root: Path, task: str, sets: list[str]):
    """(PolicyConfig, TrainConfig) of ``task`` under project ``root``: its [train] defaults, then ``sets``."""
    from pipeline.tasks import task_train_sets

    from .trainer import parse_sets

    return parse_sets(task_train_sets(root, task) + list(sets))


def cmd_train(args) -> int:
    from pipeline.tasks import Layout, task_train_sets

    from .trainer import cmd_train as train_command

    args.sets = task_train_sets(Layout.from_env(args.root).root, args.task) + list(args.sets)
    return train_command(args)


def add_parser(sub) -> None:
    from .trainer import add_parser as trainer_parser

    trainer_parser(sub)  # the trainer's own arguments
    sub.choices["train"].set_defaults(func=cmd_train)
