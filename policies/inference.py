"""Closed-loop inference: ``act(object_points, history) -> chunk`` and ACT-style temporal aggregation.

At control step t the policy predicts the chunk for steps t+1 .. t+l. The action executed at step s is the
weighted mean of every prediction made for s by the chunks still covering it, with weight exp(-m i) where
i = 0 is the oldest prediction (ACT, m = 0.01); the gripper is closed (+1) when the aggregated value is > 0.
The executed action enters the history. ``steps`` (not in ACT or the paper; 0: the whole chunk) keeps only
the first ``steps`` actions of each chunk for the mean: a chunk's later actions are the ones furthest
ahead, whose regression to the mean cuts corners (a stroke's start and end), and a mean over up to ``l``
of them lags by about half a chunk.

A parallel gripper closes the same way along thumb -> index and index -> thumb, and the labels' choice
between the two flips with the object's orientation (the person turns the hand the shorter way). So the
mean is axial: a prediction whose thumb -> index vector points against the last executed one (or, at the
first step, the oldest prediction's) enters with thumb and index swapped. Without it two chunks that chose
opposite labellings average to a point and the gripper's yaw follows noise. ``axial=False``: plain means.
"""
from __future__ import annotations

from collections import deque
from pathlib import Path

import numpy as np
import torch

from .data import SWAP_TIPS
from .frames import canonical_frame, from_canonical_action, to_canonical
from .model import PointPolicy


class Policy:
    """A trained policy on the CPU: ``act`` for one observation."""

    def __init__(self, model: PointPolicy):
        self.model = model.eval()
        self.cfg = model.cfg

    @classmethod
    def load(cls, run_dir: Path) -> "Policy":
        from .trainer import load_model

        return cls(load_model(Path(run_dir)))

    @torch.no_grad()
    def act(self, object_points: np.ndarray, history: np.ndarray) -> np.ndarray:
        """object_points (N, 3), history (h, 7), oldest first -> chunk (l, 7) of the next actions."""
        p = torch.as_tensor(np.asarray(object_points, np.float32))[None]
        h = torch.as_tensor(np.asarray(history, np.float32))[None]
        return self.model(p, h)[0].numpy().astype(np.float64)


class EnsemblePolicy:
    """The mean chunk of several policies trained alike on one store from different seeds (a deep ensemble;
    not in the paper). Seeds alone moved the fruit's `test` success 14-22/30 and its 100 `dev` scenes 63-81
    (docs/benchmarks.md 2026-12-24 (e)); the three seeds' ensemble scored 79. Each member's
    chunk enters axially (``TemporalAggregator``): a step whose thumb -> index points against the first
    member's enters with thumb and index swapped; the gripper value is the plain mean."""

    def __init__(self, members: list[Policy]):
        if not members:
            raise ValueError("an ensemble needs at least one member policy")
        c0 = members[0].cfg
        for m in members[1:]:
            for f in ("points", "history", "chunk", "orient"):
                if getattr(m.cfg, f) != getattr(c0, f):
                    raise ValueError(f"ensemble members differ in {f}: {getattr(c0, f)} and {getattr(m.cfg, f)}")
        self.members, self.cfg = members, c0

    def act(self, object_points: np.ndarray, history: np.ndarray) -> np.ndarray:
        """object_points (N, 3), history (h, 7), oldest first -> the members' mean chunk (l, 7)."""
        chunks = [m.act(object_points, history) for m in self.members]
        ref = chunks[0][:, 3:6] - chunks[0][:, 0:3]
        out = np.zeros_like(chunks[0])
        for c in chunks:
            flip = ((c[:, 3:6] - c[:, 0:3]) * ref).sum(1) < 0
            c = c.copy()
            c[flip] = c[flip][:, SWAP_TIPS]
            out += c
        return out / len(chunks)


def load_policy(run_dir: Path) -> Policy | EnsemblePolicy:
    """The policy of a run folder of ``egozero train``: one model, or, where its config.json lists
    ``members`` (run folders beside it), their ensemble."""
    import json

    run_dir = Path(run_dir)
    cfg = json.loads((run_dir / "config.json").read_text())
    if "members" in cfg:
        return EnsemblePolicy([Policy.load(run_dir.parent / m) for m in cfg["members"]])
    return Policy.load(run_dir)


class TemporalAggregator:
    """Overlapping chunks -> one action per step."""

    def __init__(self, chunk: int, m: float = 0.01, axial: bool = True, steps: int = 0):
        if not 0 <= steps <= chunk:
            raise ValueError(f"aggregation steps must be within 0..{chunk} (the chunk), got {steps}")
        self.chunk, self.m, self.axial, self.steps = chunk, m, axial, steps or chunk
        self.preds: dict[int, list[np.ndarray]] = {}  # step -> predictions, oldest first
        self.last_half: np.ndarray | None = None  # (3,) the last executed action's index - thumb

    def add(self, step: int, chunk: np.ndarray) -> None:
        """``chunk`` (l, 7) predicted at ``step`` for steps step+1 .. step+l."""
        for i, a in enumerate(chunk[: self.steps]):
            self.preds.setdefault(step + 1 + i, []).append(np.asarray(a, float))

    def action(self, step: int) -> np.ndarray:
        """The aggregated action (7,) for ``step``; gripper as +1 / -1."""
        ps = self.preds.get(step)
        if not ps:
            raise KeyError(f"no prediction covers step {step}")
        w = np.exp(-self.m * np.arange(len(ps)))
        P = np.stack(ps)
        if self.axial:
            ref = self.last_half if self.last_half is not None else P[0, 3:6] - P[0, 0:3]
            flip = ((P[:, 3:6] - P[:, 0:3]) @ ref) < 0
            P[flip] = P[flip][:, SWAP_TIPS]
        a = (w[:, None] * P).sum(0) / w.sum()
        self.last_half = a[3:6] - a[0:3]
        a[6] = 1.0 if a[6] > 0 else -1.0
        for s in [s for s in self.preds if s <= step]:
            del self.preds[s]  # nothing will ask for the past again
        return a


class Agent:
    """Runs a policy closed-loop: ``reset`` with the object points and the start pose, then ``step``."""

    def __init__(self, policy: Policy, m: float = 0.01, steps: int = 0):
        """``steps``: how many actions of each chunk enter the temporal mean (0: all; ``TemporalAggregator``)."""
        self.policy, self.m, self.steps = policy, m, steps

    def reset(self, object_points: np.ndarray, start_action: np.ndarray, gravity: np.ndarray | None = None) -> None:
        """object_points (N, 3), start_action (7,) and gravity (3,) in the camera frame; gravity is needed by a
        policy with ``orient="gravity"``."""
        self.points, start = object_points, np.asarray(start_action, float)  # points: an image for a vision policy
        self.R = self.o = None
        orient = getattr(self.policy.cfg, "orient", "camera")
        if orient == "gravity":
            if gravity is None:
                raise ValueError("this policy (orient='gravity') needs the gravity direction in the camera frame")
            self.R, self.o = canonical_frame(np.asarray(object_points, float), start, gravity)
            self.points, start = to_canonical(object_points, start, self.R, self.o)
        elif orient != "camera":
            raise ValueError(f"policy orient must be 'camera' or 'gravity', got {orient!r}")
        self.t = 0
        self.history = deque([start] * self.policy.cfg.history, maxlen=self.policy.cfg.history)
        self.agg = TemporalAggregator(self.policy.cfg.chunk, self.m, steps=self.steps)

    def step(self) -> np.ndarray:
        """The action (7,) to execute next (thumb xyz, index xyz, gripper +-1), camera frame."""
        self.agg.add(self.t, self.policy.act(self.points, np.stack(self.history)))
        self.t += 1
        a = self.agg.action(self.t)
        self.history.append(a)
        return a if self.R is None else from_canonical_action(a, self.R, self.o)
