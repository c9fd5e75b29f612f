"""A mesh-free Franka Panda in MJCF, written from its published kinematics (facts.md section 5).

Modified DH (Craig) parameters a / d / alpha per joint; each link frame is RotX(alpha) TransX(a) RotZ(q)
TransZ(d) from the previous one, so in MJCF body i sits at (a, -sin(alpha) d, cos(alpha) d) rotated by
RotX(alpha), with its hinge about its local z. The hand is at the flange (d = 0.107 past joint 7), turned
-45 deg about z; two sliding fingers (0 - 0.04 m each) with friction pads; the TCP site between the pads,
0.1034 m past the flange (the pads' tips). Robot geoms have contype 2 / conaffinity 1: they touch the world and
the objects, never each other (the capsule links would otherwise collide at the elbow and wrist). Position actuators with the gains that work in MuJoCo.

    xml = panda_xml()        # the robot alone, base at the world origin
    body = panda_body(...)   # the <body> element text, to place in a scene
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

# a, d, alpha (metres, radians) of joints 1..7 (modified DH)
DH = [(0.0, 0.333, 0.0), (0.0, 0.0, -np.pi / 2), (0.0, 0.316, np.pi / 2), (0.0825, 0.0, np.pi / 2),
      (-0.0825, 0.384, -np.pi / 2), (0.0, 0.0, np.pi / 2), (0.088, 0.0, np.pi / 2)]
FLANGE_D = 0.107
TCP_OFFSET = 0.1034  # fingertip pads past the flange
JOINT_LIMITS = [(-2.8973, 2.8973), (-1.7628, 1.7628), (-2.8973, 2.8973), (-3.0718, -0.0698),
                (-2.8973, 2.8973), (-0.0175, 3.7525), (-2.8973, 2.8973)]
VELOCITY_LIMITS = [2.175, 2.175, 2.175, 2.175, 2.61, 2.61, 2.61]
TORQUE_LIMITS = [87.0, 87.0, 87.0, 87.0, 12.0, 12.0, 12.0]
KP = [4500, 4500, 3500, 3500, 2000, 2000, 2000]  # arm "stiff" (the default): position servos, kv = kp / 10
# arm "impedance": a joint impedance controller tracking the IK's joint targets with the gains of libfranka's and
# franka_ros2's `joint_impedance_with_ik_example_controller` (N m / rad, N m s / rad), over the robot's own gravity
# compensation of its links (the Franka's controller removes their weight; a held load is not compensated)
KP_IMPEDANCE = [600.0, 600.0, 600.0, 600.0, 250.0, 150.0, 50.0]
KV_IMPEDANCE = [30.0, 30.0, 30.0, 30.0, 10.0, 10.0, 5.0]
HOME = [0.0, 0.0, 0.0, -1.5708, 0.0, 1.5708, -0.7853]
FINGER_MAX = 0.04
# Closed, both finger models are commanded 3 cm past the closed limit, so they squeeze rather than hold a position.
# fingers "servo" (the default): position servos (kp 300 N/m, 40 N) pressing kp * (opening / 2 + 0.03) N, computed
# 11-17 N per finger on the objects here (oven bar 1.6 cm, fruit and slice 5-5.6 cm across); a pull of more than
# that opens them (on the oven, the arm's own pull pries the bar out of the pads with the door ~20 deg open, and
# one finger drags it on: measured, docs/benchmarks.md 2026-12-21 (h)).
# fingers "grasp": the Franka Hand's `grasp` action, closing at ``grasp_speed_m_s`` and then pressing with
# ``grasp_force_n`` whatever the object's width (a servo saturated at that force; the drive's damping force / speed
# sets the speed, its armature, the spindle's reflected inertia, keeps the pads from sinking into what they hold);
# a finger yields only to more than that force. 70 N is the Hand's continuous force and the setting labs report
# using for every object (e.g. NVlabs/6dof-graspnet issue 12).
# coupled fingers: the Franka Hand drives both fingers from one motor, so they move together, mirrored (the URDF's
# mimic joint; MuJoCo Menagerie's panda an equality constraint between them). Uncoupled (the default), each finger is
# its own servo: a held bar pushed along the closing axis moves one finger out as the other follows it in, with the
# grip unchanged (measured on the oven: the bar 2 cm off centre before the door has opened 1 deg)
FINGER_CLOSED_CMD = -0.03
ARMS = ("stiff", "impedance")
FINGERS = ("servo", "grasp")


@dataclass(frozen=True)
class RobotParams:
    """The simulated robot's controllers (set as ``scene.arm``, ``scene.fingers``, ...)."""

    arm: str = "stiff"
    fingers: str = "servo"
    grasp_force_n: float = 70.0  # fingers "grasp": each finger's force (N)
    grasp_speed_m_s: float = 0.1  # and closing speed (m/s): 0.3 s from open onto a 1.6 cm bar
    coupled_fingers: bool = False  # the two fingers mirrored by an equality constraint, as the Hand's are

    def __post_init__(self):
        if self.arm not in ARMS:
            raise ValueError(f"robot arm must be one of {ARMS}, got {self.arm!r}")
        if self.fingers not in FINGERS:
            raise ValueError(f"robot fingers must be one of {FINGERS}, got {self.fingers!r}")
        if self.grasp_force_n <= 0 or self.grasp_speed_m_s <= 0:
            raise ValueError(f"the grasp needs a positive force and speed, got {self.grasp_force_n} N, "
                             f"{self.grasp_speed_m_s} m/s")


JOINTS = [f"joint{i}" for i in range(1, 8)]


def _quat_x(alpha: float) -> str:
    return f"{np.cos(alpha / 2):.9f} {np.sin(alpha / 2):.9f} 0 0"


def panda_body(name: str = "panda", pos=(0.0, 0.0, 0.0), yaw: float = 0.0, robot: RobotParams = RobotParams()) -> str:
    """The robot's kinematic tree as MJCF text (bodies, joints, geoms, sites)."""
    grav = ' gravcomp="1"' if robot.arm == "impedance" else ""
    if robot.fingers == "servo":
        finger_joint = 'damping="10"'
    else:
        finger_joint = f'damping="{robot.grasp_force_n / robot.grasp_speed_m_s:g}" armature="0.5"'
    radii = [0.06, 0.06, 0.06, 0.055, 0.055, 0.05, 0.045]
    out = [f'<body name="{name}_base" pos="{pos[0]} {pos[1]} {pos[2]}" euler="0 0 {yaw}">',
           '<geom contype="2" conaffinity="1" type="cylinder" size="0.07 0.05" pos="0 0 0.05" rgba="0.9 0.9 0.92 1" mass="4"/>']
    close = 1
    for i, (a, d, alpha) in enumerate(DH, start=1):
        bpos = (a, -np.sin(alpha) * d, np.cos(alpha) * d)
        lo, hi = JOINT_LIMITS[i - 1]
        r = radii[i - 1]
        out.append(f'<body name="link{i}" pos="{bpos[0]:.9f} {bpos[1]:.9f} {bpos[2]:.9f}" quat="{_quat_x(alpha)}"{grav}>')
        out.append(f'<joint name="joint{i}" type="hinge" axis="0 0 1" range="{lo} {hi}" damping="1" armature="0.1"/>')
        out.append(f'<geom contype="2" conaffinity="1" type="capsule" size="{r} 0.04" rgba="0.92 0.92 0.95 1" mass="{2.0 if i < 5 else 1.0}"/>')
        close += 1
    # flange and hand
    out.append(f'<body name="hand" pos="0 0 {FLANGE_D}" euler="0 0 {-np.pi / 4:.9f}"{grav}>')
    out.append('<geom contype="2" conaffinity="1" type="box" size="0.02 0.1 0.03" pos="0 0 0.03" rgba="0.95 0.95 0.95 1" mass="0.7"/>')
    out.append(f'<site name="tcp" pos="0 0 {TCP_OFFSET}" size="0.005" rgba="1 0 0 1"/>')
    for side, sgn in (("left", 1), ("right", -1)):
        out.append(f'<body name="{side}_finger" pos="0 0 0.0584"{grav}>')
        out.append(f'<joint name="{side}_finger_joint" type="slide" axis="0 {sgn} 0" range="0 {FINGER_MAX}" {finger_joint}/>')
        out.append(f'<geom contype="2" conaffinity="1" type="box" size="0.01 0.006 0.022" pos="0 {sgn * 0.008} 0.022" rgba="0.2 0.2 0.2 1" mass="0.05"/>')
        # friction pad at the fingertip, facing the other finger
        out.append(f'<geom contype="2" conaffinity="1" name="{side}_pad" type="box" size="0.009 0.002 0.01" pos="0 {sgn * 0.0015} 0.035" '
                   'rgba="0.1 0.1 0.1 1" friction="2 0.05 0.001" condim="4" solref="0.005 1" mass="0.01"/>')
        out.append("</body>")
    out.append("</body>")
    out.extend(["</body>"] * close)
    return "\n".join(out)


def panda_actuators(robot: RobotParams = RobotParams()) -> str:
    """The arm's seven joint actuators and the two fingers' (``RobotParams``); with ``coupled_fingers`` also the
    equality constraint that mirrors the fingers (MJCF text after the worldbody)."""
    gains = zip(KP, [k / 10 for k in KP]) if robot.arm == "stiff" else zip(KP_IMPEDANCE, KV_IMPEDANCE)
    acts = [f'<position name="act{i}" joint="joint{i}" kp="{kp}" kv="{kv}" ctrlrange="{lo} {hi}" '
            f'forcerange="{-t} {t}"/>'
            for i, ((kp, kv), (lo, hi), t) in enumerate(zip(gains, JOINT_LIMITS, TORQUE_LIMITS), start=1)]
    for side in ("left", "right"):
        if robot.fingers == "servo":
            gain, force = 'kp="300" kv="30"', "40"
        else:  # no kv: the drive's damping is the joint's, integrated implicitly (a saturated servo's own
            # velocity term chattered at this stiffness); 3000 N/m saturates from 2.3 cm past contact on
            gain, force = 'kp="3000"', f"{robot.grasp_force_n:g}"
        acts.append(f'<position name="act_{side}_finger" joint="{side}_finger_joint" {gain} '
                    f'ctrlrange="{FINGER_CLOSED_CMD} {FINGER_MAX}" forcerange="-{force} {force}"/>')
    out = "<actuator>" + "\n".join(acts) + "</actuator>"
    if robot.coupled_fingers:  # Menagerie's constraint (solref, solimp) between the mirrored finger joints
        out += ('<equality><joint name="couple_fingers" joint1="left_finger_joint" joint2="right_finger_joint" '
                'solimp="0.95 0.99 0.001" solref="0.005 1"/></equality>')
    return out


def panda_xml(extra_world: str = "") -> str:
    return f"""<mujoco model="panda">
  <compiler angle="radian"/>
  <option timestep="0.002" integrator="implicitfast"/>
  <worldbody>
    <light pos="0 0 3" dir="0 0 -1"/>
    {panda_body()}
    {extra_world}
  </worldbody>
  {panda_actuators()}
  <keyframe><key name="home" qpos="{' '.join(map(str, HOME))} 0.04 0.04"
    ctrl="{' '.join(map(str, HOME))} 0.04 0.04"/></keyframe>
</mujoco>"""


def dh_forward(q: np.ndarray) -> np.ndarray:
    """T_base_tcp (4, 4) from joint angles (7,) by the DH parameters directly (the reference the MJCF is
    tested against)."""
    T = np.eye(4)
    for (a, d, alpha), qi in zip(DH, q):
        ca, sa, cq, sq = np.cos(alpha), np.sin(alpha), np.cos(qi), np.sin(qi)
        A = np.array([[cq, -sq, 0, a], [sq * ca, cq * ca, -sa, -sa * d], [sq * sa, cq * sa, ca, ca * d], [0, 0, 0, 1]])
        T = T @ A
    c, s = np.cos(-np.pi / 4), np.sin(-np.pi / 4)
    F = np.array([[c, -s, 0, 0], [s, c, 0, 0], [0, 0, 1, FLANGE_D + TCP_OFFSET], [0, 0, 0, 1.0]])
    return T @ F
