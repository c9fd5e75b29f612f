"""Action labels re-spaced by the hand's path instead of the clock (not in the paper; off by default).

A demonstration's actions are the tips at the recording's time steps (10 Hz). People move at different
speeds, and each segment of a motion (reach, close, lift, carry, stroke) lasts a different time in each
demonstration, so at a given place the next ``l`` time steps cover a different stretch of the path in each
one. A deterministic chunk regressed on them is their mean: where the path turns (a descent that becomes a
stroke, a carry that becomes a drop) the means of the stretches before and after the turn cut the corner,
and the stroke starts late and ends early. The robot already executes the policy's actions as waypoints
(``sim_eval.robot.control.Pacer`` takes the next one once the arm has reached the last), so nothing there
needs the clock.

``resample_by_path`` re-spaces one demonstration's actions every ``step_m`` of the path its tips travel
(measured on a lightly smoothed copy, so that the labels' frame-to-frame noise, about 1 cm here, does not
count as travel), keeping a sample exactly at each change of the gripper.
"""
from __future__ import annotations

import numpy as np
from scipy.ndimage import gaussian_filter1d


def path_length(actions: np.ndarray, smooth_steps: float = 1.0) -> np.ndarray:
    """actions (T, 7) -> the cumulative path s (T,) in metres: the smoothed tips' midpoint's travel plus half
    the change of their separation (what each tip moves when the hand closes in place); strictly increasing."""
    a = np.asarray(actions, float)
    if a.ndim != 2 or a.shape[1] != 7:
        raise ValueError(f"actions must be (T, 7), got {a.shape}")
    mid, width = 0.5 * (a[:, 0:3] + a[:, 3:6]), np.linalg.norm(a[:, 3:6] - a[:, 0:3], axis=1)
    if smooth_steps > 0 and len(a) > 1:
        mid = gaussian_filter1d(mid, smooth_steps, axis=0, mode="nearest")
        width = gaussian_filter1d(width, smooth_steps, mode="nearest")
    ds = np.linalg.norm(np.diff(mid, axis=0), axis=1) + 0.5 * np.abs(np.diff(width)) + 1e-9
    return np.concatenate([[0.0], np.cumsum(ds)])


def resample_by_path(actions: np.ndarray, step_m: float, smooth_steps: float = 1.0) -> np.ndarray:
    """actions (T, 7) -> actions (T', 7) one every ``step_m`` of path (``path_length``), the tips linearly
    interpolated between the recorded steps and the gripper taken from the recorded step at or before each
    sample; the first and the last action are kept, and every change of the gripper gets a sample at the
    step where it changes (uniform samples within step_m / 3 of these dropped: no two samples are closer)."""
    if not step_m > 0:
        raise ValueError(f"waypoint step must be > 0 m, got {step_m}")
    a = np.asarray(actions, float)
    s = path_length(a, smooth_steps)
    if len(a) < 2:
        return a.copy()
    changes = np.nonzero(np.diff(a[:, 6] > 0))[0] + 1  # the first step of each new gripper state
    grid = np.arange(0.0, s[-1], step_m)
    keep = np.ones(len(grid), bool)
    for sk in np.concatenate([s[changes], [s[-1]]]):
        keep &= np.abs(grid - sk) >= step_m / 3
    targets = np.unique(np.concatenate([grid[keep], s[changes], [s[-1]]]))
    u = np.interp(targets, s, np.arange(len(a), dtype=float))  # fractional recorded step of each sample
    lo = np.clip(np.floor(u + 1e-9).astype(int), 0, len(a) - 1)
    hi = np.minimum(lo + 1, len(a) - 1)
    f = (u - lo)[:, None]
    out = (1 - f) * a[lo] + f * a[hi]
    out[:, 6] = a[lo, 6]
    return out
