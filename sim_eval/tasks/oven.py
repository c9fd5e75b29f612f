"""oven: open a toaster oven's bottom-hinged door by pulling its handle (the paper's section 4.1; real
robot 13/15)."""
from __future__ import annotations

import cv2
import numpy as np

from geometry import se3
from sim_eval.world.textures import blobs

from .base import (PREGRASP_CLOSURE, Geom, GraspSpec, JointPart, Keyframe, Layout, ObjectSpec, Task, Waypoint,
                   WorldState, aligned_yaw, approach_yaw, box_top_outline, pose2d, yaw_of)

_OV = dict(dx=0.16, dy=0.20, dz=0.13)  # half sizes of the body
_TOP_INSET = 0.025
_HINGE = (-_OV["dx"], 0.0, 0.04)  # the door's hinge line: the body's front-bottom edge
DOOR = JointPart(
    "door",
    # door frame: origin on the hinge line (front-bottom edge), +z up the closed door, +x out of it
    (Geom("box", (0.008, 0.14, 0.10), (-0.008, -0.04, 0.10), texture="oven_door"),
     Geom("capsule", (0.008, 0.10), (-0.035, -0.04, 0.175), rgba=(0.85, 0.85, 0.88, 1), euler=(1.5708, 0, 0)),
     Geom("box", (0.012, 0.006, 0.006), (-0.022, 0.05, 0.175), rgba=(0.6, 0.6, 0.6, 1)),
     Geom("box", (0.012, 0.006, 0.006), (-0.022, -0.13, 0.175), rgba=(0.6, 0.6, 0.6, 1))),
    _HINGE,
    # opening tips its top towards -x (the person): a rotation about the object's -y, up to 85 deg
    axis=(0.0, -1.0, 0.0), range=(0.0, 1.48),
    # keypoints lie on visible surfaces (a tracked pixel is a surface point): the handle's front, not its axis.
    # The door's two points sit 2.5 cm in from its sides and 8 cm up, as the top's sit inside its corners: at the
    # door's top corners half of a patch was the body or the wall behind, moving with parallax (measured: door_tl
    # +16.6 mm along the ray), and just under the handle its ends, 2.7 cm proud, cover them from above
    keypoints={"handle_l": (-0.043, -0.14, 0.175), "handle_r": (-0.043, 0.06, 0.175),
               "door_tl": (-0.016, -0.155, 0.08), "door_tr": (-0.016, 0.075, 0.08), "handle_c": (-0.043, -0.04, 0.175)},
    sites={"handle": (-0.035, -0.04, 0.175)},  # the bar's axis, where a hand or a gripper holds it
    # a spring-balanced toaster-oven door stays where it is left: a spring about the hinge (0.3 N m / rad, the
    # least-squares balance of the door's gravity torque, 0.38 kg x 9.81 x 0.10 m x sin(angle), over its range)
    # and friction (0.3 N m, over the rest of that torque at every angle) with a stiff friction constraint
    # (MuJoCo's default 20 ms lets a held load creep); damped. Measured: left at 0-80 deg, it moves < 0.7 deg in
    # 5 s (tested: released at 15, 30 and 45 deg it stays within 3 deg)
    density=400.0, damping=0.3, frictionloss=0.3, armature=0.002, stiffness=0.3, springref=0.0,
    solreffriction=(0.005, 1.0),
)
OVEN = ObjectSpec(
    "oven", "a toaster oven",
    (Geom("box", (_OV["dx"], _OV["dy"], _OV["dz"]), (0, 0, _OV["dz"] + 0.02), texture="oven"),
     Geom("cylinder", (0.012, 0.01), (-_OV["dx"] - 0.006, _OV["dy"] - 0.04, 0.2), rgba=(0.1, 0.1, 0.1, 1),
          euler=(0, 1.5708, 0)),
     Geom("box", (0.02, 0.02, 0.01), (0.12, 0.15, 0.01), rgba=(0.2, 0.2, 0.2, 1)),
     Geom("box", (0.02, 0.02, 0.01), (0.12, -0.15, 0.01), rgba=(0.2, 0.2, 0.2, 1)),
     Geom("box", (0.02, 0.02, 0.01), (-0.12, 0.15, 0.01), rgba=(0.2, 0.2, 0.2, 1)),
     Geom("box", (0.02, 0.02, 0.01), (-0.12, -0.15, 0.01), rgba=(0.2, 0.2, 0.2, 1))),
    # the top's points sit 2.5 cm inside its corners: a corner's patch is half wall behind it, which moves with
    # parallax, and the tracker lost the back corner in most demonstrations
    {"top_fl": (-_OV["dx"] + _TOP_INSET, -_OV["dy"] + _TOP_INSET, 0.28),
     "top_fr": (-_OV["dx"] + _TOP_INSET, _OV["dy"] - _TOP_INSET, 0.28),
     "top_bl": (_OV["dx"] - _TOP_INSET, -_OV["dy"] + _TOP_INSET, 0.28),
     "knob": (-_OV["dx"] - 0.012, _OV["dy"] - 0.04, 0.2)},
    movable=False, parts=(DOOR,), radius=0.2,
    # no distractor on the body or in the door's sweep in front of it
    keep_clear=((0.0, 0.0, 0.2), (_HINGE[0] - 0.12, 0.0, 0.17)),
)
HANDLE = "oven/door/handle"


def _paint_oven(rng, n, size):
    base = np.array([150, 150, 155]) * (0.8 + 0.3 * n)
    img = base.clip(0, 255).astype(np.uint8)
    for k in range(6):
        y = int((k + 0.5) * size / 6)
        cv2.line(img, (0, y), (size, y), (90, 90, 95), 2)
    blobs(rng, img, 60, 2, 5, [(60, 60, 65), (210, 210, 215), (180, 40, 40)])
    return img


def _paint_door(rng, n, size):
    img = (np.array([40, 40, 45]) * (0.6 + 0.8 * n)).clip(0, 255).astype(np.uint8)
    cv2.rectangle(img, (0, 0), (size - 1, size - 1), (190, 190, 195), size // 10)
    blobs(rng, img, 50, 2, 5, [(230, 120, 40), (200, 200, 205), (90, 90, 95)])
    return img


class Oven(Task):
    name = "oven"
    description = "open the door of a toaster oven by pulling its handle down"
    objects = (OVEN,)
    looks = {"oven": _paint_oven, "oven_door": _paint_door}
    # the fingers point into the door, pitched 40 deg down; the gripper closes around the bar (on its axis)
    # 2 cm past the bar's axis, so the bar sits deep between the pads: pulled at first out of the gripper's
    # mouth (towards the robot), a bar held 1 cm deep slipped out with the door 50-55 deg open (measured, oracle)
    grasp = GraspSpec("forward", "across", pitch_deg=40.0, pad_offset_m=0.020, min_height_m=0.06)
    base_xy = (-0.72, 0.0)  # further back: the handle is grasped from the front and pulled towards the robot
    horizon_steps = 70
    label_groups = {"oven_top": ["oven/top_fl", "oven/top_fr", "oven/top_bl"],
                    "oven_front": ["oven/knob", "oven/handle_l", "oven/handle_r", "oven/door_tl", "oven/door_tr",
                                   "oven/handle_c"]}
    # the top's points sit inside its corners, and their hull would leave the matcher a third of the top
    part_outlines = {"oven_top": ("oven", box_top_outline)}
    paper = {"vision": 0, "affordance": 12, "no_augmentation": 0, "mono_depth": 0, "egozero": 13, "privileged": None}

    def sample_layout(self, rng, table_height):
        x, y = rng.uniform(0.02, 0.12), rng.uniform(-0.12, 0.12)
        return Layout(table_height, {"oven": pose2d(x, y, rng.uniform(-0.35, 0.35), table_height)})

    def keyframes(self, layout, rng):
        h0 = self.site_world(layout, HANDLE, {})
        # the fingers point into the door (the oven's +x), the pinch closes around the bar
        yaw = aligned_yaw(yaw_of(layout.poses["oven"]), approach_yaw(h0[:2], rng)) + rng.normal(0, 0.05)
        sp = rng.uniform(0.8, 1.3)
        pitch = rng.uniform(0.2, 0.5)
        final = rng.uniform(1.35, 1.48)  # a person opens the door all the way (77-85 deg; it stops at 85)
        door = (("oven/door", final),)
        return [
            Keyframe(rng.uniform(1.0, 1.6) * sp, tuple(h0 + [-0.10, rng.normal(0, 0.03), 0.04]), yaw, pitch,
                     PREGRASP_CLOSURE),
            Keyframe(rng.uniform(0.5, 0.8) * sp, tuple(h0), yaw, pitch, PREGRASP_CLOSURE),
            Keyframe(rng.uniform(0.3, 0.45), tuple(h0), yaw, pitch, 1.0),
            Keyframe(rng.uniform(1.2, 1.8) * sp, HANDLE, yaw, pitch + 0.6, 1.0, joints=door),
            Keyframe(rng.uniform(0.3, 0.45), HANDLE, yaw, pitch + 0.6, 0.1, joints=door),
            Keyframe(rng.uniform(0.8, 1.1) * sp,
                     tuple(self.site_world(layout, HANDLE, {"oven/door": final}) + [-0.15, -0.1, 0.2]), yaw, pitch, 0.0),
        ]

    def success(self, layout, state: WorldState):
        angle = state.joints["oven/door"]
        ok = angle > np.radians(60)
        return ok, f"door at {np.degrees(angle):.0f} deg" + (" (open)" if ok else " (< 60 deg)")

    def oracle_plan(self, layout, T_world_tcp0):
        To = layout.poses["oven"]
        hd = To[:3, 0]  # into the door: the oven's +x (its front faces -x), pitched down as the policy's grasp
        hd = np.array([hd[0], hd[1], 0.0]) / np.hypot(hd[0], hd[1])
        pitch = np.radians(self.grasp.pitch_deg)
        up = np.array([0.0, 0.0, 1.0])
        a = np.cos(pitch) * hd - np.sin(pitch) * up
        y = np.sin(pitch) * hd + np.cos(pitch) * up
        R = np.stack([np.cross(y, a), y, a], -1)

        def handle(angle: float) -> np.ndarray:
            return self.site_world(layout, HANDLE, {"oven/door": angle})

        h0, d = handle(0.0), self.grasp.pad_offset_m
        wps = [Waypoint(se3.make_T(R, h0 - 0.10 * a), False, 1.5), Waypoint(se3.make_T(R, h0 + d * a), False, 1.0),
               Waypoint(se3.make_T(R, h0 + d * a), True, 0.6)]
        for ang in np.radians([10, 20, 30, 40, 50, 60, 70, 84]):  # the door stays where it is left: pull it open
            wps.append(Waypoint(se3.make_T(R, handle(ang) + d * a), True, 0.5))
        p = handle(np.radians(84)) + d * a
        wps += [Waypoint(se3.make_T(R, p), False, 0.5), Waypoint(se3.make_T(R, p - 0.08 * a + [0, 0, 0.05]), False, 0.8)]
        return wps

    def failure_phase(self, ever_closed, rise_m, joint_max):
        if not ever_closed:
            return "never closed the gripper"
        door = joint_max.get("oven/door", 0.0)
        return "door never opened 15 deg" if door < np.radians(15) else "door opened part way, < 60 deg at the end"


TASK = Oven()
