"""The scripted oracle: the task module's plan from the true object poses (``Task.oracle_plan``), TCP
waypoints for the same controller the policy drives. It proves each task solvable by this robot in this
physics.

A plan is a list of ``Waypoint(T_world_tcp, closed, duration_s)``; ``interpolate`` turns it into one TCP
command per control step (positions linear, orientations slerped).
"""
from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation, Slerp

from geometry import se3
from sim_eval.tasks.base import Waypoint


def plan(scene, T_world_tcp0: np.ndarray) -> list[Waypoint]:
    """Waypoints from the true object poses of ``scene`` (a RobotScene), starting at ``T_world_tcp0``: the
    task module's plan (``Task.oracle_plan``)."""
    return scene.task.oracle_plan(scene.layout, T_world_tcp0)


def interpolate(T_start: np.ndarray, closed0: bool, waypoints: list[Waypoint], control_hz: float
                ) -> list[tuple[np.ndarray, bool]]:
    """One (T_world_tcp, closed) per control step along the waypoints."""
    out = []
    T_prev, closed = T_start, closed0
    for w in waypoints:
        n = max(1, int(round(w.duration_s * control_hz)))
        rots = Slerp([0, 1], Rotation.from_matrix(np.stack([T_prev[:3, :3], w.T_world_tcp[:3, :3]])))
        for k in range(1, n + 1):
            s = k / n
            p = (1 - s) * T_prev[:3, 3] + s * w.T_world_tcp[:3, 3]
            out.append((se3.make_T(rots(s).as_matrix(), p), w.closed))
        T_prev = w.T_world_tcp
    return out

