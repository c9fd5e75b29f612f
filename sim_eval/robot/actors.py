"""What acts in an evaluation episode: each actor turns the start observation into one
``(T_world_tcp, closed)`` command per control step.

``PolicyActor`` (a trained point policy, its chunks temporally aggregated, the history filled with the start
action), ``VisionActor`` (the image baseline), ``AffordanceActor`` (grasp + release, open loop) and
``OracleActor`` (scripted, sees the true poses); ``sim_eval.robot.replay`` adds the label replays.
"""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np

from geometry import se3
from sim_eval.tasks import get_task

from .control import ControlParams, PacedPlayback, Pacer, ReleaseLatch, Retargeter, tcp_from_action
from .perception import PhonePoints
from .scene import RobotScene


@dataclass
class Observation:
    rgb: np.ndarray  # (H, W, 3) phone frame at the start
    depth: np.ndarray  # (H, W) metres
    T_base_cam: np.ndarray  # (4, 4) the ArUco estimate
    T_world_base: np.ndarray
    points: PhonePoints | None  # the object points in the phone frame
    start_action_cam: np.ndarray  # (7,) the start action (thumb, index, gripper) in the phone frame
    T_world_tcp0: np.ndarray  # (4, 4) the robot's start
    table_z_base: float = 0.0


class _ScriptedActor:
    """An actor that plays a precomputed list of (T_world_tcp, closed) commands, one per control step."""

    cmds: list[tuple[np.ndarray, bool]]

    def act(self) -> tuple[np.ndarray, bool]:
        cmd = self.cmds[min(self.i, len(self.cmds) - 1)]
        self.i += 1
        return cmd

    def horizon(self) -> int:
        return len(self.cmds)


class NoopActor:
    """A control that must fail: the robot stays where it starts, the gripper open."""

    name = "noop"

    def __init__(self, scene: RobotScene, control_hz: float):
        self.horizon_steps = scene.task.horizon_steps

    def reset(self, obs: Observation) -> None:
        self.T = obs.T_world_tcp0

    def act(self) -> tuple[np.ndarray, bool]:
        return self.T, False

    def horizon(self) -> int:
        return self.horizon_steps


class OracleActor(PacedPlayback):
    """The task's scripted plan (``oracle.plan``), one interpolated command per control step, paced to the arm
    as the policy's actions are (``control.Pacer``): the next command once the arm is within ``advance_tol_m``
    of the last, or after ``max_wait_steps``. Unpaced, a compliant arm (``scene.arm=impedance``) fell behind the
    oven's timed pull and let go of the door part way (`dev` 20/30)."""

    name = "oracle"

    def __init__(self, scene: RobotScene, control: ControlParams | None = None):
        from .oracle import interpolate, plan

        c = control or ControlParams()
        self.cmds = interpolate(scene.T_world_tcp(), False, plan(scene, scene.T_world_tcp()), c.control_hz)
        self.pacer = Pacer(c.advance_tol_m, c.max_wait_steps)
        self.start()

    def reset(self, obs: Observation) -> None:
        self.start()

    def count(self) -> int:
        return len(self.cmds)

    def command(self, i: int) -> tuple[np.ndarray, bool]:
        return self.cmds[i]


class PolicyActor:
    """A point policy, closed-loop: object points and actions in the phone frame. Its actions are paced to
    the arm (``control.Pacer``): ``control.policy_steps`` policy steps (0: the task's ``horizon_steps``),
    each taken once the arm has reached the last one (or waited ``max_wait_steps``)."""

    name = "policy"
    uses_points = True  # refused (the arm stays still) where perception failed

    def __init__(self, policy, task: str, control: ControlParams | None = None, longest_demonstration: int | None = None):
        self._init_common(policy, task, control, longest_demonstration)

    def _init_common(self, policy, task: str, control: ControlParams | None, longest_demonstration: int | None = None
                     ) -> None:
        """``policy``: what ``policies.inference.Agent`` runs (its ``act`` and ``cfg``); ``longest_demonstration``:
        the steps of its longest training demonstration (for ``control.policy_steps=-1``)."""
        from policies.inference import Agent

        self.spec = get_task(task).grasp
        c = control or ControlParams()
        if c.closed_wrist:
            self.spec = dataclasses.replace(self.spec, closed_wrist=c.closed_wrist)
        if c.policy_steps == -1:
            if not longest_demonstration:
                raise ValueError("control.policy_steps=-1 needs the length of the policy's longest training demonstration")
            self.steps = int(longest_demonstration)
        elif c.policy_steps < 0:
            raise ValueError(f"control.policy_steps must be -1 (the longest demonstration), 0 (the task's horizon) or > 0, got {c.policy_steps}")
        else:
            self.steps = c.policy_steps or get_task(task).horizon_steps
        self.agent = Agent(policy, steps=c.aggregate_steps)
        self.pacer = Pacer(c.advance_tol_m, c.max_wait_steps)
        self.latch_steps = c.release_latch_steps

    def reset(self, obs: Observation) -> None:
        self.obs = obs
        R_world_cam = (obs.T_world_base @ obs.T_base_cam)[:3, :3]  # the base stands upright: gravity is -z world
        self.agent.reset(obs.points.points_cam, obs.start_action_cam, R_world_cam.T @ np.array([0.0, 0.0, -1.0]))
        self._reset_common()

    def _reset_common(self) -> None:
        self.retarget = Retargeter.for_observation(self.spec, self.obs)
        self.pacer.reset()
        self.taken, self.done = 0, False
        self.latch = ReleaseLatch(self.latch_steps)

    def observe(self, T_world_tcp: np.ndarray) -> None:
        self.pacer.observe(T_world_tcp)

    def act(self) -> tuple[np.ndarray, bool]:
        if self.pacer.hold():
            return self.pacer.last
        if self.taken >= self.steps:  # the last action reached (or waited for): done
            self.done = True
            return self.pacer.last
        a = self.agent.step()
        self.taken += 1
        tips = se3.apply(self.obs.T_base_cam, np.stack([a[:3], a[3:6]])[None])[0]
        T_base_tcp, closed = self.retarget(np.concatenate([tips[0], tips[1], [self.latch(float(a[6]))]]))
        return self.pacer.sent((self.obs.T_world_base @ T_base_tcp, closed))

    def finished(self) -> bool:
        """Every policy step taken and the last one reached (the rollout then lets the scene settle)."""
        return self.done

    def horizon(self) -> int:
        return (self.pacer.max_wait_steps + 1) * (self.steps + 1)  # a bound: each step, however long it waits


class _ImageAct:
    """An ImagePolicy behind the point policy's ``act`` (the Agent feeds it the prepared first frame)."""

    def __init__(self, model):
        self.model, self.cfg = model, model.cfg

    def act(self, image: np.ndarray, history: np.ndarray) -> np.ndarray:
        import torch

        with torch.no_grad():
            return self.model(torch.as_tensor(np.asarray(image, np.float32)[None]), torch.as_tensor(np.asarray(history, np.float32))[None]
                              )[0].numpy().astype(np.float64)


class VisionActor(PolicyActor):
    """The image baseline: the first phone frame in place of the object points; the rest as the policy."""

    name = "vision"
    uses_points = False  # the image alone

    def __init__(self, model, task: str, control: ControlParams | None = None, longest_demonstration: int | None = None):
        self._init_common(_ImageAct(model), task, control, longest_demonstration)
        self.image_size = model.image

    def reset(self, obs: Observation) -> None:
        from policies.vision import prepare_image

        self.obs = obs
        self.agent.reset(prepare_image(obs.rgb, self.image_size), obs.start_action_cam)
        self._reset_common()


class AffordanceActor(_ScriptedActor):
    """The affordance baseline: the predicted grasp and release (thumb + index tips, phone frame), executed
    open loop: above the grasp, down, close, a straight path to the release, open."""

    name = "affordance"
    uses_points = True

    def __init__(self, model, task: str, control_hz: float):
        self.model, self.spec, self.hz = model, get_task(task).grasp, control_hz

    def reset(self, obs: Observation) -> None:
        import torch

        from .oracle import Waypoint, interpolate

        with torch.no_grad():
            gr = self.model(torch.as_tensor(obs.points.points_cam[None], dtype=torch.float32))[0].numpy()
        T_base_tcp0 = se3.inv(obs.T_world_base) @ obs.T_world_tcp0
        poses = []
        R_prev = T_base_tcp0[:3, :3]
        for tips in gr:
            tb = se3.apply(obs.T_base_cam, tips.reshape(2, 3)[None].astype(float))[0]
            T, _ = tcp_from_action(np.r_[tb[0], tb[1], 1.0], self.spec, R_prev, obs.table_z_base)
            R_prev = T[:3, :3]
            poses.append(obs.T_world_base @ T)
        grasp, release = poses
        pre = grasp.copy()
        pre[:3, 3] -= 0.08 * grasp[:3, 2]  # back along the approach
        wps = [Waypoint(pre, False, 1.5), Waypoint(grasp, False, 1.0), Waypoint(grasp, True, 0.6),
               Waypoint(release, True, 2.5), Waypoint(release, False, 0.5)]
        self.cmds = interpolate(obs.T_world_tcp0, False, wps, self.hz)
        self.i = 0
