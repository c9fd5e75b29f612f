"""``augment``: K seeded 3D copies of each episode, states and actions moved together.

Copy 0 is the episode itself. Copy k >= 1: a rotation about the first-camera origin by an angle
U(-``max_rotation_deg``, +``max_rotation_deg``) about a uniformly random axis, then a translation
U(-``max_translation_m``, +``max_translation_m``) per axis (the paper's ranges), applied to the object points
and to the thumb and index points of every action; each object point is also moved by N(0, ``point_noise_m``)
with probability ``point_noise_prob`` (the release). K = 0 is the no-augmentation ablation.

Outputs: object_points (K+1, N, 3) float32 · actions (K+1, T, 7) float32 · rotation (K+1, 3, 3) ·
translation (K+1, 3). Attributes: seeds.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation

from pipeline.stage import Output, stage


@dataclass(frozen=True)
class AugmentParams:
    copies: int = 10  # K
    max_rotation_deg: float = 30.0
    max_translation_m: float = 0.5
    point_noise_m: float = 0.01
    point_noise_prob: float = 0.1
    seed: int = 0


def copy_seed(seed: int, episode_id: str, k: int) -> int:
    return int(np.random.SeedSequence([seed, k, *episode_id.encode()]).generate_state(1)[0])


def transform(points: np.ndarray, actions: np.ndarray, R: np.ndarray, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """points (N, 3), actions (T, 7) -> both moved by x -> R x + t (the gripper column unchanged)."""
    a = actions.copy()
    a[:, 0:3] = actions[:, 0:3] @ R.T + t
    a[:, 3:6] = actions[:, 3:6] @ R.T + t
    return points @ R.T + t, a


def augment_episode(points: np.ndarray, actions: np.ndarray, episode_id: str, p: AugmentParams):
    pts, acts, Rs, ts, seeds = [points], [actions], [np.eye(3)], [np.zeros(3)], [None]
    for k in range(1, p.copies + 1):
        s = copy_seed(p.seed, episode_id, k)
        rng = np.random.default_rng(s)
        axis = rng.normal(size=3)
        axis /= np.linalg.norm(axis)
        R = Rotation.from_rotvec(axis * np.radians(rng.uniform(-p.max_rotation_deg, p.max_rotation_deg))).as_matrix()
        t = rng.uniform(-p.max_translation_m, p.max_translation_m, 3)
        q, a = transform(points, actions, R, t)
        noisy = rng.random(len(q)) < p.point_noise_prob
        q[noisy] += rng.normal(0, p.point_noise_m, (int(noisy.sum()), 3))
        pts.append(q)
        acts.append(a)
        Rs.append(R)
        ts.append(t)
        seeds.append(s)
    return (np.stack(pts).astype(np.float32), np.stack(acts).astype(np.float32), np.stack(Rs), np.stack(ts), seeds)


@stage("augment", upstream=("episode", "outliers"), params=AugmentParams)
def augment(inputs, params: AugmentParams) -> Output:
    ep = inputs["episode"]
    pts, acts, Rs, ts, seeds = augment_episode(ep["object_points"].astype(float), ep["actions"].astype(float),
                                               inputs.episode_id, params)
    return Output(arrays={"object_points": pts, "actions": acts, "rotation": Rs, "translation": ts},
                  attrs={"seeds": seeds, "point_names": ep.attrs["point_names"]})
