"""The simulated Franka: kinematics against its DH parameters, IK, and the ArUco camera calibration."""
from __future__ import annotations

import numpy as np

from geometry import se3
from sim_eval.robot.franka import HOME, JOINT_LIMITS, dh_forward, panda_xml
from sim_eval.robot.ik import PandaIK
from sim_eval.robot.phone import PhoneParams, calibrate, mujoco_camera_xml
from sim_eval.world.aruco import marker_png, tag_geom_xml


def _random_q(rng):
    return np.array([rng.uniform(lo + 0.3, hi - 0.3) for lo, hi in JOINT_LIMITS])


def test_mjcf_kinematics_equal_the_dh_parameters():
    import mujoco

    m = mujoco.MjModel.from_xml_string(panda_xml())
    d = mujoco.MjData(m)
    rng = np.random.default_rng(0)
    for _ in range(10):
        q = _random_q(rng)
        d.qpos[:7] = q
        mujoco.mj_kinematics(m, d)
        sid = m.site("tcp").id
        T = dh_forward(q)
        assert np.abs(d.site_xpos[sid] - T[:3, 3]).max() < 1e-9
        assert np.abs(d.site_xmat[sid].reshape(3, 3) - T[:3, :3]).max() < 1e-8
    d.qpos[:7] = HOME
    mujoco.mj_kinematics(m, d)
    assert 0.25 < d.site_xpos[m.site("tcp").id][0] < 0.7  # home: the TCP in front of the base


def test_ik_reaches_reachable_targets_within_2_mm():
    import mujoco

    m = mujoco.MjModel.from_xml_string(panda_xml())
    ik = PandaIK(m)
    rng = np.random.default_rng(1)
    for _ in range(20):  # tabletop targets: the TCP pointing down, any yaw, over the workspace
        yaw = rng.uniform(-np.pi / 2, np.pi / 2)
        R = np.array([[np.cos(yaw), np.sin(yaw), 0], [np.sin(yaw), -np.cos(yaw), 0], [0, 0, -1.0]])
        T = se3.make_T(R, [rng.uniform(0.3, 0.7), rng.uniform(-0.3, 0.3), rng.uniform(0.05, 0.5)])
        q, err = ik.solve(T, np.array(HOME))
        assert np.linalg.norm(dh_forward(q)[:3, 3] - T[:3, 3]) < 0.002
        assert se3.rot_angle_deg(dh_forward(q)[:3, :3].T @ T[:3, :3]) < 1.0
        assert all(lo - 1e-6 <= v <= hi + 1e-6 for v, (lo, hi) in zip(q, JOINT_LIMITS))


def test_aruco_calibration_recovers_the_camera_pose():
    import mujoco

    p = PhoneParams()
    tags = {i: se3.make_T(np.eye(3), np.array([x, y, 0.001])) for i, (x, y) in
            enumerate([(0.35, 0.35), (0.75, 0.35), (0.35, -0.35), (0.75, -0.35)])}
    assets, geoms, files = "", "", {}
    for i, T in tags.items():
        a, g = tag_geom_xml(T, 0.1, name=f"aruco{i}")
        assets, geoms, files[f"aruco{i}.png"] = assets + a, geoms + g, marker_png(i)
    for eye in (np.array([1.3, -0.4, 0.7]), np.array([1.1, 0.6, 0.55])):
        T_robot_cam = se3.look_at(eye, np.array([0.5, 0.0, 0.05]))
        xml = f"""<mujoco><compiler angle="radian"/><visual><global offwidth="{p.width}" offheight="{p.height}"/></visual>
          <asset>{assets}</asset><worldbody><light pos="0.5 0 2" dir="0 0 -1"/>
          <geom type="plane" size="2 2 0.1" rgba="0.5 0.45 0.4 1"/>{geoms}{mujoco_camera_xml(T_robot_cam, p)}</worldbody></mujoco>"""
        m = mujoco.MjModel.from_xml_string(xml, assets=files)
        d = mujoco.MjData(m)
        mujoco.mj_forward(m, d)
        with mujoco.Renderer(m, p.height, p.width) as r:
            r.update_scene(d, camera="phone")
            img = r.render()
        est = calibrate(img, p.camera(), tags, 0.1)
        assert np.linalg.norm(est[:3, 3] - T_robot_cam[:3, 3]) < 0.005
        assert se3.rot_angle_deg(est[:3, :3].T @ T_robot_cam[:3, :3]) < 1.0


def test_the_oven_door_opens_freely_in_every_evaluation_scene():
    """Nothing the scene places (distractors) stands in the door's sweep: the door set fully open touches
    only its own oven, in 20 evaluation scenes."""
    import mujoco

    from sim_eval.robot.rollout import EvalParams, make_scene

    for i in range(20):
        s = make_scene("oven", i, EvalParams())
        j = s.model.joint("oven_door_hinge")
        for angle in np.radians([20, 45, 70, 85]):
            s.data.qpos[s.model.jnt_qposadr[j.id]] = angle
            mujoco.mj_forward(s.model, s.data)
            for k in range(s.data.ncon):
                c = s.data.contact[k]
                names = {s.model.geom(c.geom1).name, s.model.geom(c.geom2).name}
                door_hits_distractor = (any(n.startswith("distractor") for n in names)
                                        and any(n.startswith("oven_door") for n in names))
                assert not door_hits_distractor, (i, np.degrees(angle), names)


def test_calibration_holds_in_every_evaluation_scene():
    """Objects, distractors and the robot at its start never hide the tags from the phone so much that the
    calibration fails: from the phone's noisy images at jittered poses, within 5 mm of the true phone pose
    (median of 6 dev scenes per task), and never 5 cm off."""
    from pathlib import Path

    import mujoco

    from sim_eval.robot.control import Controller
    from sim_eval.robot.perception import render_phone
    from sim_eval.robot.rollout import EvalParams, make_scene, start_pose
    from sim_eval.robot.scene import TAG_SIZE_M, tag_poses_base

    from sim_eval.robot.phone import sensor_images

    p = EvalParams(split="dev")
    for task in ("bread", "oven", "fruit"):
        errs = []
        for i in range(6):
            s = make_scene(task, i, p)
            start_pose(s, Controller(s))
            mujoco.mj_forward(s.model, s.data)
            rgb, _ = sensor_images(*render_phone(s), s.cfg.phone, np.random.default_rng(i))
            T_base_cam = calibrate(rgb, s.cfg.phone.camera(), tag_poses_base(task, s.layout.table_height), TAG_SIZE_M)
            errs.append(np.linalg.norm((s.T_world_base @ T_base_cam)[:3, 3] - s.T_world_phone[:3, 3]))
        # the phone's noisy image at a jittered pose: a few mm (exact images at the nominal pose: < 1 mm)
        assert np.median(errs) < 0.005 and max(errs) < 0.05, (task, np.round(1000 * np.array(errs), 1))



def _fingers_on_a_fixed_bar(robot, pull_n: float, right: list | None = None) -> tuple[float | None, float, float]:
    """The robot at HOME closes on a 1.6 cm bar fixed 1 cm deep between its pads; then a force of ``pull_n``
    pulls the left finger open for 0.5 s. -> (time to close, s; the left finger's travel from its centre before
    and after the pull, m); ``right``, where given, receives the right finger's travel after the pull (m)."""
    import mujoco

    from sim_eval.robot.franka import FINGER_CLOSED_CMD, panda_actuators, panda_body

    T = dh_forward(np.array(HOME))
    centre, along = T[:3, 3] - 0.01 * T[:3, 2], T[:3, 0]  # the bar lies across the closing axis (the TCP's y)
    ends = " ".join(f"{v:.6f}" for v in np.r_[centre - 0.05 * along, centre + 0.05 * along])
    xml = panda_xml(f'<geom type="capsule" size="0.008" fromto="{ends}" contype="1" conaffinity="2"/>')
    xml = xml.replace(panda_body(), panda_body(robot=robot)).replace(panda_actuators(), panda_actuators(robot))
    m = mujoco.MjModel.from_xml_string(xml)
    d = mujoco.MjData(m)
    mujoco.mj_resetDataKeyframe(m, d, 0)
    d.ctrl[[m.actuator(f"act_{s}_finger").id for s in ("left", "right")]] = FINGER_CLOSED_CMD
    qa = m.jnt_qposadr[m.joint("left_finger_joint").id]
    t_closed = None
    for k in range(400):
        mujoco.mj_step(m, d)
        if t_closed is None and d.qpos[qa] < 0.0095:  # the pad reaches the bar (its radius + the pad's inset)
            t_closed = (k + 1) * m.opt.timestep
    before = float(d.qpos[qa])
    d.xfrc_applied[m.body("left_finger").id, :3] = pull_n * d.xmat[m.body("hand").id].reshape(3, 3)[:, 1]
    for _ in range(250):
        mujoco.mj_step(m, d)
    if right is not None:
        right.append(float(d.qpos[m.jnt_qposadr[m.joint("right_finger_joint").id]]))
    return t_closed, before, float(d.qpos[qa])


def test_the_servo_fingers_yield_to_a_pull_the_grasp_holds():
    """The default fingers press ~11 N on a 1.6 cm bar and a 20 N pull opens them; the Franka-like grasp (70 N)
    closes within the controller's 0.6 s gripper wait, stays on the bar under a 50 N pull and yields to 100 N."""
    from sim_eval.robot.franka import RobotParams

    t, before, after = _fingers_on_a_fixed_bar(RobotParams(), 20.0)
    assert t is not None and t < 0.6 and 0.005 < before < 0.009
    assert after - before > 0.01, (before, after)
    grasp = RobotParams(fingers="grasp")
    t, before, after = _fingers_on_a_fixed_bar(grasp, 50.0)
    assert t is not None and t < 0.6, t
    assert 0.005 < before < 0.009  # on the bar's surface (8 mm radius, the pad 1.5 mm proud), not sunk into it
    assert after - before < 0.0015, (before, after)
    assert _fingers_on_a_fixed_bar(grasp, 100.0)[2] - before > 0.01


def test_coupled_fingers_move_together_where_a_pull_moves_one_finger_alone():
    """Each servo finger on its own: a 20 N pull opens the left finger 1 cm or more while the right stays on the
    bar. Coupled (the Hand's one drive, an equality constraint): the fingers stay mirrored within 1 mm, the same pull
    is held by both drives together (the left moves < 3 mm), and 60 N opens both alike."""
    from sim_eval.robot.franka import RobotParams

    right: list = []
    _, before, after = _fingers_on_a_fixed_bar(RobotParams(), 20.0, right)
    assert after - before > 0.01 and abs(right[0] - before) < 0.002, (before, after, right)
    coupled = RobotParams(coupled_fingers=True)
    right = []
    t, before, after = _fingers_on_a_fixed_bar(coupled, 20.0, right)
    assert t is not None and t < 0.6 and 0.005 < before < 0.009, (t, before)
    assert after - before < 0.003 and abs(after - right[0]) < 0.001, (before, after, right)
    right = []
    _, before, after = _fingers_on_a_fixed_bar(coupled, 60.0, right)
    assert after - before > 0.01 and abs(after - right[0]) < 0.001, (before, after, right)
