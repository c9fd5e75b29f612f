"""The scripted human: a pinch-point trajectory through the task's keyframes (min-jerk segments), the
hand keypoints it implies, the objects it carries, and an Aria wearer's head camera."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from geometry.se3 import look_at, make_T

from sim_eval.tasks.base import Keyframe, Layout, Task
from sim_eval.world.hand import REST_PITCH, REST_POS, REST_YAW, HandShape, keypoints_palm, palm_rotation, pinch_midpoint_palm


def min_jerk(s: np.ndarray) -> np.ndarray:
    s = np.clip(s, 0.0, 1.0)
    return s ** 3 * (10 - 15 * s + 6 * s * s)


@dataclass
class HandState:
    T_world_palm: np.ndarray  # (4, 4)
    kp_world: np.ndarray  # (21, 3) OpenPose order
    closure: float
    poses: dict[str, np.ndarray]  # object name -> T_world_object
    joints: dict[str, float]  # ``object/part`` -> angle (rad)


class Demonstrator:
    """Evaluates the demonstration at any time t (seconds from its start)."""

    def __init__(self, task: Task, layout: Layout, rng: np.random.Generator, start_delay: float):
        self.task, self.layout = task, layout
        self.shape = HandShape(float(rng.uniform(0.88, 1.12)))
        kfs = task.keyframes(layout, rng)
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
        # the pushed objects' state on the rule's grid (``_pushed``): step k, poses, the carried poses at k * PUSH_DT
        self._push_k, self._push_state, self._push_tool = 0, {n: layout.poses[n] for n in task.pushed_objects}, None

    def _seg(self, t: float) -> tuple[int, float]:
        i = int(np.clip(np.searchsorted(self.times, t, side="right") - 1, 0, len(self.keyframes)))
        if i >= len(self.keyframes) - 1 and t >= self.times[-1]:
            return len(self.keyframes) - 1, 1.0
        i = min(i, len(self.keyframes) - 1)
        k = self.keyframes[i]
        s = (t - self.times[i]) / k.duration if k.duration > 0 else 1.0
        return i, float(min_jerk(np.array(s)))

    def _joint(self, name: str, t: float) -> float:
        """The angle of the part ``name`` at t: min-jerk between the keyframes that set it."""
        angle = 0.0
        for i, k in enumerate(self.keyframes):
            target = dict(k.joints).get(name)
            if target is None:
                continue
            prev = angle
            if t >= self.times[i + 1]:
                angle = target
            elif t > self.times[i]:
                s = float(min_jerk(np.array((t - self.times[i]) / k.duration)))
                return prev + s * (target - prev)
            else:
                return prev
        return angle

    def joints(self, t: float) -> dict[str, float]:
        return {j: self._joint(j, t) for j in self.task.joint_names()}

    def _pos(self, k: Keyframe, t: float) -> np.ndarray:
        """The keyframe's pinch point: a world point, or a part's site as the part turns."""
        return self.task.site_world(self.layout, k.pos, self.joints(t)) if isinstance(k.pos, str) else np.asarray(k.pos, float)

    def pinch_pose(self, t: float) -> tuple[np.ndarray, float]:
        """T_world_pinch (pinch point, palm orientation) and closure at time t."""
        i, s = self._seg(t)
        k = self.keyframes[i]
        prev = self.keyframes[i - 1] if i > 0 else self.rest
        yaw = prev.yaw + s * (k.yaw - prev.yaw)
        pitch = prev.pitch + s * (k.pitch - prev.pitch)
        closure = prev.closure + s * (k.closure - prev.closure)
        return make_T(palm_rotation(yaw, pitch), self._point(i, s, t)), float(closure)

    def pinch_point(self, t: float) -> np.ndarray:
        """The pinch point (3,), world, at time t: ``pinch_pose``'s translation, without the orientation."""
        i, s = self._seg(t)
        return self._point(i, s, t)

    def _point(self, i: int, s: float, t: float) -> np.ndarray:
        k = self.keyframes[i]
        if isinstance(k.pos, str):
            return self._pos(k, t)
        p0 = self._pos(self.keyframes[i - 1], self.times[i]) if i > 0 else np.asarray(self.rest.pos)
        return p0 + s * (np.asarray(k.pos) - p0)

    def state(self, t: float) -> HandState:
        T_pinch, closure = self.pinch_pose(t)
        R = T_pinch[:3, :3]
        # a person centres the grip on the object: the tips' midpoint at the current aperture follows the
        # pinch trajectory, so closing the hand on the object does not shift the pinch sideways
        T_palm = make_T(R, T_pinch[:3, 3] - R @ pinch_midpoint_palm(self.shape, closure))
        kp = keypoints_palm(self.shape, closure) @ R.T + T_palm[:3, 3]
        joints = self.joints(t)
        poses = self._carried(t)
        if self.task.pushed_objects:
            poses.update(self._pushed(t))
        return HandState(T_palm, kp, closure, poses, joints)

    def _carried(self, t: float) -> dict[str, np.ndarray]:
        """name -> T_world_object at t, the carried objects following the pinch (the others where they stand)."""
        poses = dict(self.layout.poses)
        for obj in {k.attach for k in self.keyframes if k.attach}:
            segs = [i for i, k in enumerate(self.keyframes) if k.attach == obj]
            t0, t1 = self.times[segs[0]], self.times[segs[-1] + 1]
            if obj not in self._attach_cache:
                Tp0, _ = self.pinch_pose(t0)
                self._attach_cache[obj] = (t0, np.linalg.inv(Tp0) @ self.layout.poses[obj])
            _, T_pinch_obj = self._attach_cache[obj]
            if t >= t0:
                Tp, _ = self.pinch_pose(min(t, t1))
                poses[obj] = Tp @ T_pinch_obj
        return poses

    PUSH_DT = 1.0 / 60.0  # the tool rule's step (s): a tool moving 0.5 m/s goes 8 mm a step

    def _pushed(self, t: float) -> dict[str, np.ndarray]:
        """The pushed objects' poses at t: ``Task.push`` stepped on the fixed grid k * PUSH_DT from the start,
        then one part step to t (not kept), so the poses at t do not depend on which times were asked before."""
        dt = self.PUSH_DT
        k = int(np.floor(t / dt + 1e-9))
        if k < self._push_k:
            self._push_k, self._push_state, self._push_tool = 0, {n: self.layout.poses[n] for n in self._push_state}, None
        if self._push_tool is None:
            self._push_tool = self._carried(self._push_k * dt)
        while self._push_k < k:
            tool = self._carried((self._push_k + 1) * dt)
            self._push_state = self.task.push(self.layout, self._push_tool, tool, self._push_state)
            self._push_k, self._push_tool = self._push_k + 1, tool
        if t > k * dt:
            return dict(self.task.push(self.layout, self._push_tool, self._carried(t), self._push_state))
        return dict(self._push_state)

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
        """T_world_cam (4, 4) at t seconds from the demonstration's start."""
        return self.T_world_cams(np.array([t], float))[0]

    def T_world_cams(self, t: np.ndarray) -> np.ndarray:
        """T_world_cam (N, 4, 4) at the times ``t`` (N,), seconds from the demonstration's start."""
        t = np.asarray(t, float)
        s = min_jerk(t / self.t_move)[:, None]
        sway = sum(self.sway_a[i] * np.sin(2 * np.pi * self.sway_f[i] * t[:, None] + self.sway_ph[i]) for i in range(2))
        eye = self.eye0 + s * self.move + sway
        hand = np.stack([self.demo.pinch_point(float(x)) for x in t])
        target = self.centre + self.look_gain * (hand - self.centre) + 0.5 * sway
        T = look_at(eye, target)
        roll = self.roll + 0.02 * np.sin(0.7 * t)
        c, sn = np.cos(roll), np.sin(roll)
        R_roll = np.zeros((len(t), 3, 3))
        R_roll[:, 0, 0], R_roll[:, 0, 1], R_roll[:, 1, 0], R_roll[:, 1, 1], R_roll[:, 2, 2] = c, -sn, sn, c, 1.0
        T[:, :3, :3] = T[:, :3, :3] @ R_roll
        return T


def scripted_tips(task_name: str, layout: Layout, rng: np.random.Generator, fps: float = 15.0):
    """A freshly scripted demonstration on ``layout``: (the Demonstrator, its true thumb and index tips (world)
    and gripper label sampled at ``fps``: (T, 7)). No sensor, no processing: what a perfect label would be."""
    import copy

    from geometry.hands import INDEX_TIP, THUMB_TIP
    from sim_eval.tasks import get_task
    from stages.actions import ActionParams, gripper_from_distance

    demo = Demonstrator(get_task(task_name), copy.deepcopy(layout), rng, start_delay=float(rng.uniform(0.4, 0.8)))
    t = np.arange(0.0, demo.duration, 1.0 / fps)
    kp = np.stack([demo.state(x).kp_world for x in t])
    thumb, index = kp[:, THUMB_TIP], kp[:, INDEX_TIP]
    grip = gripper_from_distance(np.linalg.norm(thumb - index, axis=1), np.ones(len(t), bool), fps, ActionParams())
    return demo, np.concatenate([thumb, index, grip[:, None]], 1)
