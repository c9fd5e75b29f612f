"""A closed-loop check without physics: roll the policy out on a demonstration's own object points.

The agent starts from the demonstration's first action and feeds its own aggregated actions back into the
history (as on the robot), for as many steps as the demonstration has. Measured per episode, in the store's
frame: where the gripper first closes against where the label first closes (the grasp), in cm, between the
midpoints of the thumb and index points; and whether it closed at all. The next-action error of
``offline_check`` feeds the true history; this one shows how the errors compound.
"""
from __future__ import annotations

import numpy as np

from .data import Episode, first_close
from .inference import Agent, Policy


def first_release(actions: np.ndarray) -> int | None:
    """actions (T, 7) -> the first open step after the first closed one, or None."""
    k = first_close(actions)
    if k is None:
        return None
    idx = np.nonzero(actions[k:, 6] <= 0)[0]
    return k + int(idx[0]) if len(idx) else None


def _midpoint(actions: np.ndarray, k: int | None) -> np.ndarray | None:
    return None if k is None else 0.5 * (actions[k, 0:3] + actions[k, 3:6])


def grasp_point(actions: np.ndarray) -> np.ndarray | None:
    """actions (T, 7) -> the tips' midpoint (3,) at the first closed step, or None."""
    return _midpoint(actions, first_close(actions))


def release_point(actions: np.ndarray) -> np.ndarray | None:
    """actions (T, 7) -> the tips' midpoint (3,) at the first release after the grasp, or None."""
    return _midpoint(actions, first_release(actions))


def rollout(policy: Policy, episode: Episode, extra_steps: int = 10) -> np.ndarray:
    """The agent's actions (T + extra_steps, 7) on ``episode``'s object points from its first action."""
    agent = Agent(policy)
    agent.reset(episode.object_points, episode.actions[0], episode.gravity)
    return np.stack([agent.step() for _ in range(len(episode.actions) + extra_steps)])


def grasp_errors(policy: Policy, episodes: list[Episode]) -> dict[str, float]:
    """Over ``episodes`` (those whose label closes): median and 80th-percentile grasp error (cm), the fraction
    within 2 cm, the fraction of rollouts that never close, and the median release error (cm; a rollout that
    never releases counts as infinitely far)."""
    grasp, release, never = [], [], 0
    for e in episodes:
        want = grasp_point(e.actions)
        if want is None:
            continue
        acts = rollout(policy, e)
        got = grasp_point(acts)
        never += got is None
        grasp.append(np.inf if got is None else 100 * float(np.linalg.norm(got - want)))
        want_r, got_r = release_point(e.actions), release_point(acts)
        if want_r is not None:
            release.append(np.inf if got_r is None else 100 * float(np.linalg.norm(got_r - want_r)))
    if not grasp:
        return {}
    g = np.array(grasp)
    out = {"grasp_error_cm_median": float(np.median(g)), "grasp_error_cm_p80": float(np.percentile(g, 80)),
           "grasp_within_2cm": float(np.mean(g <= 2.0)), "never_closed": never / len(g), "episodes": len(g)}
    if release:
        out["release_error_cm_median"] = float(np.median(release))
    return out
