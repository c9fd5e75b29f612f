"""The Franka evaluator: action -> TCP mapping, Wilson intervals, a scripted oracle episode that succeeds in
real physics, and a trained checkpoint rolled out end to end (few steps) through correspondence, ArUco
calibration, the agent, IK and physics, with its per-episode cache."""
from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np
import pytest

from geometry import se3
from sim_eval.robot.control import tcp_from_action
from sim_eval.tasks import get_task
from sim_eval.tasks.base import GraspSpec

ROOT = Path(__file__).resolve().parents[1]


def test_tcp_is_the_fingertip_midpoint_and_closes_along_thumb_to_index():
    thumb, index = np.array([0.4, -0.03, 0.10]), np.array([0.4, 0.03, 0.12])
    T, closed = tcp_from_action(np.r_[thumb, index, 1.0], GraspSpec("down", "thumb_index", pad_offset_m=0.01))
    assert closed
    assert np.allclose(T[:3, 3], [0.4, 0.0, 0.11 - 0.01])  # pad offset along the approach (down)
    assert np.allclose(T[:3, 2], [0, 0, -1])
    assert abs(abs(T[:3, 1] @ [0, 1, 0]) - 1) < 1e-9  # closing axis = horizontal thumb -> index
    assert np.allclose(T[:3, :3].T @ T[:3, :3], np.eye(3)) and np.isclose(np.linalg.det(T[:3, :3]), 1)
    # the same grasp with thumb and index swapped keeps the previous wrist orientation (no half-turn)
    T2, _ = tcp_from_action(np.r_[index, thumb, -1.0], GraspSpec("down"), R_prev=T[:3, :3])
    assert se3.rot_angle_deg(T2[:3, :3].T @ T[:3, :3]) < 1e-6
    # never below the table
    T3, _ = tcp_from_action(np.r_[thumb - [0, 0, 0.2], index - [0, 0, 0.2], -1.0], get_task("bread").grasp)
    assert np.isclose(T3[2, 3], get_task("bread").grasp.min_height_m)


def test_the_first_command_takes_the_grasp_orientation_nearer_the_arms_start():
    """Of a parallel gripper's two equivalent yaws (the closing axis either way), the first command takes the one
    nearer the TCP's start orientation; later ones stay continuous; a first action already closed holds nothing."""
    from sim_eval.robot.control import Retargeter

    yaw = lambda R: np.degrees(np.arctan2(R[1, 0], R[0, 0]))  # noqa: E731
    R_start = np.diag([1.0, -1.0, -1.0])  # pointing down, yaw 0
    spec = GraspSpec("down", "thumb_index")
    for thumb_index_deg, first_yaw in ((-10.0, 80.0), (170.0, 80.0), (-170.0, -80.0), (10.0, -80.0)):
        d = np.array([np.cos(np.radians(thumb_index_deg)), np.sin(np.radians(thumb_index_deg)), 0.0])
        for closed in (-1.0, 1.0):
            r = Retargeter(spec, 0.0, R_start)
            T, c = r(np.r_[[0.4, 0, 0.1] - 0.03 * d, [0.4, 0, 0.1] + 0.03 * d, closed])
            assert yaw(T[:3, :3]) == pytest.approx(first_yaw, abs=1e-6) and c == (closed > 0)
        # open, the next command, the hand turned 30 deg further, follows continuously (not back across 0)
        r = Retargeter(spec, 0.0, R_start)
        T, _ = r(np.r_[[0.4, 0, 0.1] - 0.03 * d, [0.4, 0, 0.1] + 0.03 * d, -1.0])
        d2 = np.array([np.cos(np.radians(thumb_index_deg - 30)), np.sin(np.radians(thumb_index_deg - 30)), 0.0])
        T2, _ = r(np.r_[[0.4, 0, 0.1] - 0.03 * d2, [0.4, 0, 0.1] + 0.03 * d2, -1.0])
        assert abs(((yaw(T2[:3, :3]) - yaw(T[:3, :3]) + 180) % 360) - 180) == pytest.approx(30.0, abs=1e-6)
    # without a start orientation the hand's own sign decides (the behaviour before)
    T, _ = Retargeter(spec)(np.r_[[0.4, 0.03, 0.1], [0.4, -0.03, 0.1], -1.0])
    assert yaw(T[:3, :3]) == pytest.approx(0.0, abs=1e-6)


def test_the_release_latch_keeps_the_gripper_open_after_a_held_grasp_only():
    from sim_eval.robot.control import ReleaseLatch

    seq = [-1, 1, 1, -1, 1, 1, 1, -1, 1, 1, -1]  # a 2-step flicker, a 3-step grasp, a re-grasp after it
    assert [ReleaseLatch(0)(g) for g in seq] == seq
    latch = ReleaseLatch(3)
    assert [latch(g) for g in seq] == [-1, 1, 1, -1, 1, 1, 1, -1, -1, -1, -1]


def test_forward_grasp_points_away_from_the_base_and_closes_across_the_bar():
    spec = GraspSpec("forward", "across", pitch_deg=40.0)
    thumb, index = np.array([0.6, -0.05, 0.2]), np.array([0.6, 0.05, 0.2])  # along a bar parallel to y
    T, _ = tcp_from_action(np.r_[thumb, index, -1.0], spec)
    a = T[:3, 2]
    assert a[0] > 0 and np.isclose(np.degrees(np.arcsin(-a[2])), 40.0)  # forward, 40 deg down
    assert abs(T[:3, 1] @ [0, 1, 0]) < 1e-9  # the closing axis is across the bar (in the x-z plane)


def test_the_arc_wrist_turns_a_held_bar_with_the_door_it_is_carried_round_on():
    """A bar along y, 18 cm above a hinge parallel to it, carried round towards the base (the oven's door): with
    ``closed_wrist="arc"`` the commanded gripper turns about the bar's axis (its x stays) by the door's angle, less
    at most the angle at which the path first lies 2 cm from the close (7 deg in these 1 deg steps), and never more; the pads' tips stay on the bar (the TCP
    keeps the pad offset along the turned approach); the release keeps the wrist, and the next open command takes the
    plain retargeting. The held wrist
    does not turn, and a grasp that does not close across a bar cannot take the arc."""
    import dataclasses

    from sim_eval.robot.control import Retargeter

    held = GraspSpec("forward", "across", pitch_deg=40.0, pad_offset_m=0.02)
    arc = dataclasses.replace(held, closed_wrist="arc")
    hinge, r = np.array([0.7, 0.0, 0.05]), 0.18

    def action(th_deg: float, grip: float) -> np.ndarray:
        th = np.radians(th_deg)
        mid = hinge + r * np.array([-np.sin(th), 0.0, np.cos(th)])  # the door's top tips towards the base (-x)
        return np.r_[mid - [0, 0.05, 0], mid + [0, 0.05, 0], grip]

    for spec, turns in ((held, False), (arc, True)):
        rt = Retargeter(spec)
        T0, _ = rt(action(0.0, -1.0))
        T_close, _ = rt(action(0.0, 1.0))
        for th in np.arange(1.0, 61.0, 1.0):
            T, closed = rt(action(th, 1.0))
            assert closed
            turned = np.degrees(np.arccos(np.clip(T[:3, 2] @ T_close[:3, 2], -1, 1)))
            assert np.allclose(T[:3, 0], T_close[:3, 0], atol=1e-9)  # about the bar's axis only
            if turns:
                assert th - 7.0 - 1e-6 <= turned <= th + 1e-6, (th, turned)
                mid = action(th, 1.0)[:3] + [0, 0.05, 0]
                assert np.allclose(T[:3, 3], mid + 0.02 * T[:3, 2], atol=1e-9)
            else:
                assert turned < 1e-6
        if turns:  # the approach turned up with the door's inner face, from 40 deg down to 40 - (53..60) deg
            assert -20.0 - 1e-6 <= np.degrees(np.arcsin(-T[2, 2])) <= -13.0 + 1e-6
        T_release, _ = rt(action(60.0, -1.0))  # the release keeps the wrist where it is, the next command retargets
        assert np.allclose(T_release[:3, :3], T[:3, :3])
        T_open, _ = rt(action(60.0, -1.0))
        assert np.isclose(np.degrees(np.arcsin(-T_open[2, 2])), 40.0)
    with pytest.raises(ValueError, match="closing='across'"):
        Retargeter(GraspSpec("down", "thumb_index", closed_wrist="arc"))


def test_wilson_interval_known_values():
    from sim_eval.robot.evaluate import wilson

    lo, hi = wilson(11, 15)
    assert abs(lo - 0.4805) < 1e-3 and abs(hi - 0.8910) < 1e-3
    lo, hi = wilson(15, 15)
    assert hi == 1.0 and abs(lo - 0.7961) < 1e-3
    assert wilson(0, 15)[0] == 0.0


def test_scripted_oracle_succeeds_in_physics():
    from sim_eval.robot.actors import OracleActor
    from sim_eval.robot.rollout import EvalParams, run_episode

    p = EvalParams(video_episodes=0)
    r = run_episode("bread", 0, p, lambda s: OracleActor(s, p.control), ROOT / "datasets/bread/labels.json")
    assert r["success"], r["reason"]
    assert r["phase"] == "success" and r["object_rise_cm"] > 3  # the slice was carried, not pushed
    # from the phone's noisy, blurred image at a jittered pose (exact images at the former fixed pose: < 1 mm)
    assert r["calibration"]["position_mm"] < 15 and r["calibration"]["rotation_deg"] < 1
    assert r["ik_error_mm_p95"] < 2.0


def test_the_paced_oracle_opens_the_oven_with_the_compliant_arm():
    """The oven's setup (task.toml [eval]: the joint impedance arm) on a `dev` scene where the oracle's timed
    pull, played one command per control step, outran the arm and left the door at 57 deg: paced, it opens it."""
    import dataclasses

    from sim_eval.robot.actors import OracleActor
    from sim_eval.robot.evaluate import task_params
    from sim_eval.robot.rollout import run_episode

    p = dataclasses.replace(task_params(ROOT, "oven", ["eval.points=privileged", "eval.split=dev"]), video_episodes=0)
    assert p.scene.arm == "impedance"
    r = run_episode("oven", 0, p, lambda s: OracleActor(s, p.control), ROOT / "datasets/oven/labels.json")
    assert r["success"], r["reason"]
    assert r["joint_max_deg"]["oven/door"] > 65  # 60 is the success line; unpaced the door ended at 57


def _bread_store(path: Path, n_src: int = 6, T: int = 25) -> None:
    from pipeline.store import write_store

    rng = np.random.default_rng(0)
    eps = {}
    for s in range(n_src):
        pts = rng.uniform(-0.2, 0.2, (11, 3)) + [0, 0.2, 0.6]
        w = np.linspace(0, 1, T)[:, None]
        mid = (1 - w) * np.array([0.0, -0.1, 0.4]) + w * pts[0]
        a = np.c_[mid - [0.02, 0, 0], mid + [0.02, 0, 0], np.where(w[:, 0] > 0.7, 1.0, -1.0)]
        eps[f"ep{s:03d}"] = ({"object_points": pts.astype(np.float32), "actions": a.astype(np.float32),
                              "gravity": np.array([0.0, 0.8, 0.6], np.float32)},
                             {"source_episode": f"ep{s:03d}", "augmentation": "none"})
    names = json.loads((ROOT / "datasets/bread/labels.json").read_text())["point_names"]  # as the labels name them
    write_store(path, eps, {"task": "bread", "content_key": "test-bread-v1", "point_names": names})


def test_trained_checkpoint_rolls_out_end_to_end_and_is_cached(tmp_path):
    from policies.model import PolicyConfig
    from policies.trainer import TrainConfig, train
    from sim_eval.robot.evaluate import ActorSpec, evaluate
    from sim_eval.robot.rollout import EvalParams

    store = tmp_path / "datasets/bread/dataset.zarr"
    _bread_store(store)
    (tmp_path / "datasets/bread").mkdir(parents=True, exist_ok=True)
    for f in ("labels.json", "reference.png"):
        (tmp_path / "datasets/bread" / f).write_bytes((ROOT / "datasets/bread" / f).read_bytes())
    run = train(store, tmp_path / "runs", PolicyConfig(width=32, layers=1), TrainConfig(steps=20, batch=16, eval_every=10),
                progress=False)
    from sim_eval.robot.perception import CheckParams

    # this store's shapes are random: its objects fit their pixels nowhere and are refused by default (below)
    p = EvalParams(episodes=1, horizon_steps=6, settle_s=0.2, video_episodes=1, video_width=160,
                   check=CheckParams(min_agreeing=0))
    r = evaluate("bread", ActorSpec("policy", str(run)), p, tmp_path, scheduler="sync", progress=False)
    ep = json.loads((Path(r["dir"]) / "episodes/ep000.json").read_text())
    assert ep["actor"] == "policy" and ep["steps"] == 6, ep["reason"]
    assert len(ep["points_cam"]) == 11 and np.isfinite(ep["points_cam"]).all()
    assert isinstance(ep["points_replaced"], list)  # the shapes completion ran on the store's shapes
    # the placement choice ran on the store's shapes: each group with a shape records its agreement
    groups = {g: d for g, d in ep["groups"].items() if g != "pixel_fit"}
    assert set(groups) == {"bread", "plate"} and all(0.0 <= d["shape_agreement"] <= 1.0 for d in groups.values())
    # the placement by pixels ran on the same shapes; on this store's random shapes no pixel placement is kept
    assert set(ep["groups"]["pixel_fit"]) == {"bread", "plate"}
    assert not any(d["kept"] for d in ep["groups"]["pixel_fit"].values())
    assert Path(ep["video"]).stat().st_size > 1000
    assert (Path(r["dir"]) / "report.md").read_text().count("| 0 |") == 1
    assert (Path(r["dir"]) / "points.png").exists()
    again = evaluate("bread", ActorSpec("policy", str(run)), p, tmp_path, scheduler="sync", progress=False)
    assert again["episodes_computed"] == 0 and again["successes"] == r["successes"]
    # another condition is another evaluation; with the default checks the random shapes are refused
    other = evaluate("bread", ActorSpec("policy", str(run)),
                     dataclasses.replace(p, settle_s=0.3, video_episodes=0, check=CheckParams()),
                     tmp_path, scheduler="sync", progress=False)
    assert other["dir"] != r["dir"] and other["episodes_computed"] == 1
    refused = json.loads((Path(other["dir"]) / "episodes/ep000.json").read_text())
    assert refused["phase"] == "perception failed (the arm stayed still)"
    assert any("fits its pixels nowhere" in w for w in refused["perception_failed"])

    # `egozero view --eval`: the episode as a rerun recording, read back with rerun's own reader
    from rrd_read import rrd_contents
    from sim_eval.view import eval_recording

    rrd = tmp_path / "eval.rrd"
    eval_recording(Path(r["dir"]), 0, rrd)
    rows, static = rrd_contents(rrd)
    assert rows["/world/tcp"] == rows["/world/tcp_command"] == len(ep["tcp_path"]) > 0
    assert {"/phone/image", "/world/object_points", "/world/tcp/path", "/summary"} <= set(static)
    assert static["/world/object_points"]["Points3D:positions"].shape == (11, 3)
    img = static["/phone/image"]["EncodedImage:blob"]
    import cv2

    phone = cv2.imdecode(img.astype(np.uint8).reshape(-1), cv2.IMREAD_COLOR)
    assert phone.shape == (p.scene.phone.height, p.scene.phone.width, 3) and phone.std() > 5


def test_eval_sets_reach_nested_parameters():
    from sim_eval.robot.evaluate import params_from_sets

    p = params_from_sets(["eval.episodes=3", "scene.light_diffuse=0.4", "phone.fovy_deg=60", "control.control_hz=20",
                          "scene.phone_eye=[-0.4, -0.3, 0.5]"])
    assert (p.episodes, p.scene.light_diffuse, p.scene.phone.fovy_deg, p.control.control_hz) == (3, 0.4, 60, 20)
    assert p.scene.phone_eye == (-0.4, -0.3, 0.5)
    with pytest.raises(ValueError, match="has no parameter .nope."):
        params_from_sets(["scene.nope=1"])


def test_demonstrator_pinch_turn_matches_the_hand_model():
    """The scripted human turns its hand by PINCH_AXIS_YAW so its pinch axis lies across the object; the
    constant must be the simulated hand's own obliquity (else the robot's closing axis, the thumb -> index
    direction, would cross the slice at an angle)."""
    from sim_eval.robot.control import hand_pinch_yaw_offset_deg
    from sim_eval.tasks.base import PINCH_AXIS_YAW

    assert abs(np.degrees(PINCH_AXIS_YAW) - hand_pinch_yaw_offset_deg()) < 1.0


@pytest.mark.parametrize("task_name", ["bread", "oven", "fruit", "book", "broom", "erase", "towel"])
def test_the_gripper_label_closes_where_the_human_grasps(task_name):
    """The scripted hand arrives open and closes on the object with its grip centred: the label's first closed
    frame has the tips' midpoint within 1 cm of the grasp point (a label closing in mid-air, or a pinch
    sliding sideways as the hand shuts, makes a robot that copies the label close beside the object)."""
    from sim_eval.recorder.demo import scripted_tips
    from sim_eval.tasks import get_task

    task = get_task(task_name)
    for seed in range(6):
        rng = np.random.default_rng(100 + seed)
        demo, act = scripted_tips(task_name, task.sample_layout(rng, float(rng.choice(task.table_heights))), rng)
        first = int(np.argmax(act[:, 6] > 0))
        assert act[first, 6] > 0
        grasp = demo.pinch_pose(demo.t_grasp)[0][:3, 3]
        mid = 0.5 * (act[first, :3] + act[first, 3:6])
        assert np.linalg.norm(mid - grasp) < 0.01, (task_name, seed, np.linalg.norm(mid - grasp))


def test_the_robot_copying_the_true_human_fingertips_succeeds():
    """Retargeting check with perfect labels: the true fingertips of a scripted bread demonstration, through
    the same TCP mapping and blocking gripper as the policy, move the slice onto the plate in physics."""
    from sim_eval.robot.replay import ReplayActor, human_tip_actions
    from sim_eval.robot.rollout import EvalParams, make_scene, run_episode

    p = EvalParams(video_episodes=0)
    layout = make_scene("bread", 0, p).layout
    act = human_tip_actions("bread", layout, 1000)  # what `egozero eval --actor human` runs
    assert (act[:, 6] > 0).any() and act[0, 6] < 0 and act[-1, 6] < 0  # opens, closes, lets go
    r = run_episode("bread", 0, p, lambda s: ReplayActor(act, np.eye(4), "bread"),
                    ROOT / "datasets/bread/labels.json", layout=layout)
    assert r["success"], r["reason"]


def test_replay_waits_for_the_arm_then_moves_on():
    """The replay's retiming: while the TCP is farther than the tolerance from the last command, that command
    is repeated (at most ``max_wait_steps`` times); once the arm is there the next action is taken, and once
    the last is reached the replay has finished."""
    from types import SimpleNamespace

    from sim_eval.robot.replay import ReplayActor

    acts = np.zeros((3, 7))
    acts[:, 0] = [0.40, 0.45, 0.50]  # the thumb moves along x; the index 4 cm beside it; open
    acts[:, 3] = acts[:, 0]
    acts[:, 4] = 0.04
    acts[:, 2] = acts[:, 5] = 0.05
    acts[:, 6] = -1.0
    a = ReplayActor(acts, np.eye(4), "bread", advance_tol_m=0.008, max_wait_steps=2)
    a.reset(SimpleNamespace(T_world_base=np.eye(4), table_z_base=0.0, T_world_tcp0=np.diag([1.0, -1.0, -1.0, 1.0])))
    T0, _ = a.act()
    far = T0.copy()
    far[0, 3] -= 0.05
    a.observe(far)  # the arm 5 cm short: the same command, twice, then on regardless
    assert np.array_equal(a.act()[0], T0) and np.array_equal(a.act()[0], T0)
    T1, _ = a.act()
    assert np.isclose(T1[0, 3] - T0[0, 3], 0.05)
    a.observe(T1)  # there: the next action at once
    T2, _ = a.act()
    assert np.isclose(T2[0, 3] - T1[0, 3], 0.05) and not a.finished()
    a.observe(T2)  # the last action reached: the replay ends (the rollout lets the scene settle)
    assert np.array_equal(a.act()[0], T2) and a.finished()
    assert a.horizon() == 3 * 3 + 10


def test_the_policy_actor_is_paced_to_the_arm_and_stops_after_its_steps():
    """The policy's actions are paced like the replay's: while the arm is short of the last command the same
    command is repeated (no policy step is taken, its history does not run ahead), and the rollout ends once
    every policy step was taken and the last one reached."""
    from types import SimpleNamespace

    from sim_eval.robot.actors import PolicyActor
    from sim_eval.robot.control import ControlParams

    class Walk:  # a policy whose every chunk steps the tips 5 cm along x from its last history entry
        cfg = SimpleNamespace(history=2, chunk=1, orient="camera")

        def act(self, points, history):
            a = history[-1].copy()
            a[0] += 0.05
            a[3] += 0.05
            return a[None]

    actor = PolicyActor(Walk(), "bread", ControlParams(advance_tol_m=0.008, max_wait_steps=3))
    actor.steps = 2
    start = np.array([0.4, 0.0, 0.05, 0.4, 0.04, 0.05, -1.0])
    actor.reset(SimpleNamespace(T_world_base=np.eye(4), T_base_cam=np.eye(4), table_z_base=0.0,
                                T_world_tcp0=np.diag([1.0, -1.0, -1.0, 1.0]),
                                points=SimpleNamespace(points_cam=np.zeros((3, 3))), start_action_cam=start))
    T0, _ = actor.act()
    assert np.isclose(T0[0, 3], 0.45, atol=1e-6) and actor.taken == 1
    far = T0.copy()
    far[0, 3] -= 0.05
    actor.observe(far)  # 5 cm short: held three times, then on regardless
    assert all(np.array_equal(actor.act()[0], T0) for _ in range(3)) and actor.taken == 1
    T1, _ = actor.act()
    assert np.isclose(T1[0, 3], 0.50, atol=1e-6) and actor.taken == 2 and not actor.finished()
    actor.observe(T1)  # the last step reached: done
    actor.act()
    assert actor.finished()
    assert actor.horizon() == 4 * 3
    # control.policy_steps sets how many actions the policy takes (0: the task's horizon_steps)
    assert PolicyActor(Walk(), "bread", ControlParams()).steps == get_task("bread").horizon_steps
    assert PolicyActor(Walk(), "bread", ControlParams(policy_steps=7)).steps == 7
    with pytest.raises(ValueError, match="policy_steps"):
        PolicyActor(Walk(), "bread", ControlParams(policy_steps=-2))
    with pytest.raises(ValueError, match="longest"):
        PolicyActor(Walk(), "bread", ControlParams(policy_steps=-1))  # -1 without the demonstrations' length
    assert PolicyActor(Walk(), "bread", ControlParams(policy_steps=-1), longest_demonstration=12).steps == 12


def test_policy_steps_minus_one_reads_the_longest_training_demonstration(tmp_path):
    """control.policy_steps=-1: the run's training store (its config's dataset) gives the steps of its
    longest source demonstration (augmented copies not counted); a store rebuilt since is refused."""
    import json

    from pipeline.store import write_store
    from sim_eval.robot.evaluate import longest_demonstration

    eps = {}
    for k, (T, aug) in enumerate([(20, False), (33, False), (50, True)]):
        eps[f"ep{k:03d}"] = ({"object_points": np.zeros((2, 3), np.float32), "actions": np.zeros((T, 7), np.float32),
                              "gravity": np.array([0.0, 1.0, 0.0], np.float32)},
                             {"source_episode": "ep000" if aug else f"ep{k:03d}", "augmentation": {"seed": 1} if aug else "none"})
    write_store(tmp_path / "s.zarr", eps, {"task": "t", "content_key": "k1", "point_names": ["a", "b"]})
    run = tmp_path / "run"
    run.mkdir()
    (run / "config.json").write_text(json.dumps({"dataset": str(tmp_path / "s.zarr"), "dataset_key": "k1"}))
    assert longest_demonstration(run) == 33
    (run / "config.json").write_text(json.dumps({"dataset": str(tmp_path / "s.zarr"), "dataset_key": "k0"}))
    with pytest.raises(ValueError, match="rebuilt"):
        longest_demonstration(run)
    (run / "config.json").write_text(json.dumps({"dataset": str(tmp_path / "gone.zarr")}))
    with pytest.raises(FileNotFoundError, match="gone.zarr"):
        longest_demonstration(run)


def test_phone_depth_takes_the_near_surface_unbiased():
    """depth_at on a synthetic LiDAR frame: an object 0.6 m away in front of a wall at 1.4 m. A pixel on the
    object's edge reads the object, not the wall; with noise the estimate stays unbiased (a window minimum
    reads ~1 sigma too near)."""
    from sim_eval.robot.perception import depth_at

    rng = np.random.default_rng(0)
    depth = np.full((120, 160), 1.4)
    depth[40:80, 40:80] = 0.6
    uv = np.array([[40.0, 60.0], [79.0, 50.0], [60.0, 60.0], [120.0, 60.0]])  # two edges, inside, the wall
    assert np.allclose(depth_at(depth, uv), [0.6, 0.6, 0.6, 1.4])
    sigma = 0.005
    errs, errs_min = [], []
    for _ in range(50):
        noisy = depth + rng.normal(0, sigma, depth.shape)
        errs.append(depth_at(noisy, uv[2:3])[0] - 0.6)
        errs_min.append(noisy[57:64, 57:64].min() - 0.6)
    assert abs(np.mean(errs)) < 0.3 * sigma < abs(np.mean(errs_min))
    assert np.isnan(depth_at(np.full((10, 10), np.nan), np.array([[5.0, 5.0]]))[0])


def test_a_small_objects_point_reads_the_object_not_the_surface_behind_it():
    """point_depths on the phone's LiDAR model (``sensor_images``: 256 x 192 readings, flying pixels and holes
    at depth edges): a disc 10 px in radius at 0.90 m before a wall at 1.05 m, its point on its upper edge.
    The reading around the pixel takes the wall in some draws; as the lone point of its object it reads the
    disc every time from the outline. A point among several of its object's is read where it is (depth_at)."""
    from sim_eval.robot.perception import depth_at, point_depths
    from sim_eval.robot.phone import PhoneParams, sensor_images

    H, W = 480, 640
    yy, xx = np.mgrid[:H, :W]
    disc = (xx - 320.0) ** 2 + (yy - 240.0) ** 2 <= 10.0 ** 2
    rendered = np.where(disc, 0.90, 1.05)
    rgb = np.full((H, W, 3), 128, np.uint8)
    t = np.linspace(0, 2 * np.pi, 24, endpoint=False)
    outline = np.c_[320 + 10 * np.cos(t), 240 + 10 * np.sin(t)]
    uv = np.array([[320.0, 231.0]])  # the disc's top, one pixel inside its edge
    own, ours = [], []
    for seed in range(20):
        _, depth = sensor_images(rgb, rendered, PhoneParams(), np.random.default_rng(seed))
        own.append(depth_at(depth, uv)[0])
        ours.append(point_depths(depth, uv, np.array([True]), outline[None])[0])
        assert np.array_equal(point_depths(depth, uv, np.array([False]), outline[None]), depth_at(depth, uv), equal_nan=True)
    own, ours = np.array(own), np.array(ours)
    assert np.nanmax(np.abs(own - 0.90)) > 0.05  # the plain reading is sometimes the wall
    assert np.all(np.abs(ours - 0.90) < 0.03), ours


def test_points_that_cannot_be_right_are_refused():
    """check_points: points on the table in reach pass; a point without a position (its group not found), a
    point 2 m from the base or 20 cm under the table top each give a reason."""
    from sim_eval.robot.perception import PhonePoints, check_points

    good = np.array([[0.5, 0.0, 0.02], [0.55, 0.1, 0.05], [0.45, -0.1, 0.0]])  # base frame = phone frame here
    groups = {"plate": {"how": "sift", "confidence": 0.9}}
    assert check_points(PhonePoints(good, ["plate/a", "plate/b", "plate/c"], np.zeros((3, 2)), np.ones(3), groups),
                        np.eye(4)) == []
    bad = good.copy()
    bad[0] = np.nan
    bad[1] = [2.0, 0.0, 0.05]
    bad[2] = [0.5, 0.0, -0.20]
    why = check_points(PhonePoints(bad, ["plate/a", "plate/b", "plate/c"], np.zeros((3, 2)), np.ones(3), groups),
                       np.eye(4))
    assert len(why) == 3 and "without" in why[0] and "out of reach" in why[1] and "table top" in why[2], why


def test_a_placement_that_fits_its_objects_shape_replaces_one_that_does_not():
    """choose_placements with a known mean shape (a 10 x 6 cm slice, 6 points): the matcher's placement read
    1.5x too large (a match at the wrong place and scale) gives way to the alternative that fits within 1 cm;
    a fitting placement stands; an alternative under ``min_confidence`` or under the table is not taken."""
    from sim_eval.robot.perception import PlacementParams, choose_placements, shape_agreement
    from stages.shapes import ObjectShape

    rng = np.random.default_rng(0)
    shape = np.array([[0.05, 0.03, 0], [0.05, -0.03, 0], [-0.05, 0.03, 0], [-0.05, -0.03, 0], [0, 0, 0], [0.05, 0, 0]])
    shape = shape - shape.mean(0)
    sh = ObjectShape(np.arange(6), shape, np.full(6, 0.003), 20)
    T_base_cam = np.eye(4)  # base frame = phone frame here, the table top at z = 0
    on_table = shape + [0.5, 0.1, 0.01] + rng.normal(0, 0.002, shape.shape)
    wrong = 1.5 * shape + [0.2, -0.3, 0.01]
    p = PlacementParams()
    assert shape_agreement(on_table, sh, T_base_cam, p) == 1.0
    assert shape_agreement(wrong, sh, T_base_cam, p) < p.min_agree
    assert shape_agreement(on_table - [0, 0, 0.1], sh, T_base_cam, p) == 0.0  # 9 cm under the table top
    pick = lambda placements: choose_placements({"bread": placements}, {"bread": sh}, T_base_cam, p)  # noqa: E731
    chosen, notes, agreement = pick([(wrong, 0.9, "ncc"), (on_table, 0.6, "ncc")])
    assert chosen == {"bread": 1} and "kept placement 1" in notes["bread"] and agreement == {"bread": 1.0}
    assert pick([(on_table, 0.9, "ncc"), (wrong, 0.95, "ncc")])[0] == {"bread": 0}
    assert pick([(wrong, 0.9, "ncc"), (on_table, 0.3, "ncc")])[0] == {"bread": 0}
    chosen, _, agreement = pick([(wrong, 0.9, "ncc"), (on_table - [0, 0, 0.1], 0.6, "ncc")])
    assert chosen == {"bread": 0} and agreement["bread"] < p.min_agree
    # a kept placement that fits the shape nowhere is refused (check_points, CheckParams.misfit)
    from sim_eval.robot.perception import CheckParams, PhonePoints, check_points

    seen = PhonePoints(wrong + [0.3, 0.4, 0], [f"bread/{k}" for k in range(6)], np.zeros((6, 2)), np.ones(6),
                       {"bread": {"how": "ncc", "confidence": 0.9, "shape_agreement": 0.0}})
    assert any("fits its mean shape nowhere" in w for w in check_points(seen, T_base_cam, p=CheckParams(misfit=True)))
    assert check_points(seen, T_base_cam) == []  # off by default


def test_an_objects_shape_placed_by_its_pixels_stands_wrong_depth_readings():
    """place_by_pixels with a known shape (a bowl's centre and four wall points, 20 cm across) seen 0.9 m away:
    pixels within 1 px, depth readings within 3 mm except three that read a wall in front of them, 6-10 cm
    too near. The rigid fit to the readings alone (``stages.shapes.complete``) leaves points 4 cm or more off;
    the placement by pixels puts every one within 1.5 cm. With every reading right it changes them by a few mm,
    and with two points matched and read it does not place the object."""
    from geometry.camera import Camera
    from sim_eval.robot.perception import PixelFitParams, place_by_pixels
    from stages.shapes import ObjectShape, complete

    rng = np.random.default_rng(0)
    cam = Camera("pinhole", 640, 480, (500.0, 500.0, 320.0, 240.0))
    shape = np.array([[0, 0, 0], [0.08, 0.05, -0.03], [0.08, -0.05, -0.03], [-0.1, 0.05, -0.03], [-0.1, -0.05, -0.03]])
    shape = shape - shape.mean(0)
    R = np.array([[1, 0, 0], [0, np.cos(1.0), -np.sin(1.0)], [0, np.sin(1.0), np.cos(1.0)]])  # seen from above
    true = shape @ R.T + [0.05, 0.02, 0.9]
    uv = cam.project(true)[0] + rng.uniform(-1, 1, (5, 2))
    read = true + rng.normal(0, 0.002, true.shape)
    for k, near_m in ((2, 0.06), (3, 0.08), (4, 0.10)):  # along the ray: the pixel stays, the depth is wrong
        read[k] *= 1 - near_m / true[k, 2]
    assert np.all(np.linalg.norm(read - true, axis=1)[2:] > 0.05)
    by_depth, _, _ = complete(read, np.ones(5), {"bowl": ObjectShape(np.arange(5), shape, np.full(5, 0.003), 20)})
    assert np.max(np.linalg.norm(by_depth - true, axis=1)) > 0.04
    placed = place_by_pixels(shape, uv, read, cam)
    assert np.max(np.linalg.norm(placed - true, axis=1)) < 0.015
    good = true + rng.normal(0, 0.002, true.shape)
    assert np.max(np.linalg.norm(place_by_pixels(shape, uv, good, cam) - true, axis=1)) < 0.006
    few = read.copy()
    few[2:] = np.nan
    assert place_by_pixels(shape, uv, few, cam) is None
    assert place_by_pixels(shape, uv, few, cam, PixelFitParams(min_points=2)) is None  # never fewer than 3


def test_an_upright_object_is_placed_upright_where_its_pixels_leave_it_tilting():
    """place_by_pixels with the shape's up axis and the table's normal: a bowl-like shape 0.9 m away whose two near
    points are matched 8-10 px off and whose centre reads a wall 6 cm in front. Without the prior the placement
    tilts 1.5-6 deg and its worst point is 7-12 mm off; with it, in each of 5 draws, it tilts less than 1.5 deg
    and no point is farther off than without."""
    from geometry.camera import Camera
    from sim_eval.robot.perception import PixelFitParams, place_by_pixels
    from stages.shapes import kabsch

    cam = Camera("pinhole", 640, 480, (500.0, 500.0, 320.0, 240.0))
    shape = np.array([[0, 0, 0], [0.08, 0.05, 0.03], [0.08, -0.05, 0.03], [-0.1, 0.05, 0.03], [-0.1, -0.05, 0.03]])
    shape = shape - shape.mean(0)
    up_shape = np.array([0.0, 0.0, 1.0])
    R = np.array([[1, 0, 0], [0, np.cos(2.2), -np.sin(2.2)], [0, np.sin(2.2), np.cos(2.2)]])  # seen from above
    true = shape @ R.T + [0.05, 0.02, 0.9]
    up_cam = R @ up_shape

    def tilt_deg(P):
        Rf, _ = kabsch(shape, P)
        return float(np.degrees(np.arccos(np.clip((Rf @ up_shape) @ up_cam, -1.0, 1.0))))

    tilts_free = []
    for seed in range(5):
        rng = np.random.default_rng(seed)
        uv = cam.project(true)[0] + rng.uniform(-1, 1, (5, 2))
        uv[3] += [8, -5]
        uv[4] += [-6, 7]
        read = true + rng.normal(0, 0.004, true.shape)
        read[0] *= 1 - 0.06 / true[0, 2]
        free = place_by_pixels(shape, uv, read, cam)
        upright = place_by_pixels(shape, uv, read, cam, PixelFitParams(), up_shape, up_cam)
        tilts_free.append(tilt_deg(free))
        assert tilt_deg(upright) < 1.5
        assert np.linalg.norm(upright - true, axis=1).max() <= np.linalg.norm(free - true, axis=1).max()
    assert max(tilts_free) > 5.0


def test_the_up_axis_of_an_object_that_stood_upright_is_learnt_from_gravity(tmp_path):
    """store_up_axes on a store whose plate stood upright in each demonstration (each seen from another camera
    frame, gravity rotated with it) and whose slice lay any way up: the plate's axis, placed by its mean shape
    in each demonstration, points against gravity within 2 deg (its points 1 mm noisy); the slice has none."""
    from pipeline.store import write_store
    from scipy.spatial.transform import Rotation
    from sim_eval.robot.perception import store_shapes, store_up_axes
    from stages.shapes import kabsch

    rng = np.random.default_rng(3)
    names = json.loads((ROOT / "datasets/bread/labels.json").read_text())["point_names"]
    bread = rng.uniform(-0.05, 0.05, (6, 3))
    plate = np.array([[0, 0, 0.01], [0.1, 0, 0.01], [-0.1, 0, 0.01], [0, 0.1, 0.01], [0, -0.1, 0.01]])
    eps, gravity = {}, []
    for k in range(8):
        R_cam0_world = Rotation.random(random_state=k).as_matrix()  # the first camera frame's orientation
        tilt = Rotation.random(random_state=100 + k).as_matrix()  # the slice, any way up
        pts = np.r_[(bread @ tilt.T + [0.3, 0, 0]) @ R_cam0_world.T,
                    (plate + rng.normal(0, 0.001, plate.shape)) @ R_cam0_world.T] + [0, 0, 0.8]
        g = R_cam0_world @ [0.0, 0.0, -1.0]
        gravity.append(g)
        eps[f"ep{k:03d}"] = ({"object_points": pts.astype(np.float32), "actions": np.zeros((5, 7), np.float32),
                              "gravity": g.astype(np.float32)}, {"source_episode": f"ep{k:03d}", "augmentation": "none"})
    path = tmp_path / "dataset.zarr"
    write_store(path, eps, {"task": "bread", "content_key": "test-upright", "point_names": names})
    ups = store_up_axes(str(path), tuple(names), 5.0)
    assert set(ups) == {"plate"}
    sh = store_shapes(str(path), tuple(names))["plate"]
    for (arrays, _), g in zip(eps.values(), gravity):
        R, _ = kabsch(sh.points, arrays["object_points"][sh.indices].astype(float))
        assert np.degrees(np.arccos(np.clip((R @ ups["plate"]) @ -g, -1.0, 1.0))) < 2.0


def test_the_placement_more_points_agree_with_is_kept():
    """pixel_agreement, the count fit_to_pixels decides by: a point agrees with a placement where it projects
    within ``agree_px`` of its pixel and its reading is not more than ``agree_m`` behind it. Three of five
    readings too near (a wall in front): every point agrees with the placement by pixels, fewer with the fit
    to the readings. An object whose front (3 of its 7 points) was matched 60 px off, on the table behind it:
    the fit to the readings keeps the 4 right points and agrees with them; the placement by pixels, pulled by
    the wrong ones, agrees with no more."""
    from geometry.camera import Camera
    from sim_eval.robot.perception import PixelFitParams, pixel_agreement, place_by_pixels
    from stages.shapes import ShapeParams, _fit

    rng = np.random.default_rng(1)
    cam = Camera("pinhole", 640, 480, (500.0, 500.0, 320.0, 240.0))
    p = PixelFitParams()
    R = np.array([[1, 0, 0], [0, np.cos(1.0), -np.sin(1.0)], [0, np.sin(1.0), np.cos(1.0)]])
    readings_fit = lambda shape, read: (lambda f: shape @ f[0].T + f[1])(  # noqa: E731
        _fit(shape, read, np.ones(len(shape), bool), ShapeParams()))

    bowl = np.array([[0, 0, 0], [0.08, 0.05, -0.03], [0.08, -0.05, -0.03], [-0.1, 0.05, -0.03], [-0.1, -0.05, -0.03]])
    true = bowl @ R.T + [0.05, 0.02, 0.9]
    uv = cam.project(true)[0] + rng.uniform(-1, 1, (5, 2))
    read = true + rng.normal(0, 0.002, true.shape)
    for k, near_m in ((2, 0.06), (3, 0.08), (4, 0.10)):
        read[k] *= 1 - near_m / true[k, 2]
    by_pixels = pixel_agreement(place_by_pixels(bowl, uv, read, cam, p), uv, read, cam, p)
    assert by_pixels == 5
    assert pixel_agreement(true, uv, read, cam, p) == 5
    assert pixel_agreement(true + [0.03, 0, 0], uv, read, cam, p) == 0  # 3 cm aside: 17 px off every pixel
    nearer = true * (1 - 0.05 / true[:, 2:3])  # 5 cm nearer along the rays: the same pixels
    assert pixel_agreement(nearer, uv, read, cam, p) == 3  # the 2 right readings lie behind it, the 3 near not

    oven = np.array([[0, 0, 0], [0.3, 0, 0], [0, 0.2, 0], [0.3, 0.2, 0],  # its top
                     [0, 0, 0.2], [0.15, 0, 0.2], [0.3, 0, 0.2]])  # its front
    true = oven @ R.T + [-0.1, -0.05, 0.8]
    uv = cam.project(true)[0] + rng.uniform(-1, 1, (7, 2))
    uv[4:] += [60.0, 0.0]
    rays = cam.unproject(uv)
    read = true + rng.normal(0, 0.002, true.shape)
    read[4:] = rays[4:] / rays[4:, 2:3] * (true[4:, 2:3] + 0.15)  # the table behind, at the wrong pixels
    fitted = readings_fit(oven, read)
    assert np.max(np.linalg.norm(fitted[:4] - true[:4], axis=1)) < 0.01
    n_read = pixel_agreement(fitted, uv, read, cam, p)
    assert n_read == 4
    assert pixel_agreement(place_by_pixels(oven, uv, read, cam, p), uv, read, cam, p) <= n_read

    # an object that agrees with neither placement on 3 points is refused (CheckParams.min_agreeing)
    from sim_eval.robot.perception import CheckParams, PhonePoints, check_points

    def seen(n_pix: int, n_read: int) -> PhonePoints:
        return PhonePoints(true, [f"oven/{k}" for k in range(7)], uv, np.ones(7),
                           {"pixel_fit": {"oven": {"agree_pixels": n_pix, "agree_readings": n_read, "kept": False}}})

    T_base_cam = np.eye(4)
    T_base_cam[2, 3] = -0.6  # the points 10-40 cm over the table top, in reach
    assert check_points(seen(4, 4), T_base_cam) == []
    assert check_points(seen(2, 3), T_base_cam) == []
    assert check_points(seen(2, -1), T_base_cam) == ["oven fits its pixels nowhere (2 points agree)"]
    assert check_points(seen(2, -1), T_base_cam, p=CheckParams(min_agreeing=0)) == []
    placed_by_pair = seen(2, -1)  # one placed from a pair of its readings (PixelFitParams.pairs) is not refused
    placed_by_pair.groups["pixel_fit"]["oven"]["by_pair"] = {"pair": [0, 1], "support": 6, "contradicting": 0}
    assert check_points(placed_by_pair, T_base_cam) == []


def test_lone_objects_are_placed_apart_and_at_their_heights():
    """``place_lone``: three fruits, each labelled by its top alone. The second is matched onto the first (1 px
    away, less confident) and takes its next placement; the third is matched onto the table (0 cm over it) and,
    with the task's heights (2.5-7 cm), takes the alternative 5 cm up, though it is less confident. A lone point
    with no admissible placement keeps the matcher's; without heights the one on the table stays."""
    from sim_eval.robot.perception import LoneParams, place_lone

    T_base_cam = np.eye(4)  # the phone frame is the base frame here: z is the height over the table

    def at(u, h):  # a placement: its pixel and its point h metres over the table
        return np.array([u, 100.0]), np.array([u / 1000, 0.5, h])

    placements = {
        "lemon": [(*at(100, 0.05), 0.7, "ncc")],
        "lime": [(*at(101, 0.05), 0.5, "ncc"), (*at(300, 0.045), 0.3, "elsewhere")],
        "tangerine": [(*at(200, 0.0), 0.6, "ncc"), (*at(400, 0.05), 0.4, "elsewhere")],
        "cherry": [(*at(500, 0.20), 0.2, "ncc"), (*at(600, 0.3), 0.1, "elsewhere")],
    }
    chosen, notes = place_lone(placements, T_base_cam, LoneParams(min_height_m=0.025, max_height_m=0.07))
    assert chosen == {"lemon": 0, "lime": 1, "tangerine": 1, "cherry": 0}
    assert set(notes) == {"lime", "tangerine"} and "0.0 cm" in notes["tangerine"]
    chosen, _ = place_lone(placements, T_base_cam, LoneParams())
    assert chosen == {"lemon": 0, "lime": 1, "tangerine": 0, "cherry": 0}
    chosen, _ = place_lone(placements, T_base_cam, LoneParams(separation_px=0.5))
    assert chosen["lime"] == 0  # 1 px apart is apart at a 0.5 px separation
    lost = {**placements, "kiwi": [(np.full(2, np.nan), np.full(3, np.nan), 0.9, "not found")]}
    chosen, _ = place_lone(lost, T_base_cam, LoneParams())
    assert chosen == {"kiwi": 0, "lemon": 0, "lime": 1, "tangerine": 0, "cherry": 0}  # a group not found takes no place
    # the silhouettes' say: the lime's placement elsewhere is not a lime, its third is (taken though less confident);
    # none of the tangerine's is plausible, so the checks without it decide as before
    lime = placements["lime"] + [(*at(350, 0.04), 0.2, "elsewhere")]
    plausible = {"lime": [False, False, True], "tangerine": [False, False]}
    heights = LoneParams(min_height_m=0.025, max_height_m=0.07)
    chosen, notes = place_lone({**placements, "lime": lime}, T_base_cam, heights, plausible)
    assert chosen == {"lemon": 0, "lime": 2, "tangerine": 1, "cherry": 0} and "placement 2" in notes["lime"]


def test_a_placement_one_face_over_is_turned_back_by_its_colours():
    """``turn_about_vertical``: a ring of four differently coloured faces around a grey centre, 0.9 m from the
    camera, its points placed turned 30 deg about the vertical (one face over). The colours at the true pixels are
    the reference's: the turn back is found within a step (1 deg), and the colour distance falls. Placed right, or
    with a margin no turn can meet, nothing turns."""
    import cv2
    from scipy.spatial.transform import Rotation

    from geometry.camera import Camera
    from sim_eval.robot.perception import TurnParams, turn_about_vertical

    cam = Camera("pinhole", 640, 480, (500.0, 500.0, 320.0, 240.0))
    up_cam = np.array([0.0, -np.cos(0.6), np.sin(0.6)])  # the table's normal, the camera looking down onto it

    def turned(P, deg):  # about the vertical through the centre, P[0]
        return (P - P[0]) @ Rotation.from_rotvec(np.radians(deg) * up_cam).as_matrix().T + P[0]

    e1 = np.cross(up_cam, [1.0, 0.0, 0.0])
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(up_cam, e1)
    ring = [0.1 * (np.cos(a) * e1 + np.sin(a) * e2) for a in np.radians([30, -30, 150, 210])]
    true = np.vstack([np.zeros(3), ring]) + [0.0, 0.05, 0.9]
    colours_rgb = [(90, 90, 90), (220, 40, 40), (40, 200, 60), (50, 60, 220), (230, 200, 40)]
    rgb = np.clip(np.random.default_rng(0).normal(128, 6, (480, 640, 3)), 0, 255).astype(np.uint8)
    for (u, v), c in zip(cam.project(true)[0], colours_rgb):
        cv2.circle(rgb, (int(round(u)), int(round(v))), 6, c, -1)
    colours = np.array([np.array(c, float) / sum(c) for c in colours_rgb])

    off = turned(true, 30.0)
    deg, d0, d1 = turn_about_vertical(off, colours, rgb, cam, up_cam, TurnParams(enabled=True))
    assert abs(deg + 30.0) <= 1.0 and d1 < 0.5 * d0
    assert np.abs(turned(off, deg) - true).max() < 0.1 * np.radians(1.0) + 1e-9
    assert turn_about_vertical(true, colours, rgb, cam, up_cam, TurnParams(enabled=True))[0] == 0.0
    assert turn_about_vertical(off, colours, rgb, cam, up_cam, TurnParams(enabled=True, margin=0.0))[0] == 0.0


def _ray_cast_ellipsoid_on_table(semi: tuple[float, float, float], centre_xy: tuple[float, float]):
    """A pinhole camera 0.55 m over a textured table (z = 0 in the base frame), looking 38 deg down at an
    ellipsoid (semi-axes ``semi``, axis-aligned) resting on it, shaded by a light from one side: the RGB
    (H, W, 3) uint8, z-depth (H, W) metres with LiDAR-like noise, camera, T_base_cam and the top (3,) base."""
    from geometry.camera import Camera

    cam = Camera("pinhole", 640, 480, (461.0, 461.0, 319.5, 239.5))
    pitch = np.radians(38.0)
    R_base_cam = np.array([[0.0, -np.sin(pitch), np.cos(pitch)],  # x right (-y), z forward and down (+x)
                           [-1.0, 0.0, 0.0],
                           [0.0, -np.cos(pitch), -np.sin(pitch)]])
    T_base_cam = np.eye(4)
    T_base_cam[:3, :3], T_base_cam[:3, 3] = R_base_cam, [-0.7, 0.0, 0.55]
    u, v = np.meshgrid(np.arange(640.0), np.arange(480.0))
    rays = cam.unproject(np.stack([u, v], -1)) @ R_base_cam.T  # (H, W, 3) base
    o = T_base_cam[:3, 3]
    c = np.array([*centre_xy, semi[2]])
    s = np.asarray(semi, float)
    d, oc = rays / s, (o - c) / s  # the ellipsoid as the unit sphere
    a, b, cc = (d * d).sum(-1), 2 * (d * oc).sum(-1), oc @ oc - 1
    disc = b * b - 4 * a * cc
    t_obj = np.where(disc > 0, (-b - np.sqrt(np.maximum(disc, 0))) / (2 * a), np.inf)
    t_tab = -o[2] / rays[..., 2]
    hit_obj = t_obj < t_tab
    t = np.where(hit_obj, t_obj, t_tab)
    P = o + rays * t[..., None]
    rng = np.random.default_rng(3)
    table = np.array([150.0, 130.0, 80.0]) * (0.9 + 0.2 * rng.random((480, 640, 1)))
    n = (P - c) / s**2
    n /= np.linalg.norm(n, axis=-1, keepdims=True)
    light = np.array([0.3, 0.9, 0.6]) / np.linalg.norm([0.3, 0.9, 0.6])  # from the left of the view
    shade = np.clip(0.25 + 0.85 * (n @ light), 0.25, 1.1)[..., None]
    rgb = np.where(hit_obj[..., None], np.array([245.0, 130.0, 30.0]) * shade, table)
    rgb = np.clip(rgb + rng.normal(0, 2, rgb.shape), 0, 255).astype(np.uint8)
    z_cam = (P - o) @ R_base_cam[:, 2]
    depth = z_cam + rng.normal(0, 0.01, z_cam.shape) * z_cam**2
    return rgb, depth, cam, T_base_cam, c + [0, 0, semi[2]], hit_obj


@pytest.mark.parametrize("semi", [(0.028, 0.028, 0.024), (0.035, 0.025, 0.025)])
def test_a_lone_objects_top_is_placed_by_its_silhouette_over_the_table(semi):
    """``silhouette_top`` on a ray-cast ellipsoid (a tangerine, a lemon) resting on a table, shaded dark on one
    side, its matched outline a disc 40 % of its radius off to the side and its top read 10 mm off. Read at the
    right height, the top comes back within 1 mm of the true one (the silhouette's centroid is the centre's
    image). Read 4 mm low, the centre is sought 2 mm low on its ray: the top moves away from the camera by
    2 mm / tan(38 deg) = 2.6 mm, and keeps the height it was given. An outline on the bare table is not trusted."""
    from sim_eval.robot.silhouette import SilhouetteParams, heights, segment, silhouette_top

    rgb, depth, cam, T_base_cam, top_base, hit = _ray_cast_ellipsoid_on_table(semi, (0.0, 0.02))
    T_cam_base = se3.inv(T_base_cam)
    to_cam = lambda P: se3.apply(T_cam_base, np.asarray(P, float)[None, None])[0][0]  # noqa: E731
    to_base = lambda P: se3.apply(T_base_cam, np.asarray(P, float)[None, None])[0][0]  # noqa: E731
    centre_uv = cam.project(to_cam(top_base - [0, 0, semi[2]])[None])[0][0]
    r_px = np.sqrt(hit.sum() / np.pi)
    a = np.linspace(0, 2 * np.pi, 24, endpoint=False)
    outline = centre_uv + [0.4 * r_px, -0.2 * r_px] + r_px * np.stack([np.cos(a), np.sin(a)], 1)
    p, h = SilhouetteParams(enabled=True), heights(depth, cam, T_base_cam)
    got = {}
    for low in (0.0, 0.004):
        read = top_base + [0.008, -0.006, -low]
        out = silhouette_top(segment(rgb, outline, p, h), cam, outline, to_cam(read), T_base_cam, p)
        assert out is not None
        top_cam, uv, note = out
        got[low] = to_base(top_cam)
        assert abs(got[low][2] - read[2]) < 1e-9  # the height is the one read
        assert np.allclose(uv, cam.project(top_cam[None])[0][0]) and "silhouette" in note
    assert np.linalg.norm(got[0.0][:2] - top_base[:2]) < 0.001, (got[0.0], top_base)
    away = T_base_cam[:2, 2] / np.linalg.norm(T_base_cam[:2, 2])  # the view's direction over the table
    shift = got[0.004][:2] - got[0.0][:2]
    assert abs(shift @ away - 0.002 / np.tan(np.radians(38.0))) < 0.0005 and abs(shift @ [-away[1], away[0]]) < 0.0005
    bare = outline + [0.0, 150.0]
    assert silhouette_top(segment(rgb, bare, p, h), cam, bare, to_cam(top_base), T_base_cam, p) is None


def test_a_lone_placement_must_stand_on_the_table_in_its_references_colour():
    """``looks_like`` on the ray-cast tangerine: its outline (off to the side) passes with the reference's
    colour and fails with a lime's; an outline on the bare table finds no silhouette of its size, and a disc of
    the tangerine's colour painted on the table is found but stands on it."""
    import cv2

    from sim_eval.robot.silhouette import SilhouetteParams, heights, looks_like, segment

    semi = (0.028, 0.028, 0.024)
    rgb, depth, cam, T_base_cam, top_base, hit = _ray_cast_ellipsoid_on_table(semi, (0.0, 0.02))
    centre_uv = cam.project(se3.apply(se3.inv(T_base_cam), (top_base - [0, 0, semi[2]])[None, None])[0])[0][0]
    r_px = np.sqrt(hit.sum() / np.pi)
    a = np.linspace(0, 2 * np.pi, 24, endpoint=False)
    outline = centre_uv + [0.4 * r_px, -0.2 * r_px] + r_px * np.stack([np.cos(a), np.sin(a)], 1)
    pix = rgb[hit].astype(float)
    tangerine = (pix / pix.sum(1, keepdims=True)).mean(0)
    lime = np.array([90.0, 170.0, 50.0]) / 310.0
    p, h = SilhouetteParams(enabled=True), heights(depth, cam, T_base_cam)
    looks = lambda img, o, ref: looks_like(img, segment(img, o, p, h), o, h, ref, p)  # noqa: E731
    assert looks(rgb, outline, tangerine) == (True, "")
    ok, why = looks(rgb, outline, lime)
    assert not ok and "colour" in why
    ok, why = looks(rgb, outline + [0.0, 150.0], tangerine)
    assert not ok and "of the outline" in why, why  # the bare table: no silhouette of the outline's size
    # a tangerine-coloured disc painted on the table: its silhouette is the outline's, but it stands on the table
    painted = rgb.copy()
    cv2.circle(painted, tuple(int(v) for v in np.round(centre_uv + [0.0, 150.0])), int(round(r_px)),
               tuple(int(v) for v in rgb[hit].mean(0)), -1)
    ok, why = looks(painted, outline + [-0.4 * r_px, 150.0 + 0.2 * r_px], tangerine)
    assert not ok and "over the table" in why, why


def test_the_report_counts_the_scenes_with_a_point_far_off_and_those_refused():
    """``summarise`` and ``markdown`` on three episode records with known point errors: one within 5 cm, one
    with a point 8 cm off that was refused, one with a point 6 cm off that was sent (the benchmark's count)."""
    from sim_eval.robot.evaluate import ActorSpec, markdown, summarise
    from sim_eval.robot.rollout import EvalParams

    def ep(i, err, refused):
        return {"episode": i, "success": not refused, "reason": "r", "phase": "p", "point_error_mm": err,
                "point_error_mm_median": float(np.median(err)), "perception_failed": ["why"] if refused else [],
                "calibration": {"position_mm": 1.0, "rotation_deg": 0.1}}

    eps = [ep(0, [10.0, 20.0], False), ep(1, [30.0, 80.0], True), ep(2, [60.0, float("nan")], False)]
    r = summarise("bread", ActorSpec("policy", None), EvalParams(episodes=3), eps, "k", 1.0, 3)
    assert (r["scenes_far"], r["scenes_far_refused"]) == (2, 1)
    assert [e["point_error_mm_max"] for e in r["per_episode"]] == [20.0, 80.0, 60.0]
    md = markdown(r)
    assert "more than 5 cm off: 2 of 3 (1 of them refused" in md
    assert "| 1 | no | p | r | 55.0 | 80.0 |" in md


def test_a_lone_object_is_sought_where_something_stands_on_the_table_in_its_colour():
    """``colour_blobs`` on the ray-cast tangerine, with a tangerine-coloured disc of its size painted on the
    table: the one region found is the standing tangerine, its outline about its silhouette; none
    where the expected area is 5 times its own, none in a lemon's colour."""
    import cv2

    from sim_eval.robot.silhouette import SilhouetteParams, colour_blobs, heights, outline_area

    semi = (0.028, 0.028, 0.024)
    rgb, depth, cam, T_base_cam, top_base, hit = _ray_cast_ellipsoid_on_table(semi, (0.0, 0.02))
    h = heights(depth, cam, T_base_cam)
    pix = rgb[hit].astype(float)
    tangerine = (pix / pix.sum(1, keepdims=True)).mean(0)
    v, u = np.nonzero(hit)
    centroid = np.array([u.mean(), v.mean()])
    area = float(hit.sum())
    img = rgb.copy()
    r_px = int(round(np.sqrt(area / np.pi)))
    cv2.circle(img, (int(centroid[0]), int(centroid[1]) + 150), r_px, tuple(int(c) for c in pix.mean(0)), -1)
    p = SilhouetteParams(enabled=True, blobs=True)
    found = colour_blobs(img, h, tangerine, area, p)
    assert len(found) == 1
    inside = cv2.pointPolygonTest(found[0].astype(np.float32), tuple(float(x) for x in centroid), True)
    assert inside > 0.5 * r_px, inside  # the outline is the standing tangerine's, around its centre
    assert abs(outline_area(found[0]) / area - 1) < 0.25
    assert colour_blobs(img, h, tangerine, 5.0 * area, p) == []  # a region 5x smaller than expected
    lemon = np.array([240.0, 215.0, 50.0]) / 505.0
    assert colour_blobs(img, h, lemon, area, p) == []


def test_a_lone_silhouette_does_not_depend_on_what_drew_from_opencvs_rng_before(monkeypatch):
    """GrabCut's k-means start draws from OpenCV's thread RNG, which an evaluation worker shares across its
    episodes. On a rendered fruit scene (`dev` 16) each lone object's silhouette is segmented again after other
    draws from that RNG: the same pixels every time (without the seed, the lime's moved by 1-11 px of its ~450)."""
    import cv2

    import sim_eval.robot.perception as perception
    from benchmarks.perception import lone_task
    from sim_eval.robot.evaluate import task_params
    from sim_eval.robot.rollout import Controller, first_observation, make_scene

    task = lone_task(ROOT)
    labels = ROOT / "datasets" / task / "labels.json"
    p = dataclasses.replace(task_params(ROOT, task, ["eval.lone.silhouette.enabled=true"]), split="dev")
    seen = []
    real = perception.segment

    def spy(rgb, outline, sp, height_m=None):  # each segmentation of the observation, kept to do again
        seen.append((rgb, outline, sp, height_m))
        return real(rgb, outline, sp, height_m)

    monkeypatch.setattr(perception, "segment", spy)
    scene = make_scene(task, 16, p)
    first_observation(scene, Controller(scene, p.control), p, labels)
    assert seen
    for rgb, outline, sp, height_m in seen:
        segs = []
        for draw in (10, 100, 1000):
            cv2.randn(np.zeros((draw, draw)), 0, 1)
            segs.append(real(rgb, outline, sp, height_m))
        assert all((g is None) == (segs[0] is None) for g in segs)
        assert all(g is None or (g[1:] == segs[0][1:] and np.array_equal(g[0], segs[0][0])) for g in segs[1:])


def _box_depth(cam, T_cam_box: np.ndarray, half: np.ndarray, table_n: np.ndarray, table_d: float,
               with_box: bool = True) -> np.ndarray:
    """A ray-cast depth map (H, W; z along the optical axis) of an upright box (half sizes ``half``, its frame
    ``T_cam_box``) standing on the table plane n . x = d (phone frame)."""
    u, v = np.meshgrid(np.arange(cam.width) + 0.5, np.arange(cam.height) + 0.5)
    rays = cam.unproject(np.stack([u, v], -1).reshape(-1, 2))
    with np.errstate(divide="ignore", invalid="ignore"):
        t_table = table_d / (rays @ table_n)
        t = np.where(t_table > 0, t_table, np.inf)
        if with_box:
            R, c = T_cam_box[:3, :3], T_cam_box[:3, 3]
            o, d = R.T @ -c, rays @ R  # the rays in the box's frame (from the camera's centre)
            lo, hi = (-half - o) / d, (half - o) / d
            t_near = np.minimum(lo, hi).max(1)
            t_far = np.maximum(lo, hi).min(1)
            t = np.where((t_near <= t_far) & (t_near > 0), np.minimum(t, t_near), t)
    return (t * rays[:, 2]).reshape(cam.height, cam.width)


def _oblique_box():
    """An upright box (an oven, 32 x 40 x 26 cm, turned 25 deg) on a table that the phone sees 50 deg down: the camera,
    R_cam_world (3, 3), T_cam_box (4, 4), its nine points in its frame and in the phone's (9, 3), and the ray-cast
    depth (H, W) with it and of the empty table. The front faces the phone (-y in the box's frame), the points inset
    on the visible faces."""
    from geometry.camera import Camera

    cam = Camera("pinhole", 320, 240, (250.0, 250.0, 160.0, 120.0))
    tilt = np.radians(50.0)
    R_cam_world = np.array([[1, 0, 0], [0, -np.sin(tilt), -np.cos(tilt)], [0, np.cos(tilt), -np.sin(tilt)]])
    up_cam = R_cam_world @ [0.0, 0.0, 1.0]
    table_point = np.array([0.0, 0.0, 1.0])  # a point of the table, phone frame
    half = np.array([0.16, 0.20, 0.13])
    yaw = np.radians(25.0)
    R_world_box = np.array([[np.cos(yaw), -np.sin(yaw), 0], [np.sin(yaw), np.cos(yaw), 0], [0, 0, 1]])
    T_cam_box = np.eye(4)
    T_cam_box[:3, :3] = R_cam_world @ R_world_box
    T_cam_box[:3, 3] = table_point + half[2] * up_cam
    shape = np.array([[-0.14, -0.18, 0.13], [0.14, -0.18, 0.13], [-0.14, 0.18, 0.13], [0.14, 0.18, 0.13],
                      [0.0, 0.0, 0.13], [-0.12, -0.20, 0.0], [0.12, -0.20, 0.0], [-0.12, -0.20, 0.08],
                      [0.12, -0.20, -0.08]])
    true = shape @ T_cam_box[:3, :3].T + T_cam_box[:3, 3]
    d = float(up_cam @ table_point)
    return (cam, R_cam_world, T_cam_box, shape, true, _box_depth(cam, T_cam_box, half, up_cam, d),
            _box_depth(cam, T_cam_box, half, up_cam, d, with_box=False))


def test_an_upright_object_is_placed_from_the_one_pair_of_its_readings_the_depth_supports():
    """An upright box (an oven, 32 x 40 x 26 cm) on a table seen obliquely, ray-cast depth. Two of its nine
    points read right (its top's front corners), the other seven matched elsewhere. Placed upright from each
    pair of readings, the right pair's placement is the truth (within 1 mm) and the depth supports it; the
    placements from wrong pairs are not kept. On the empty table's depth every placement floats in front of
    the table and none is kept. From exact readings the placement is exact, whatever the yaw."""
    from sim_eval.robot.perception import PixelFitParams, best_upright_pair, place_upright_by_pair

    cam, R_cam_world, T_cam_box, shape, true, depth, empty = _oblique_box()
    up_cam = R_cam_world @ [0.0, 0.0, 1.0]
    assert np.isfinite(depth).all()

    up_shape = np.array([0.0, 0.0, 1.0])
    for j, y in enumerate(np.radians([-170.0, -30.0, 0.0, 90.0])):
        Rz = np.array([[np.cos(y), -np.sin(y), 0], [np.sin(y), np.cos(y), 0], [0, 0, 1]])
        moved = (shape @ Rz.T) @ T_cam_box[:3, :3].T + T_cam_box[:3, 3] + [0.01 * j, 0, 0]
        assert np.allclose(place_upright_by_pair(shape, 1, 6, moved[1], moved[6], up_shape, up_cam), moved, atol=1e-9)

    rng = np.random.default_rng(3)
    read = true + rng.normal(0, 0.0005, true.shape)
    read[2:] = true[2:] * (1.0 + rng.uniform(0.3, 0.8, (7, 1)))  # matched on the wall behind, further along
    p = PixelFitParams(pairs=True)
    found = best_upright_pair(shape, read, depth, cam, up_shape, up_cam, p)
    assert found is not None
    P, note = found
    assert note["pair"] == [0, 1]
    assert note["support"] >= p.pair_min_support and note["contradicting"] <= p.pair_max_contradicting
    assert np.max(np.linalg.norm(P - true, axis=1)) < 0.005

    assert best_upright_pair(shape, read, empty, cam, up_shape, up_cam, p) is None
    read_wrong = read.copy()
    read_wrong[:2] = true[:2] * 1.4  # no pair reads right: the placements from any pair float or sink
    assert best_upright_pair(shape, read_wrong, depth, cam, up_shape, up_cam, p) is None


def test_an_upright_object_is_placed_where_most_of_its_scattered_readings_agree():
    """The ray-cast box of the pair test, five of its nine readings 2.5 cm off the truth each way (the pairs' lengths
    then off by up to 5 cm) and four matched elsewhere. The consensus placement (each pair's upright placement refitted
    on the readings within 4 cm of it) takes the five as its inliers; their points lie within 2.5 cm of the truth and
    every point within 5 cm (the five are all at its front: the yaw takes their scatter), the depth supporting it; with three right readings, or on the empty table's depth, nothing is placed. ``upright_fit`` is
    exact on exact readings at any yaw."""
    from sim_eval.robot.perception import PixelFitParams, consensus_upright, upright_fit

    cam, R_cam_world, T_cam_box, shape, true, depth, empty = _oblique_box()
    up_cam = R_cam_world @ [0.0, 0.0, 1.0]
    up_shape = np.array([0.0, 0.0, 1.0])

    shape_up = shape @ R_cam_world.T  # the box's frame is upright in the world: its shape stood up in the phone frame
    for y in np.radians([-120.0, 0.0, 40.0]):
        Rz = np.array([[np.cos(y), -np.sin(y), 0], [np.sin(y), np.cos(y), 0], [0, 0, 1]])
        moved = (shape @ Rz.T) @ R_cam_world.T + [0.1, -0.05, 0.9]
        assert np.allclose(upright_fit(shape_up, moved, np.arange(9), up_cam), moved, atol=1e-9)

    rng = np.random.default_rng(5)
    right = [0, 1, 5, 6, 7]
    offsets = rng.normal(size=(5, 3))
    read = true * (1.0 + rng.uniform(0.3, 0.8, (9, 1)))  # matched on the wall behind, further along
    read[right] = true[right] + 0.025 * offsets / np.linalg.norm(offsets, axis=1, keepdims=True)
    p = PixelFitParams(pairs=True, consensus=True)
    found = consensus_upright(shape, read, depth, cam, up_shape, up_cam, p)
    assert found is not None
    P, note = found
    assert sorted(note["inliers"]) == right, note
    assert note["support"] >= p.consensus_min_support and note["contradicting"] <= p.pair_max_contradicting
    err = np.linalg.norm(P - true, axis=1)
    assert err[right].max() < 0.025 and err.max() < 0.05, err  # the far side turned by the front's scatter

    three = read.copy()
    three[[6, 7]] = true[[6, 7]] * 1.5
    assert consensus_upright(shape, three, depth, cam, up_shape, up_cam, p) is None
    assert consensus_upright(shape, read, empty, cam, up_shape, up_cam, p) is None
