"""The affordance baseline (the paper's Table 1, "from affordances"): predict the grasp and the release from
the object points, then execute a straight path between them open loop.

The model is an MLP from the flattened object points (N, 3) to the thumb and index tips at the first grasp
and at the release (the last closed action), (2, 6), all in the first camera frame. Trained on the same store
(augmented copies included) with a squared error; content-addressed in ``runs/<task>/affordance-<key>/``.
"""
from __future__ import annotations

import json
import os
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import torch
from torch import nn

from pipeline.hashing import code_fingerprint, hash_parts

from .data import load_store


@dataclass(frozen=True)
class AffordanceConfig:
    width: int = 256
    steps: int = 3000
    batch: int = 128
    lr: float = 1e-3
    seed: int = 0


class AffordanceModel(nn.Module):
    def __init__(self, points: int, width: int):
        super().__init__()
        self.points = points
        self.net = nn.Sequential(nn.Linear(3 * points, width), nn.GELU(), nn.Linear(width, width), nn.GELU(),
                                 nn.Linear(width, 12))

    def forward(self, pts: torch.Tensor) -> torch.Tensor:
        """(B, N, 3) -> (B, 2, 6): thumb and index tips at the grasp and at the release."""
        return self.net(pts.flatten(1)).view(-1, 2, 6)


def grasp_release(actions: np.ndarray) -> np.ndarray | None:
    """(2, 6) thumb + index tips at the first closed action and at the last closed one; None if never closed."""
    closed = np.nonzero(actions[:, 6] > 0)[0]
    if not len(closed):
        return None
    return np.stack([actions[closed[0], :6], actions[closed[-1], :6]])


def train_affordance(store_path: Path, runs_dir: Path, cfg: AffordanceConfig = AffordanceConfig()) -> Path:
    store = load_store(store_path)
    key = hash_parts("affordance", store.content_key, asdict(cfg), code_fingerprint("policies.affordance"))
    run = runs_dir / f"affordance-{key[:16]}"
    if (run / "DONE").exists():
        return run
    X, Y = [], []
    for e in store.episodes:
        y = grasp_release(e.actions)
        if y is not None:
            X.append(e.object_points)
            Y.append(y)
    if not X:
        raise ValueError(f"{store_path}: no episode closes the gripper; nothing to learn affordances from")
    X, Y = torch.as_tensor(np.stack(X)), torch.as_tensor(np.stack(Y).astype(np.float32))
    torch.manual_seed(cfg.seed)
    model = AffordanceModel(X.shape[1], cfg.width)
    opt = torch.optim.AdamW(model.parameters(), lr=cfg.lr, weight_decay=1e-4)
    g = torch.Generator().manual_seed(cfg.seed)
    for step in range(cfg.steps):
        idx = torch.randint(0, len(X), (cfg.batch,), generator=g)
        loss = ((model(X[idx]) - Y[idx]) ** 2).mean()
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
    with torch.no_grad():
        err_cm = float(100 * (model(X) - Y).view(-1, 2, 2, 3).norm(dim=-1).mean())
    run.mkdir(parents=True, exist_ok=True)
    torch.save(model.state_dict(), run / "weights.pt")
    (run / "config.json").write_text(json.dumps({"kind": "affordance", "key": key, "config": asdict(cfg),
                                                 "points": int(X.shape[1]), "dataset": str(store_path),
                                                 "dataset_key": store.content_key, "train_error_cm": err_cm}, indent=1))
    tmp = run / "DONE.tmp"
    tmp.write_text(key + "\n")
    os.replace(tmp, run / "DONE")
    return run


def load_affordance(run: Path) -> AffordanceModel:
    c = json.loads((Path(run) / "config.json").read_text())
    m = AffordanceModel(c["points"], c["config"]["width"])
    m.load_state_dict(torch.load(Path(run) / "weights.pt", map_location="cpu", weights_only=True))
    return m.eval()
