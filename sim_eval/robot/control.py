"""From the policy's action to the robot: the TCP pose, the gripper, and one control period of IK + physics.

An action (7,) is the thumb tip, the index tip (robot frame, metres) and the gripper (+1 closed, -1 open).
The TCP goes to the midpoint of the two tips, moved by the task's pad offset along the approach. The
approach direction is the task's grasp spec (``Task.grasp``: ``down`` for pick-and-place; ``forward`` and pitched 40 deg down
for the oven's handle); the gripper's closing axis is the thumb-to-index direction (``thumb_index``) or, for
a handle grasped across its bar, in the vertical plane of the approach, which is perpendicular to the
thumb-to-index direction (``across``). Of the two equivalent gripper orientations (closing axis +-), the one nearer the previous
command is kept, so the wrist never flips half a turn.
"""
from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from geometry import se3

from sim_eval.tasks.base import GraspSpec
from sim_eval.world.hand import (REST_PITCH, REST_POS, REST_YAW, HandShape, keypoints_palm, palm_rotation,
                                 pinch_midpoint_palm)

from .franka import FINGER_CLOSED_CMD, FINGER_MAX


@lru_cache(maxsize=None)
def hand_pinch_yaw_offset_deg(closure: float = 0.35, pitch: float = 0.7) -> float:
    """The angle (deg) that turns the simulated hand's thumb -> index direction, projected on the table, onto
    its palm's lateral axis (across the fingers), at a closure where the gripper label switches (tips ~5.5 cm
    apart) and a typical pitch: the retargeting constant between this hand and a parallel gripper."""
    kp = keypoints_palm(HandShape(1.0), closure)
    R = palm_rotation(0.0, pitch)
    v, lateral = R @ (kp[8] - kp[4]), R[:, 0]
    d = np.degrees(np.arctan2(lateral[1], lateral[0]) - np.arctan2(v[1], v[0]))
    return float((d + 90.0) % 180.0 - 90.0)  # the closing axis has no sign


def _unit(v: np.ndarray) -> np.ndarray:
    n = float(np.linalg.norm(v))
    return v / n if n > 1e-9 else v


def tcp_from_action(action_base: np.ndarray, spec: GraspSpec, R_prev: np.ndarray | None = None,
                    table_z: float = 0.0, closed_prev: bool = False) -> tuple[np.ndarray, bool]:
    """T_base_tcp (4, 4) and gripper closed? for an action (7,) in the base frame (z = 0 at the table top).
    ``R_prev``, ``closed_prev``: the last command's orientation and gripper (wrist continuity)."""
    thumb, index = np.asarray(action_base[:3], float), np.asarray(action_base[3:6], float)
    mid = 0.5 * (thumb + index)
    d = index - thumb
    d_h = _unit(np.array([d[0], d[1], 0.0]))
    if not np.any(d_h):
        d_h = np.array([0.0, 1.0, 0.0])
    if spec.closing_yaw_offset_deg:
        off = np.radians(spec.closing_yaw_offset_deg)
        c, s_ = np.cos(off), np.sin(off)
        d_h = np.array([c * d_h[0] - s_ * d_h[1], s_ * d_h[0] + c * d_h[1], 0.0])
    if spec.approach == "down":
        z = np.array([0.0, 0.0, -1.0])
        y = d_h if spec.closing == "thumb_index" else np.array([-d_h[1], d_h[0], 0.0])
    elif spec.approach == "forward":
        h = np.array([-d_h[1], d_h[0], 0.0]) if spec.closing == "across" else d_h
        if h @ _unit(np.array([mid[0], mid[1], 0.0])) < 0:  # away from the base, towards the object
            h = -h
        pitch = np.radians(spec.pitch_deg)
        z = np.cos(pitch) * h - np.sin(pitch) * np.array([0.0, 0.0, 1.0])
        y = (np.sin(pitch) * h + np.cos(pitch) * np.array([0.0, 0.0, 1.0]) if spec.closing == "across"
             else np.array([-h[1], h[0], 0.0]))
    else:
        raise ValueError(f"grasp approach must be 'down' or 'forward', got {spec.approach!r}")
    R = np.stack([np.cross(y, z), y, z], -1)
    if spec.yaw_source not in ("first_closed", "last_open"):
        raise ValueError(f"grasp yaw_source must be 'first_closed' or 'last_open', got {spec.yaw_source!r}")
    closing = bool(action_base[6] > 0) and spec.yaw_source == "last_open"
    if R_prev is not None and (closed_prev or closing) and spec.hold_yaw_closed:
        R = R_prev  # closed, the tips are ~1.5 cm apart and their direction is noise: the wrist holds
    elif R_prev is not None and np.trace(R_prev.T @ R) < np.trace(R_prev.T @ (R @ np.diag([-1.0, -1.0, 1.0]))):
        R = R @ np.diag([-1.0, -1.0, 1.0])  # the same grasp, the closing axis reversed
    p = mid + spec.pad_offset_m * z
    if action_base[6] > 0:
        p[2] -= spec.press_m
    p[2] = max(p[2], table_z + spec.min_height_m)
    return se3.make_T(R, p), bool(action_base[6] > 0)


class ArcWrist:
    """The wrist turned with a handle held across its bar (``GraspSpec.closed_wrist="arc"``). A bar grasped across
    its axis (the TCP's x at the close) that a hinge parallel to it carries round turns with the door: a gripper
    whose orientation is held clamps it, and the door then turns only by turning the hand or by slipping out of the
    fingers. The angle swept is read from the commanded fingertips' midpoints alone: in the plane across the bar,
    the chord from where the gripper closed to the current command turns from the path's first direction (the
    chord once it is ``start_m`` long) by half the arc's angle (the inscribed-angle theorem), so the door has turned
    twice the chord's turn. The first direction is itself a chord, so the estimate lags the door by the angle of
    that first ``start_m`` of arc (6 deg on the oven's 18 cm radius). ``turn(mid)`` -> the angle (rad), the sense
    the chord's about the axis as it points; 0 until the path has left the close by ``start_m``; its size never
    above ``max_rad``."""

    def __init__(self, mid_close: np.ndarray, axis: np.ndarray, start_m: float = 0.02, max_rad: float = np.radians(90)):
        self.p0, self.axis = np.asarray(mid_close, float), _unit(np.asarray(axis, float))
        self.start_m, self.max_rad = start_m, max_rad
        self.tau0: np.ndarray | None = None

    def turn(self, mid: np.ndarray) -> float:
        d = np.asarray(mid, float) - self.p0
        d = d - (d @ self.axis) * self.axis  # in the plane across the bar
        if self.tau0 is None:
            if np.linalg.norm(d) < self.start_m:
                return 0.0
            self.tau0 = _unit(d)
        chord = float(np.arctan2(self.axis @ np.cross(self.tau0, d), self.tau0 @ d))
        return float(np.clip(2.0 * chord, -self.max_rad, self.max_rad))


class Retargeter:
    """A stream of actions (7,) in the base frame -> TCP commands (``tcp_from_action``), carrying the last
    command's orientation and gripper for the wrist's continuity.

    ``R_base_tcp_start`` (3, 3): the arm's TCP orientation before the first action. The first command takes,
    of its two equivalent orientations, the one nearer it (as the oracle and the affordance baseline do);
    without it the first command's closing axis kept the hand's thumb -> index sign, and where that was the
    far one the wrist turned up to half a turn towards its joint limit: on the book's `dev` and `test` policy
    runs the arm then stalled 35 cm from its command in 14 of 45 episodes (commanded yaws beyond -96 deg)."""

    def __init__(self, spec: GraspSpec, table_z: float = 0.0, R_base_tcp_start: np.ndarray | None = None):
        if spec.closed_wrist not in ("held", "arc"):
            raise ValueError(f"grasp closed_wrist must be 'held' or 'arc', got {spec.closed_wrist!r}")
        if spec.closed_wrist == "arc" and (spec.closing != "across" or not spec.hold_yaw_closed):
            raise ValueError("grasp closed_wrist='arc' turns a bar held across its axis: it needs closing='across' "
                             "and hold_yaw_closed")
        self.spec, self.table_z = spec, table_z
        self.R_prev: np.ndarray | None = None if R_base_tcp_start is None else np.asarray(R_base_tcp_start, float)
        self.closed_prev = False
        self.sent = False
        self.arc: ArcWrist | None = None  # while closed with ``closed_wrist="arc"``
        self.R_close: np.ndarray | None = None

    @classmethod
    def for_observation(cls, spec: GraspSpec, obs) -> "Retargeter":
        """Seeded with the arm's start orientation in the base frame (``obs.T_world_base``, ``obs.T_world_tcp0``)."""
        return cls(spec, obs.table_z_base, (se3.inv(obs.T_world_base) @ obs.T_world_tcp0)[:3, :3])

    def __call__(self, action_base: np.ndarray) -> tuple[np.ndarray, bool]:
        a = np.asarray(action_base, float)
        if not self.sent:  # the start orientation picks the sign only: a first action already closed holds nothing
            a = a.copy()
            a[6] = -1.0
        closed = bool(action_base[6] > 0)
        if self.spec.closed_wrist == "arc" and closed and self.closed_prev and self.arc is not None:
            # the held orientation is the close's; turned about the bar by the arc swept since, the TCP kept at the
            # pad offset past the fingertips' midpoint along the turned approach
            T, _ = tcp_from_action(a, self.spec, self.R_close, self.table_z, True)
            mid = 0.5 * (a[:3] + a[3:6])
            R = se3.rotation_about(self.arc.axis, self.arc.turn(mid)) @ self.R_close
            T[:3, :3] = R
            T[:3, 3] += self.spec.pad_offset_m * (R[:, 2] - self.R_close[:, 2])
            T[2, 3] = max(T[2, 3], self.table_z + self.spec.min_height_m)
        else:
            T, _ = tcp_from_action(a, self.spec, self.R_prev, self.table_z, self.closed_prev)
            if self.spec.closed_wrist == "arc" and closed:  # the close: the bar's axis is the TCP's x
                self.R_close = T[:3, :3].copy()
                self.arc = ArcWrist(0.5 * (a[:3] + a[3:6]), self.R_close[:, 0])
            elif not closed:
                self.arc = None
        self.R_prev, self.closed_prev, self.sent = T[:3, :3], closed, True
        return T, closed


class ReleaseLatch:
    """One grasp, one release: a gripper stream (+1 closed, -1 open) passes unchanged until it has been closed
    for ``steps`` consecutive actions and then opens; from then on it stays open. ``steps = 0``: never latches."""

    def __init__(self, steps: int):
        self.steps, self.closed_run, self.released = steps, 0, False

    def __call__(self, grip: float) -> float:
        if not self.steps:
            return grip
        if self.released:
            return -1.0
        if grip > 0:
            self.closed_run += 1
        else:
            self.released, self.closed_run = self.closed_run >= self.steps, 0
        return grip


@dataclass(frozen=True)
class ControlParams:
    control_hz: float = 10.0
    ik_iterations: int = 40
    gripper_wait_s: float = 0.6  # a change of the gripper command blocks the arm this long (fingers travel)
    # pacing (``Pacer``): an actor takes its next action once the TCP is within ``advance_tol_m`` of the last
    # command, or after ``max_wait_steps`` control steps; max_wait_steps = 0: one action per control step
    advance_tol_m: float = 0.008
    max_wait_steps: int = 10
    # not in the paper: once the policy's gripper has been closed for this many consecutive actions and then
    # opens, it stays open for the rest of the episode (every task here is one grasp and one release); 10
    # (1 s at 10 Hz) was set before measuring and the option chosen on `dev` (broom 2/15 -> 5/15, book 4/15
    # -> 6/15, docs/benchmarks.md 2026-12-18 (c)); 0: the policy's gripper as predicted (the paper)
    release_latch_steps: int = 10
    # not in the paper: how many actions of each predicted chunk enter the temporal mean
    # (``policies.inference.TemporalAggregator``); 0: the whole chunk, as ACT and the paper
    aggregate_steps: int = 0
    # how many actions a policy takes: 0, the task's ``horizon_steps``; -1, as many as the longest
    # demonstration of its training store. Not in the paper: past its demonstrations' length a policy has
    # seen nothing to imitate (the fruit's: it rises 20 cm after the release, as they do, then comes down
    # again onto the bowl)
    policy_steps: int = 0
    # the wrist while the gripper is shut (``GraspSpec.closed_wrist``: "held" or "arc"); "": the task's grasp spec's
    closed_wrist: str = ""


class Pacer:
    """Retimes a stream of commands to the arm: ``hold()`` is True while the TCP (``observe``) is more than
    ``advance_tol_m`` from the last command and fewer than ``max_wait_steps`` control steps were waited; the
    actor then repeats its last command instead of taking the next action. A person's hand moves faster than
    the arm follows under load: at one action per control step the command ran 8-18 cm ahead of the arm
    while it pulled the oven door, the bar slipped from the gripper and the door stayed part way open. This is
    how a blocking position command executes on a real arm (the next goal once the last is reached)."""

    def __init__(self, advance_tol_m: float = 0.008, max_wait_steps: int = 10):
        self.advance_tol_m, self.max_wait_steps = advance_tol_m, max_wait_steps
        self.reset()

    def reset(self) -> None:
        self.last: tuple[np.ndarray, bool] | None = None
        self.waited = 0
        self.T_world_tcp: np.ndarray | None = None

    def observe(self, T_world_tcp: np.ndarray) -> None:
        """The TCP where the arm is now (the rollout calls this before each ``act``)."""
        self.T_world_tcp = T_world_tcp

    def hold(self) -> bool:
        if self.last is not None and self.T_world_tcp is not None and self.waited < self.max_wait_steps:
            if float(np.linalg.norm(self.T_world_tcp[:3, 3] - self.last[0][:3, 3])) > self.advance_tol_m:
                self.waited += 1
                return True
        self.waited = 0
        return False

    def sent(self, cmd: tuple[np.ndarray, bool]) -> tuple[np.ndarray, bool]:
        self.last = cmd
        return cmd


class PacedPlayback:
    """An open-loop stream of ``count()`` TCP commands (``command(i)`` -> (T_world_tcp, closed)) played through a
    ``Pacer``; ``finished`` once every command was played and the last reached (or waited out). The replay and
    the scripted oracle play this way; subclasses set ``self.pacer`` and call ``start()`` in their ``reset``."""

    pacer: Pacer

    def count(self) -> int:
        raise NotImplementedError

    def command(self, i: int) -> tuple[np.ndarray, bool]:
        raise NotImplementedError

    def start(self) -> None:
        self.i, self.done = 0, False
        self.pacer.reset()

    def observe(self, T_world_tcp: np.ndarray) -> None:
        """The TCP where the arm is now (the rollout calls this before each ``act``)."""
        self.pacer.observe(T_world_tcp)

    def act(self) -> tuple[np.ndarray, bool]:
        if self.pacer.hold():
            return self.pacer.last
        if self.i >= self.count():  # every command played and the last one reached (or waited out)
            self.done = True
            return self.pacer.last
        cmd = self.command(self.i)
        self.i += 1
        return self.pacer.sent(cmd)

    def finished(self) -> bool:
        """Every command played and the last one reached (the rollout then lets the scene settle), as the
        policy's actor ends."""
        return self.done

    def horizon(self) -> int:
        return (self.pacer.max_wait_steps + 1) * self.count() + 10  # every command played, however long each waits


class Controller:
    """Drives a ``RobotScene``: ``step(T_world_tcp, closed)`` runs one control period (IK, then the
    position servos tracking the joint targets, interpolated over the period, with physics). A change of the
    gripper command then blocks for ``gripper_wait_s`` with the arm held (the fingers need that to travel)."""

    def __init__(self, scene, params: ControlParams | None = None):
        from .ik import IKParams, PandaIK

        self.scene, self.p = scene, params or ControlParams()
        self.ik = PandaIK(scene.model, IKParams(iterations=self.p.ik_iterations))
        self.n_sub = max(1, int(round(1.0 / (self.p.control_hz * scene.model.opt.timestep))))
        self.q_cmd = scene.data.qpos[scene.qadr].copy()
        self.ik_error_m = 0.0
        self.closed = False

    def step(self, T_world_tcp: np.ndarray, closed: bool) -> None:
        s = self.scene
        q_new, self.ik_error_m = self.ik.solve(T_world_tcp, self.q_cmd, full_q=s.data.qpos.copy())
        q_old = self.q_cmd
        for k in range(self.n_sub):  # the arm moves first, the gripper keeps its state
            a = (k + 1) / self.n_sub
            s.data.ctrl[s.arm_act] = (1 - a) * q_old + a * q_new
            s.data.ctrl[s.finger_act] = FINGER_CLOSED_CMD if self.closed else FINGER_MAX
            s.step()
        self.q_cmd = q_new
        if closed != self.closed:  # then a blocking gripper action, as on a real arm: the arm held meanwhile
            s.data.ctrl[s.finger_act] = FINGER_CLOSED_CMD if closed else FINGER_MAX
            for _ in range(int(round(self.p.gripper_wait_s / s.model.opt.timestep))):
                s.step()
            self.closed = closed


def rest_fingertips(table_height: float) -> tuple[np.ndarray, np.ndarray]:
    """Thumb and index tips (3,), world, of the mean demonstrator's open hand at the mean start pose of every
    demonstration: the robot starts there, with its policy history filled with this action."""
    shape = HandShape(1.0)
    R = palm_rotation(REST_YAW, REST_PITCH)
    p = np.add(REST_POS, (0.0, 0.0, table_height))
    kp = keypoints_palm(shape, 0.0) @ R.T + (p - R @ pinch_midpoint_palm(shape, 0.0))
    return kp[4].copy(), kp[8].copy()
