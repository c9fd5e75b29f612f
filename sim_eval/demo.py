"""The scripted human: a pinch-point trajectory through the task's keyframes (min-jerk segments), the
hand keypoints it implies, the objects it carries, and an Aria wearer's head camera."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation

from geometry.se3 import look_at, make_T

from .hand import HandShape, keypoints_palm, pinch_midpoint_palm
from .tasks import Keyframe, Layout, Task, door_T, handle_world

REST_POS = (-0.22, -0.28, 0.28)  # world, z above the table top: the mean start of every demonstration
REST_YAW, REST_PITCH = 0.25, 0.3
R_BASE = np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])  # palm axes in world: fingers +x, palm down


def min_jerk(s: np.ndarray) -> np.ndarray:
    s = np.clip(s, 0.0, 1.0)
    return s ** 3 * (10 - 15 * s + 6 * s * s)


def palm_rotation(yaw: float, pitch: float) -> np.ndarray:
    return Rotation.from_euler("z", yaw).as_matrix() @ R_BASE @ Rotation.from_euler("x", pitch).as_matrix()


@dataclass
class HandState:
    T_world_palm: np.ndarray  # (4, 4)
    kp_world: np.ndarray  # (21, 3) OpenPose order
    closure: float
    poses: dict[str, np.ndarray]  # object name -> T_world_object
    door: float


class Demonstrator:
    """Evaluates the demonstration at any time t (seconds from its start)."""

    def __init__(self, task: Task, layout: Layout, rng: np.random.Generator, start_delay: float):
        self.task, self.layout = task, layout
        self.shape = HandShape(float(rng.uniform(0.88, 1.12)))
        kfs = task.keyframes(task, layout, rng)
        h = layout.table_height
        # the hand starts raised above the near middle of the workspace, open: where the robot starts
        rest = Keyframe(0.0, tuple(np.add(REST_POS, (rng.normal(0, 0.03), rng.normal(0, 0.04), h + rng.normal(0, 0.02)))),
                        REST_YAW + rng.normal(0, 0.15), REST_PITCH, 0.0)
        self.keyframes = [Keyframe(start_delay, rest.pos, rest.yaw, rest.pitch, 0.0)] + kfs
        self.times = np.concatenate([[0.0], np.cumsum([k.duration for k in self.keyframes])])
        self.rest = rest
        self.duration = float(self.times[-1] + rng.uniform(0.3, 0.6))
        first = next(i for i, k in enumerate(self.keyframes) if k.closure >= 0.99)
        self.t_grasp = float(self.times[first + 1])  # the pinch closes at the end of that segment
        self._attach_cache: dict[str, tuple[float, np.ndarray]] = {}

    def _seg(self, t: float) -> tuple[int, float]:
        i = int(np.clip(np.searchsorted(self.times, t, side="right") - 1, 0, len(self.keyframes)))
        if i >= len(self.keyframes) - 1 and t >= self.times[-1]:
            return len(self.keyframes) - 1, 1.0
        i = min(i, len(self.keyframes) - 1)
        k = self.keyframes[i]
        s = (t - self.times[i]) / k.duration if k.duration > 0 else 1.0
        return i, float(min_jerk(np.array(s)))

    def _door(self, t: float) -> float:
        angle = 0.0
        for i, k in enumerate(self.keyframes):
            if k.door is None:
                continue
            prev = angle
            if t >= self.times[i + 1]:
                angle = k.door
            elif t > self.times[i]:
                s = float(min_jerk(np.array((t - self.times[i]) / k.duration)))
                return prev + s * (k.door - prev)
            else:
                return prev
        return angle

    def _pos(self, k: Keyframe, t: float) -> np.ndarray:
        return handle_world(self.layout, self._door(t)) if k.pos is None else np.asarray(k.pos, float)

    def pinch_pose(self, t: float) -> tuple[np.ndarray, float]:
        """T_world_pinch (pinch point, palm orientation) and closure at time t."""
        i, s = self._seg(t)
        k = self.keyframes[i]
        prev = self.keyframes[i - 1] if i > 0 else self.rest
        if k.pos is None:
            p = self._pos(k, t)
        else:
            p0 = self._pos(prev, self.times[i]) if i > 0 else np.asarray(self.rest.pos)
            p = p0 + s * (np.asarray(k.pos) - p0)
        yaw = prev.yaw + s * (k.yaw - prev.yaw)
        pitch = prev.pitch + s * (k.pitch - prev.pitch)
        closure = prev.closure + s * (k.closure - prev.closure)
        return make_T(palm_rotation(yaw, pitch), p), float(closure)

    def state(self, t: float) -> HandState:
        T_pinch, closure = self.pinch_pose(t)
        R = T_pinch[:3, :3]
        # a person centres the grip on the object: the tips' midpoint at the current aperture follows the
        # pinch trajectory, so closing the hand on the object does not shift the pinch sideways
        T_palm = make_T(R, T_pinch[:3, 3] - R @ pinch_midpoint_palm(self.shape, closure))
        kp = keypoints_palm(self.shape, closure) @ R.T + T_palm[:3, 3]
        door = self._door(t)
        poses = dict(self.layout.poses)
        for obj in {k.attach for k in self.keyframes if k.attach and k.attach != "oven_door"}:
            segs = [i for i, k in enumerate(self.keyframes) if k.attach == obj]
            t0, t1 = self.times[segs[0]], self.times[segs[-1] + 1]
            if obj not in self._attach_cache:
                Tp0, _ = self.pinch_pose(t0)
                self._attach_cache[obj] = (t0, np.linalg.inv(Tp0) @ self.layout.poses[obj])
            _, T_pinch_obj = self._attach_cache[obj]
            if t >= t0:
                Tp, _ = self.pinch_pose(min(t, t1))
                poses[obj] = Tp @ T_pinch_obj
        return HandState(T_palm, kp, closure, poses, door)

    def final_state(self) -> HandState:
        return self.state(self.duration)


class Head:
    """The wearer's head: RGB camera pose T_world_cam(t), OpenCV axes."""

    def __init__(self, layout: Layout, demo: Demonstrator, rng: np.random.Generator):
        h = layout.table_height
        self.standing = bool(rng.random() < 0.7)
        above = rng.uniform(0.42, 0.58) if self.standing else rng.uniform(0.30, 0.38)
        self.eye0 = np.array([-0.55 + rng.normal(0, 0.04), rng.normal(-0.05, 0.06), h + above])
        self.centre = np.mean([T[:3, 3] for T in layout.poses.values()], 0)
        moving = rng.random() < 0.8
        mag = rng.uniform(0.08, 0.30) if moving else rng.uniform(0.01, 0.04)
        d = np.array([rng.normal(0, 0.5), rng.normal(0, 1.0), rng.normal(0, 0.25)])
        self.move = mag * d / np.linalg.norm(d)
        self.t_move = demo.t_grasp
        self.demo = demo
        self.sway_f = rng.uniform(0.15, 0.6, (2, 3))
        self.sway_ph = rng.uniform(0, 2 * np.pi, (2, 3))
        self.sway_a = np.array([0.006, 0.004])
        self.look_gain = rng.uniform(0.25, 0.45)
        self.roll = rng.normal(0, 0.05)

    def T_world_cam(self, t: float) -> np.ndarray:
        s = float(min_jerk(np.array(t / self.t_move)))
        sway = sum(self.sway_a[i] * np.sin(2 * np.pi * self.sway_f[i] * t + self.sway_ph[i]) for i in range(2))
        eye = self.eye0 + s * self.move + sway
        hand = self.demo.pinch_pose(t)[0][:3, 3]
        target = self.centre + self.look_gain * (hand - self.centre) + 0.5 * sway
        T = look_at(eye, target)
        roll = Rotation.from_euler("z", self.roll + 0.02 * np.sin(0.7 * t)).as_matrix()
        T[:3, :3] = T[:3, :3] @ roll
        return T
