"""A simulated recording's ground truth (``ground_truth/``), matched to an episode's frames. Real recordings
have none; every reader takes ``None`` for that."""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np

def ground_truth(recording: Path, t_s: np.ndarray, max_dt: float):
    """(frames.npz arrays, the matching ground-truth frame of each episode frame (T,), the demo dict) or None."""
    f = recording / "ground_truth/frames.npz"
    if not f.exists():
        return None
    gt = dict(np.load(f))
    meta = json.loads((recording / "ground_truth/episode.json").read_text())
    j = np.clip(np.searchsorted(gt["t_true_s"], t_s), 1, len(gt["t_true_s"]) - 1)
    j = np.where(np.abs(gt["t_true_s"][j - 1] - t_s) < np.abs(gt["t_true_s"][j] - t_s), j - 1, j)
    if np.max(np.abs(gt["t_true_s"][j] - t_s)) > max_dt:
        raise ValueError(f"{f}: episode frames do not match the ground-truth frames (clock offset?)")
    demo_ids = gt["demo_index"][j]
    demo = int(np.bincount(demo_ids[demo_ids >= 0]).argmax()) if (demo_ids >= 0).any() else 0
    return gt, j, meta["demos"][demo]
