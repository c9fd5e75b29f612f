"""Training samples from the final store ``datasets/<task>/dataset.zarr`` (see stages.report).

A sample at step t of an episode: the episode's object points (N, 3), the history of the last ``h`` actions
(h, 7) ending at t (the first action repeated before the start), and the target chunk of the next ``l``
actions (l, 7) after t (the last action repeated past the end). Split by source demonstration: all copies
of one demonstration are on the same side.
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from pipeline.store import read_store

from .frames import canonical_frame, to_canonical


@dataclass
class Episode:
    episode_id: str
    source: str
    augmented: bool
    object_points: np.ndarray  # (N, 3) float32
    actions: np.ndarray  # (T, 7) float32
    gravity: np.ndarray | None = None  # (3,) unit gravity direction in the episode's frame (None: older store)


@dataclass
class Store:
    task: str
    content_key: str
    point_names: list[str]
    episodes: list[Episode]


def load_store(path: Path) -> Store:
    path = Path(path)
    if not path.exists():
        raise FileNotFoundError(f"no dataset store {path}: build it with `egozero dataset --task <task>`")
    attrs, arrays, ep_attrs = read_store(path)
    eps = []
    for eid in sorted(arrays):
        a, at = arrays[eid], ep_attrs[eid]
        if "object_points" not in a or "actions" not in a:
            raise ValueError(f"{path}: episode {eid} lacks object_points or actions")
        eps.append(Episode(eid, at.get("source_episode", eid), at.get("augmentation", "none") != "none",
                           a["object_points"].astype(np.float32), a["actions"].astype(np.float32),
                           a["gravity"].astype(np.float64) if "gravity" in a else None))
    if not eps:
        raise ValueError(f"{path}: the store holds no episodes")
    return Store(attrs.get("task", ""), attrs.get("content_key", ""), list(attrs.get("point_names", [])), eps)


def split_by_source(episodes: list[Episode], val_fraction: float, seed: int) -> tuple[list[Episode], list[Episode]]:
    """(train, validation): whole source demonstrations go to validation; validation keeps only their
    unaugmented copy (what a real scene looks like)."""
    sources = sorted({e.source for e in episodes})
    rng = np.random.default_rng(seed)
    n_val = max(1, int(round(val_fraction * len(sources)))) if len(sources) > 1 else 0
    val = set(rng.choice(sources, n_val, replace=False).tolist()) if n_val else set()
    train = [e for e in episodes if e.source not in val]
    valid = [e for e in episodes if e.source in val and not e.augmented]
    return train, valid


def oriented(e: Episode, orient: str) -> Episode:
    """``e`` in the policy's orientation frame (policies.frames): as stored for "camera", rotated for "gravity"."""
    if orient == "camera":
        return e
    if orient != "gravity":
        raise ValueError(f"policy orient must be 'camera' or 'gravity', got {orient!r}")
    if e.gravity is None:
        raise ValueError(f"episode {e.episode_id} has no gravity: rebuild the store (`egozero dataset`) to train "
                         "with policy.orient=gravity")
    R, o = canonical_frame(e.object_points, e.actions[0], e.gravity)
    pts, acts = to_canonical(e.object_points, e.actions, R, o)
    return Episode(e.episode_id, e.source, e.augmented, pts.astype(np.float32), acts.astype(np.float32),
                   (R @ e.gravity).astype(np.float64))


SWAP_TIPS = [3, 4, 5, 0, 1, 2, 6]  # an action (7,) with thumb and index exchanged


def first_close(actions: np.ndarray) -> int | None:
    """actions (T, 7) -> the first step whose gripper value is closed (> 0), or None."""
    idx = np.nonzero(actions[:, 6] > 0)[0]
    return int(idx[0]) if len(idx) else None


def object_relative_closing(episodes: list[Episode], point_names: list[str], min_agreement: float = 0.2
                            ) -> tuple[list[Episode], dict]:
    """The episodes with thumb and index exchanged where needed so that the closing direction (thumb -> index)
    has one sign relative to the grasped object's own points.

    A parallel gripper closes the same both ways, but a person's choice of the two flips with the object's
    orientation (the hand turns the shorter way), a step the policy would have to learn and blurs near it.
    The grasped object: the one whose points' centroid is nearest the fingertips at the first grasp (the
    last step if none), in most episodes (it needs >= 3 points). Per episode m_e = (P_obj - mean) v (n,), v
    the unit thumb -> index direction at the first grasp; the object-fixed reference a (n,) is the top right
    singular vector of the stacked m_e (unchanged by any episode's flip); an episode with m_e . a < 0 is
    exchanged, for every step. Rigid motions leave m_e as it is, so an augmented copy gets its source's
    choice. Episodes with |m_e . a| < ``min_agreement`` |m_e| stay as labelled. Returns (episodes, info)."""
    from stages.shapes import objects_of

    if not episodes:
        return episodes, {"object": None}
    objects = objects_of(point_names)
    grasps = []  # (E, 7) each episode's action at its first grasp
    votes: dict[str, int] = {}
    for e in episodes:
        k = first_close(e.actions)
        a = e.actions[len(e.actions) - 1 if k is None else k].astype(float)
        mid = 0.5 * (a[0:3] + a[3:6])
        o = min(objects, key=lambda o: np.linalg.norm(e.object_points[objects[o]].mean(0) - mid))
        votes[o] = votes.get(o, 0) + 1
        grasps.append(a)
    obj = max(votes, key=votes.get)
    idx = objects[obj]
    if len(idx) < 3:
        return episodes, {"object": obj, "skipped": f"the grasped object {obj!r} has {len(idx)} point(s)"}
    m = []
    for e, a in zip(episodes, grasps):
        v = a[3:6] - a[0:3]
        P = e.object_points[idx].astype(float)
        m.append((P - P.mean(0)) @ (v / max(np.linalg.norm(v), 1e-9)))
    m = np.array(m)  # (E, n)
    ref = np.linalg.svd(m, full_matrices=False)[2][0]
    swap = m @ ref < -min_agreement * np.linalg.norm(m, axis=1)
    out = [Episode(e.episode_id, e.source, e.augmented, e.object_points, e.actions[:, SWAP_TIPS], e.gravity)
           if sw else e for e, sw in zip(episodes, swap)]
    return out, {"object": obj, "swapped": int(swap.sum()), "episodes": len(episodes)}


def window(actions: np.ndarray, t: int, history: int, chunk: int) -> tuple[np.ndarray, np.ndarray]:
    """(history (h, 7) ending at step t, chunk (l, 7) of steps t+1 .. t+l), clamped at the ends."""
    T = len(actions)
    hi = np.clip(np.arange(t - history + 1, t + 1), 0, T - 1)
    ci = np.clip(np.arange(t + 1, t + 1 + chunk), 0, T - 1)
    return actions[hi], actions[ci]


class Samples:
    """Every (episode, step) of a list of episodes, as arrays for fast batching."""

    def __init__(self, episodes: list[Episode], history: int, chunk: int, orient: str = "camera"):
        if not episodes:
            raise ValueError("no episodes to sample from")
        episodes = [oriented(e, orient) for e in episodes]
        self.points = np.stack([e.object_points for e in episodes])  # (E, N, 3)
        idx = [(k, t) for k, e in enumerate(episodes) for t in range(len(e.actions) - 1)]
        self.ep = np.array([k for k, _ in idx])
        hist, tgt = zip(*(window(episodes[k].actions, t, history, chunk) for k, t in idx))
        self.history = np.stack(hist).astype(np.float32)  # (S, h, 7)
        self.target = np.stack(tgt).astype(np.float32)  # (S, l, 7)

    def __len__(self) -> int:
        return len(self.ep)

    def batch(self, idx: np.ndarray, rng: np.random.Generator | None = None, noise_m: float = 0.0,
              noise_prob: float = 0.0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        pts = self.points[self.ep[idx]].copy()
        if rng is not None and noise_m > 0 and noise_prob > 0:  # the online object-point noise
            m = rng.random(pts.shape[:2]) < noise_prob
            pts[m] += rng.normal(0, noise_m, (int(m.sum()), 3)).astype(np.float32)
        return pts, self.history[idx], self.target[idx]
