"""One evaluation episode on the simulated Franka (the paper's Algorithm 1).

1. A new scene from an evaluation seed (disjoint from every recording seed): the task's objects at new poses.
2. The robot at its start pose (the TCP where every demonstration's hand starts, ~30 cm above the near middle
   of the workspace); one phone RGB-D frame; ``T_base_phone`` from the ArUco tags.
3. The object points in the phone frame: the expert labels carried onto the frame by the stages'
   correspondence component and unprojected with depth (``points=privileged``: the true keypoints).
4. The actor runs closed-loop at the control rate for the task's horizon; then the scene settles and the
   task's success predicate is read.

The actors are ``sim_eval.robot.actors``'; the task module supplies the horizon, the grasp, the moved object
and the failure phases.
"""
from __future__ import annotations

import dataclasses
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from geometry import se3

from sim_eval.tasks import get_task

from .actors import Observation
from .control import ControlParams, Controller, rest_fingertips, tcp_from_action
from .perception import (CheckParams, LoneParams, PhonePoints, PixelFitParams, PlacementParams, TurnParams,
                         check_points, complete_points, correspondence_points, fit_to_pixels, privileged_points,
                         render_phone, turn_by_colour)
from .phone import calibrate
from .scene import TAG_SIZE_M, RobotScene, SceneConfig, tag_poses_base

# evaluation seeds are drawn from their own SeedSequence domains, one per split, disjoint from the recordings'
SPLIT_DOMAINS = {"dev": 0xE7A1, "test": 0x7E57}
SPLIT_EPISODES = {"dev": 15, "test": 30}


@dataclass(frozen=True)
class EvalParams:
    split: str = "test"  # dev: study and tune on it; test: report it (a disjoint seed domain), never tune on it
    episodes: int = 0  # 0: the split's default (SPLIT_EPISODES)
    seed: int = 0
    horizon_steps: int = 0  # 0: the task's default (Task.horizon_steps)
    settle_s: float = 1.0
    table_height: float = 0.0  # 0: drawn from the task's table heights
    object_shift: tuple[float, float] = (0.0, 0.0)  # every object moved by (dx, dy) metres
    points: str = "correspondence"  # correspondence | mono_depth | privileged
    instances: str = "standard"  # standard | novel: objects whose looks and sizes no demonstration had
    shapes: bool = True  # put back unplaced or disagreeing points by each object's mean shape (stages.shapes)
    check: CheckParams = field(default_factory=CheckParams)  # refuse points that cannot be right (perception failed)
    placement: PlacementParams = field(default_factory=PlacementParams)  # a placement that fits its shape (depth)
    pixel_fit: PixelFitParams = field(default_factory=PixelFitParams)  # each object's shape placed by its pixels
    lone: LoneParams = field(default_factory=LoneParams)  # objects one point labels each: apart, at their heights
    turn: TurnParams = field(default_factory=TurnParams)  # an upright object turned about the vertical by its colours
    video_episodes: int = 3  # the first N episodes get an mp4
    video_width: int = 320
    scene: SceneConfig = field(default_factory=SceneConfig)
    control: ControlParams = field(default_factory=ControlParams)


def episodes_of(p: EvalParams) -> int:
    if p.split not in SPLIT_DOMAINS:
        raise ValueError(f"eval.split must be one of {sorted(SPLIT_DOMAINS)}, got {p.split!r}")
    return p.episodes or SPLIT_EPISODES[p.split]


def eval_rng(split: str, seed: int, task: str, index: int) -> np.random.Generator:
    if split not in SPLIT_DOMAINS:
        raise ValueError(f"eval.split must be one of {sorted(SPLIT_DOMAINS)}, got {split!r}")
    return np.random.default_rng(np.random.SeedSequence([SPLIT_DOMAINS[split], seed, sum(map(ord, task)), index]))


def vary_scene(cfg: SceneConfig, rng: np.random.Generator) -> SceneConfig:
    """This scene's conditions, drawn as the recordings' are: lighting, 2-4 distractors, and the phone's pose
    jittered (``phone_jitter_m`` per axis on its eye and on the point it looks at: a few cm, a few deg)."""
    if not cfg.vary:
        return cfg
    d = np.array([rng.uniform(-0.6, 0.6), rng.uniform(-0.6, 0.6), -1.0])
    j = rng.normal(0, cfg.phone_jitter_m, (2, 3))
    return dataclasses.replace(cfg, light_dir=tuple(d / np.linalg.norm(d)), light_diffuse=float(rng.uniform(0.45, 0.85)),
                               n_distractors=int(rng.integers(2, 5)), phone_eye=tuple(np.add(cfg.phone_eye, j[0])),
                               phone_target=tuple(np.add(cfg.phone_target, j[1])))


def make_scene(task_name: str, index: int, p: EvalParams, layout=None) -> RobotScene:
    """The evaluation scene ``index`` of ``p.split`` (``layout``: these object poses instead of the seed's)."""
    task = get_task(task_name)
    rng = eval_rng(p.split, p.seed, task_name, index)
    h = p.table_height or float(rng.choice(task.table_heights))
    drawn = task.sample_layout(rng, h)
    if layout is None:
        layout = drawn
        if any(p.object_shift):
            for T in layout.poses.values():
                T[:2, 3] += p.object_shift
    seed = int(rng.integers(1 << 30))
    cfg = vary_scene(p.scene, rng)
    if p.instances == "novel":
        from .instances import novel_instance

        task = novel_instance(task, rng)
    elif p.instances != "standard":
        raise ValueError(f"eval.instances must be standard or novel, got {p.instances!r}")
    return RobotScene.build(task, layout, cfg, seed)


def start_pose(scene: RobotScene, ctrl: Controller) -> np.ndarray:
    """Move the robot to the start (the TCP at the mean demonstration start); the start action (7,), world."""
    from .franka import HOME

    thumb, index = rest_fingertips(scene.layout.table_height)
    a_world = np.concatenate([thumb, index, [-1.0]])
    tips_b = se3.apply(se3.inv(scene.T_world_base), np.stack([thumb, index])[None])[0]
    T_b, _ = tcp_from_action(np.concatenate([tips_b[0], tips_b[1], [-1.0]]), scene.task.grasp, None, 0.0)
    q = np.array(HOME)
    for _ in range(10):  # a large reorientation from home takes more than one control step's iterations
        q, err = ctrl.ik.solve(scene.T_world_base @ T_b, q)
        if err < 1e-3:
            break
    if err > 0.005:
        raise RuntimeError(f"the start pose is out of reach (IK error {1000 * err:.1f} mm)")
    scene.reset(q)
    ctrl.q_cmd = q.copy()
    return a_world


def observe(scene: RobotScene, a_world: np.ndarray, p: EvalParams, labels_file: Path) -> Observation:
    from .phone import sensor_images

    rgb, depth = sensor_images(*render_phone(scene), scene.cfg.phone, np.random.default_rng([scene.seed, 0xD47]))
    cam = scene.cfg.phone.camera()
    T_base_cam = calibrate(rgb, cam, tag_poses_base(scene.task.name, scene.layout.table_height), TAG_SIZE_M)
    T_world_cam = scene.T_world_base @ T_base_cam
    tips_cam = se3.apply(se3.inv(T_world_cam), np.stack([a_world[:3], a_world[3:6]])[None])[0]
    start_cam = np.concatenate([tips_cam[0], tips_cam[1], a_world[6:]])
    prompt = scene.task.prompt(scene.layout)
    if p.points == "privileged":
        from stages.labels import Labels, ordered_names

        labels = Labels.load(labels_file)
        _, names = ordered_names(labels, prompt)
        pts = PhonePoints(privileged_points(scene, T_world_cam, names), names, np.zeros((len(names), 2)),
                          np.ones(len(names)), {})
    elif p.points == "correspondence":
        pts = correspondence_points(rgb, depth, cam, labels_file, prompt, T_base_cam=T_base_cam,
                                    store_path=labels_file.parent / "dataset.zarr" if p.shapes else None,
                                    placement=p.placement, lone_params=p.lone)
    elif p.points == "mono_depth":
        from .perception import mono_depth_points
        from geometry.aruco import tag_corners

        T_cam_base = se3.inv(T_base_cam)
        tags = [se3.apply(T_cam_base, tag_corners(T, TAG_SIZE_M)[None])[0]
                for T in tag_poses_base(scene.task.name, scene.layout.table_height).values()]
        pts = mono_depth_points(rgb, depth, cam, labels_file, prompt, tags, scene.seed)
    else:
        raise ValueError(f"eval points must be correspondence, mono_depth or privileged, got {p.points!r}")
    if p.shapes and p.points != "privileged":
        if p.points == "correspondence":  # fit_to_pixels returns pts as they are where it is off
            pts = fit_to_pixels(pts, cam, labels_file.parent / "dataset.zarr", p.pixel_fit, T_base_cam, depth)
        pts = complete_points(pts, labels_file.parent / "dataset.zarr")
        if p.points == "correspondence":
            pts = turn_by_colour(pts, rgb, cam, labels_file, prompt, labels_file.parent / "dataset.zarr", T_base_cam,
                                 p.turn)
    if p.check.enabled and p.points != "privileged":
        pts.groups["perception_failed"] = check_points(pts, T_base_cam, 0.0, p.check)
    return Observation(rgb, depth, T_base_cam, scene.T_world_base, pts, start_cam, scene.T_world_tcp())


def first_observation(scene: RobotScene, ctrl: Controller, p: EvalParams, labels_file: Path
                      ) -> tuple[np.ndarray, Observation]:
    """The robot moved to its start (``start_pose``), the scene left to settle 0.3 s, then the phone's
    observation: the start action (7,), world, and what the episode's policy is given."""
    a_world = start_pose(scene, ctrl)
    for _ in range(int(0.3 / scene.model.opt.timestep)):
        scene.step()
    return a_world, observe(scene, a_world, p, labels_file)


def run_episode(task_name: str, index: int, p: EvalParams, actor_factory, labels_file: Path,
                video_path: Path | None = None, layout=None) -> dict:
    """One episode -> a result dict (success, reason, figures). ``actor_factory(scene) -> actor``;
    ``layout``: this scene instead of the evaluation seed's (the replay check)."""
    import mujoco

    t0 = time.perf_counter()
    scene = make_scene(task_name, index, p, layout)
    ctrl = Controller(scene, p.control)
    a_world, obs = first_observation(scene, ctrl, p, labels_file)
    T_world_cam_true = scene.T_world_phone
    T_world_cam_est = scene.T_world_base @ obs.T_base_cam
    calib = {"position_mm": 1000 * float(np.linalg.norm(T_world_cam_est[:3, 3] - T_world_cam_true[:3, 3])),
             "rotation_deg": se3.rot_angle_deg(T_world_cam_est[:3, :3].T @ T_world_cam_true[:3, :3])}
    true_pts = privileged_points(scene, T_world_cam_true, obs.points.names)
    point_err = 1000 * np.linalg.norm(obs.points.points_cam - true_pts, axis=1)
    actor = actor_factory(scene)
    failed = (obs.points.groups.get("perception_failed") or []) if getattr(actor, "uses_points", False) else []
    if failed:  # an actor that goes by the points is not sent where they cannot be: the arm stays at its start
        from .actors import NoopActor

        actor = NoopActor(scene, p.control.control_hz)
    actor.reset(obs)
    horizon = p.horizon_steps or (actor.horizon() if hasattr(actor, "horizon") else scene.task.horizon_steps)
    frames = []
    renderer = None
    if video_path is not None:
        vw = p.video_width
        vh = int(round(vw * p.scene.phone.height / p.scene.phone.width))
        renderer = mujoco.Renderer(scene.model, vh, vw)
    ik_err, t_ctrl = [], 0.0
    tcp_path, cmd_path, closed_path, object_path = [], [], [], []
    moved = scene.task.moved_object(scene.layout)
    moved_id = scene.model.body(moved).id if moved else -1
    z0 = float(scene.data.xpos[moved_id, 2]) if moved else 0.0
    rise, ever_closed = 0.0, False
    joint_max = {j: 0.0 for j in scene.task.joint_names()}
    first_grasp = None  # the command and the moved object where the gripper first closes
    for step in range(horizon):
        tc = time.perf_counter()
        if hasattr(actor, "observe"):
            actor.observe(scene.T_world_tcp())
        if getattr(actor, "finished", lambda: False)():
            break
        T_cmd, closed = actor.act()
        if not np.all(np.isfinite(T_cmd)):
            break
        if closed and first_grasp is None:
            first_grasp = {"step": step, "T_world_tcp_command": np.asarray(T_cmd).tolist()}
            if moved:
                first_grasp["T_world_object"] = se3.make_T(scene.data.xmat[moved_id].reshape(3, 3),
                                                           scene.data.xpos[moved_id]).tolist()
        ctrl.step(T_cmd, closed)
        t_ctrl += time.perf_counter() - tc
        ik_err.append(ctrl.ik_error_m)
        ever_closed |= bool(closed)
        if moved:
            rise = max(rise, float(scene.data.xpos[moved_id, 2]) - z0)
        for j, a in scene.joint_angles().items():
            joint_max[j] = max(joint_max[j], a)
        tcp_path.append(scene.T_world_tcp()[:3, 3].tolist())
        closed_path.append(bool(closed))
        cmd_path.append(np.asarray(T_cmd)[:3, 3].tolist())
        if moved:
            object_path.append(scene.data.xpos[moved_id].tolist())
        if renderer is not None:
            renderer.update_scene(scene.data, camera="phone")
            frames.append(renderer.render().copy())
    for _ in range(int(p.settle_s / scene.model.opt.timestep)):
        scene.step()
    ok, reason = scene.success(gripper_closed=ctrl.closed)
    if failed:
        phase = "perception failed (the arm stayed still)"
    elif ok:
        phase = "success"
    elif ctrl.closed:
        phase = "held, never released"
    elif scene.robot_contacts():
        phase = "released, the robot still touches it"
    else:
        phase = scene.task.failure_phase(ever_closed, rise, joint_max)
    if renderer is not None:
        renderer.update_scene(scene.data, camera="phone")
        frames.append(renderer.render().copy())
        renderer.close()
        _write_video(video_path, frames, p.control.control_hz)
    return {"task": task_name, "episode": index, "success": bool(ok), "reason": reason, "phase": phase,
            "object_rise_cm": 100 * rise if moved else None,
            "joint_max_deg": {j: float(np.degrees(a)) for j, a in joint_max.items()} or None,
            "actor": getattr(actor, "name", type(actor).__name__), "steps": len(ik_err),
            "control_steps_per_s": len(ik_err) / max(t_ctrl, 1e-9), "wall_s": time.perf_counter() - t0,
            "ik_error_mm_p95": float(np.percentile(1000 * np.array(ik_err), 95)) if ik_err else None,
            "calibration": calib, "point_error_mm": point_err.tolist(),
            "point_error_mm_median": float(np.nanmedian(point_err)),
            "points_cam": obs.points.points_cam.tolist(), "point_names": obs.points.names,
            "points_replaced": obs.points.groups.get("shapes", {}).get("replaced", []),
            # per group: how it was matched, its confidence, its placement's agreement with the object's shape and,
            # where the phone took an alternative, why (perception.choose_placements); per object, how many of its
            # points agreed with its placement by pixels and with the fit to its readings (perception.fit_to_pixels)
            "groups": {g: d for g, d in obs.points.groups.items() if isinstance(d, dict) and ("how" in d or g == "pixel_fit")},
            "perception_failed": failed,
            "table_height": scene.layout.table_height, "target": scene.layout.target, "split": p.split,
            "video": str(video_path) if video_path is not None else None, "tcp_path": tcp_path, "tcp_command_path": cmd_path,
            "gripper_closed_path": closed_path, "object_path": object_path or None, "first_grasp": first_grasp}


def _write_video(path: Path, frames: list[np.ndarray], fps: float) -> None:
    import imageio.v2 as imageio

    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.stem + ".tmp.mp4")
    with imageio.get_writer(tmp, fps=fps, codec="libx264", quality=7, macro_block_size=8) as w:
        for f in frames:
            w.append_data(f)
    tmp.replace(path)
