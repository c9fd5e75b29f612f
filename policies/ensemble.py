"""An ensemble of point policies: members trained alike on one store from consecutive seeds; the policy is
their mean chunk (``policies.inference.EnsemblePolicy``). Not in the paper.

    egozero train --task fruit --set ensemble.members=3

``runs/<task>/<key>/`` where key = hash(the members' run keys): config.json (the first member's policy and
train configs, ``members``: the member run folders beside it), offline.json (each member's), DONE. Each
member is an ordinary run (``policies.trainer.train`` with seed ``train.seed + i``), reused where it exists,
so an ensemble of 3 reuses the runs of seeds 0, 1, 2. ``members = 1``: the single run itself.
"""
from __future__ import annotations

import dataclasses
import json
import os
from dataclasses import dataclass
from pathlib import Path

from pipeline.hashing import hash_parts


@dataclass(frozen=True)
class EnsembleConfig:
    members: int = 1  # 1: one policy, as the paper


def train_ensemble(store_path: Path, runs_dir: Path, pcfg, tcfg, ecfg: EnsembleConfig, progress: bool = True) -> Path:
    """Train (or reuse) ``ecfg.members`` runs -> the ensemble's run folder (the single run where members = 1)."""
    from .trainer import train

    if ecfg.members < 1:
        raise ValueError(f"ensemble.members must be >= 1, got {ecfg.members}")
    runs = [train(store_path, runs_dir, pcfg, dataclasses.replace(tcfg, seed=tcfg.seed + i), progress=progress)
            for i in range(ecfg.members)]
    if ecfg.members == 1:
        return runs[0]
    cfgs = [json.loads((r / "config.json").read_text()) for r in runs]
    key = hash_parts("ensemble", [c["key"] for c in cfgs])
    run = runs_dir / key[:16]
    if (run / "DONE").exists():
        return run
    run.mkdir(parents=True, exist_ok=True)
    first = cfgs[0]
    config = {k: first[k] for k in ("policy", "train", "dataset", "dataset_key", "task", "point_names") if k in first}
    config.update({"key": key, "members": [r.name for r in runs], "seeds": [c["train"]["seed"] for c in cfgs]})
    for name, text in (("config.json", json.dumps(config, indent=1)),
                       ("offline.json", json.dumps([json.loads((r / "offline.json").read_text()) for r in runs],
                                                   indent=1))):
        tmp = run / (name + ".tmp")
        tmp.write_text(text)
        os.replace(tmp, run / name)
    (run / "DONE").write_text(key + "\n")
    return run
