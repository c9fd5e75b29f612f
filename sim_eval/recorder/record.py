"""Record simulated Aria demonstrations: ``egozero record --task bread --episodes N [--seed S]``.

Each recording is content-addressed by (task, episode seed, parameters, the shared simulator's code and the
task module's code: ``simulator_fingerprint``) under
``recordings/<task>/.store/<key>/`` and linked as ``recordings/<task>/ep<NNNN>``; a finished recording is
never redone, and a recording is moved into place only once completely written.
"""
from __future__ import annotations

import argparse
import dataclasses
import json
import os
import shutil
import time
import uuid
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

from geometry.camera import Camera, fisheye624
from geometry.hands import OPENPOSE_BONES, palm_centre
from geometry.se3 import apply, inv, make_T
from pipeline.hashing import code_fingerprint, hash_parts
from sim_eval.tasks import get_task, task_module
from sim_eval.tasks.base import Layout, Task, WorldState

from .aria_io import FrameWriter, write_hand_tracking, write_online_calibration, write_trajectory
from .demo import Demonstrator, Head
from .mono_depth import MonoSidecarParams, place_tags, sidecar_frames, write_sidecar
from .scene import TAG_GROUP, bone_poses, build_record_xml, sample_scene
from .sensors import hand_model_output, mps_hand_tracking, slam_trajectory, visible

# A fixed simulated device: the RGB camera relative to the left SLAM camera (device frame).
T_DEVICE_RGB = make_T(Rotation.from_euler("xyz", [-4.0, 21.0, 3.0], degrees=True).as_matrix(), [-0.0045, -0.0116, -0.0046])
# Fisheye624 distortion of the simulated RGB sensor (k0..k5, p0, p1, s0..s3): plausible, non-zero.
DISTORTION = (0.025, -0.012, 0.004, -0.0008, 0.0, 0.0, 4e-4, -3e-4, -6e-4, 2e-4, 3e-4, -1e-4)


@dataclass(frozen=True)
class RecordParams:
    width: int = 512  # square RGB image; Aria's full resolution is 1408
    fps: float = 15.0
    render_half_fov_deg: float = 56.0  # pinhole rendered then remapped to the fisheye; beyond it: black
    # the pinhole render's multisamples (MuJoCo's default is 4): after the remap onto the smaller fisheye image
    # 4 and 0 differ by 0.08 grey levels on average, and 0 renders in about half the CPU time (docs/benchmarks.md)
    render_samples: int = 0
    slam_hz: float = 200.0
    hand_hz: float = 30.0
    calib_hz: float = 1.0
    demos_per_recording: int = 1
    jpeg_quality: int = 95
    time_offset_ms: float = 4.3  # TimeOffsetSec_Device_Camera of the RGB camera
    # error model (README: "Simulated sensor errors")
    slam_pos_sigma_m: float = 0.001
    slam_rot_sigma_deg: float = 0.1
    mps_bias_sigma_m: float = 0.008
    mps_frame_sigma_m: float = 0.003
    mps_normal_sigma_deg: float = 3.0
    hm_shape_sigma_m: float = 0.005
    hm_depth_sigma_m: float = 0.08
    hm_lateral_sigma_m: float = 0.02
    hm_rot_sigma_deg: float = 10.0
    hm_missing_fraction: float = 0.05
    hm_correlation_s: float = 0.0  # the hand model's per-frame errors: 0 independent, else AR(1) with this time constant


def rgb_camera(p: RecordParams) -> Camera:
    f = 610.0 * p.width / 1408.0
    c = (p.width - 1) / 2.0
    return fisheye624([f, c + 0.7 * p.width / 512, c - 0.4 * p.width / 512, *DISTORTION], p.width, p.width, 80.0)


class FisheyeRemap:
    """Maps a wide pinhole render onto the Aria fisheye image (cv2.remap with precomputed maps)."""

    def __init__(self, cam: Camera, half_fov_deg: float):
        import cv2

        self.cv2 = cv2
        f = cam.params[0]
        self.size = int(np.ceil(2 * f * np.tan(np.radians(half_fov_deg)) / 2) * 2)
        self.f_pin = f
        self.fovy = float(np.degrees(2 * np.arctan(self.size / 2 / self.f_pin)))
        uu, vv = np.meshgrid(np.arange(cam.width, dtype=float), np.arange(cam.height, dtype=float))
        rays = cam.unproject(np.stack([uu, vv], -1))
        theta = np.degrees(np.arccos(np.clip(rays[..., 2], -1, 1)))
        c = self.size / 2 - 0.5
        with np.errstate(divide="ignore", invalid="ignore"):
            mx = self.f_pin * rays[..., 0] / rays[..., 2] + c
            my = self.f_pin * rays[..., 1] / rays[..., 2] + c
        bad = (theta > half_fov_deg) | ~np.isfinite(mx) | ~np.isfinite(my)
        mx[bad], my[bad] = -10, -10
        self.mx, self.my = mx.astype(np.float32), my.astype(np.float32)

    def __call__(self, img: np.ndarray) -> np.ndarray:
        return self.cv2.remap(img, self.mx, self.my, self.cv2.INTER_LINEAR, borderMode=self.cv2.BORDER_CONSTANT)


@lru_cache(maxsize=4)
def fisheye_remap(width: int, half_fov_deg: float) -> FisheyeRemap:
    """The remap of the simulated RGB camera at ``width`` (``rgb_camera``), built once per process."""
    return FisheyeRemap(rgb_camera(RecordParams(width=width)), half_fov_deg)


class _Mocap:
    """A model's mocap bodies by name, looked up once; ``set`` places one from a (4, 4) pose."""

    def __init__(self, model, data):
        import mujoco

        self.model, self.data = model, data
        self.body = {model.body(b).name: b for b in range(model.nbody)}
        self.mid = {n: int(model.body_mocapid[b]) for n, b in self.body.items() if model.body_mocapid[b] >= 0}
        self.bone_geom = [int(model.body_geomadr[self.body[f"bone{k}"]]) for k in range(len(OPENPOSE_BONES))]
        self.mujoco = mujoco

    def set(self, name: str, T: np.ndarray) -> None:
        mid = self.mid[name]
        self.data.mocap_pos[mid] = T[:3, 3]
        self.mujoco.mju_mat2Quat(self.data.mocap_quat[mid], np.ascontiguousarray(T[:3, :3]).reshape(9))


def _hidden_hand(kp: np.ndarray) -> np.ndarray:
    return kp + np.array([0.0, 0.0, -5.0])  # under the floor, out of every view


class _Demo:
    """One demonstration inside a recording, with its own scene layout and time span."""

    def __init__(self, task: Task, rng: np.random.Generator, t_start: float):
        h = float(rng.choice(task.table_heights))
        self.layout: Layout = task.sample_layout(rng, h)
        self.demo = Demonstrator(task, self.layout, rng, start_delay=float(rng.uniform(0.4, 0.8)))
        self.head = Head(self.layout, self.demo, rng)
        self.t0 = t_start
        self.t1 = t_start + self.demo.duration


def record_episode(task_name: str, seed: int, params: RecordParams, out: Path) -> dict:
    """Render one recording into ``out`` (created). Returns its summary."""
    import mujoco

    task = get_task(task_name)
    rng = np.random.default_rng(seed)
    cam = rgb_camera(params)
    remap = fisheye_remap(params.width, params.render_half_fov_deg)
    gap = 2.0  # hand out of view between demonstrations
    demos, t = [], 0.0
    for _ in range(params.demos_per_recording):
        demos.append(_Demo(task, rng, t))
        t = demos[-1].t1 + gap
    total = demos[-1].t1
    scene = sample_scene(rng)

    def which(t: float) -> int:
        for i, d in enumerate(demos):
            if t < d.t1 + gap / 2:
                return i
        return len(demos) - 1

    def head_Ts(ts: np.ndarray) -> np.ndarray:
        """The true RGB camera poses T_world_cam (N, 4, 4) at the recording times ``ts`` (N,)."""
        ts = np.asarray(ts, float)
        idx = np.array([which(t) for t in ts])
        out = np.empty((len(ts), 4, 4))
        for i, d in enumerate(demos):
            sel = idx == i
            if sel.any():
                out[sel] = d.head.T_world_cams(np.clip(ts[sel] - d.t0, 0.0, d.demo.duration))
        return out

    def hand_state(t: float):
        i = which(t)
        d = demos[i]
        tl = t - d.t0
        st = d.demo.state(float(np.clip(tl, 0.0, d.demo.duration)))
        present = 0.0 <= tl <= d.demo.duration
        return i, st, present

    t_dev0 = 12.0 + rng.uniform(0, 5)  # device clock at the start of the recording (s)
    utc_offset_ns = 1_700_000_000_000_000_000
    offset = params.time_offset_ms * 1e-3
    # ---------------------------------------------------------------- SLAM trajectory (noisy)
    t_slam = np.arange(0.0, total + 1e-9, 1.0 / params.slam_hz)
    T_wd_true, T_wd = slam_trajectory(rng, head_Ts(t_slam), T_DEVICE_RGB, params)
    t_slam_us = np.round((t_dev0 + t_slam) * 1e6).astype(np.int64)
    out.mkdir(parents=True)
    write_trajectory(out / "mps/slam/closed_loop_trajectory.csv", t_slam_us, T_wd, utc_offset_ns)
    t_cal = np.arange(0.0, total + 1e-9, 1.0 / params.calib_hz)
    write_online_calibration(out / "mps/slam/online_calibration.jsonl", np.round((t_dev0 + t_cal) * 1e6).astype(np.int64),
                             list(cam.params), T_DEVICE_RGB, offset, utc_offset_ns, cam.width)
    # ---------------------------------------------------------------- MPS hand tracking (noisy)
    t_hand = np.arange(0.0, total + 1e-9, 1.0 / params.hand_hz)
    write_hand_tracking(out / "mps/hand_tracking/hand_tracking_results.csv", np.round((t_dev0 + t_hand) * 1e6).astype(np.int64),
                        *mps_hand_tracking(rng, t_hand, hand_state, head_Ts(t_hand), cam, T_DEVICE_RGB, len(demos), params))
    # ---------------------------------------------------------------- RGB frames, then the hand model, ground truth
    n_frames = int(np.floor(total * params.fps)) + 1
    t_frames = np.arange(n_frames) / params.fps  # true exposure times (recording clock)
    writer = FrameWriter(out / "rgb", cam.width, cam.height, params.fps, params.jpeg_quality)
    mono = MonoSidecarParams()
    depth_frames = frozenset(sidecar_frames(t_frames, [d.t0 for d in demos], params.fps, mono))
    T_world_cam = head_Ts(t_frames)
    # the mono-depth calibration shot's tags, seen from the first frame's head pose (their own RNG)
    tags = place_tags(np.random.default_rng(np.random.SeedSequence([seed, 0x7A6])), cam, T_world_cam[0],
                      demos[0].layout.table_height, [T[:2, 3] for T in demos[0].layout.poses.values()], mono)
    models = []
    for i, d in enumerate(demos):  # one model per demonstration: the table height and layout change between them
        xml, assets, _ = build_record_xml(task, d.layout, scene, remap.size, remap.fovy, d.demo.shape.scale,
                                          tags=tuple(tags) if i == 0 else (), tag_size_m=mono.tag_size_m,
                                          samples=params.render_samples)
        models.append(mujoco.MjModel.from_xml_string(xml, assets=assets))
    renderers = [mujoco.Renderer(m, remap.size, remap.size) for m in models]
    try:
        mocaps = [_Mocap(m, mujoco.MjData(m)) for m in models]
        truth = render_frames(task, renderers, mocaps, remap, t_frames, hand_state, T_world_cam,
                              lambda img, t: writer.write(img, int(round((t_dev0 + t - offset) * 1e9))), depth_frames)
        writer.close()
        tags_rgb, tags_depth = tag_shot(task, renderers[0], mocaps[0], remap, truth["state"][0], T_world_cam[0])
    finally:
        for r in renderers:
            r.close()
    write_sidecar(out, cam, writer.stamps, truth["depth"], tags_rgb, tags_depth, seed, mono)
    kp_cam = [apply(inv(T), st.kp_world[None])[0] for T, st in zip(truth["T_world_cam"], truth["state"])]
    vis = [present and visible(cam, k) for present, k in zip(truth["present"], kp_cam)]
    hm_kp, hm_valid = hand_model_output(rng, kp_cam, vis, truth["demo"], len(demos), params, 1.0 / params.fps)
    (out / "hand_model").mkdir()
    np.savez(out / "hand_model/keypoints.npz", keypoints_cam=hm_kp.astype(np.float32), valid=hm_valid,
             capture_timestamp_ns=np.array(writer.stamps, np.int64), order="openpose",
             model="simulated HaMeR-like (see README: simulated sensor errors)")
    names = [o.name for o in task.objects]
    joint_names = task.joint_names()
    states = truth["state"]
    # ground truth, per demonstration: keypoints at its start and success at its end
    demos_gt = []
    for i, dm in enumerate(demos):
        fin = dm.demo.final_state()
        ok, why = task.success(dm.layout, WorldState(fin.poses, fin.joints))
        kw = task.keypoints_world(dm.layout)
        demos_gt.append({"t_start_s": dm.t0, "t_end_s": dm.t1, "t_grasp_s": dm.t0 + dm.demo.t_grasp,
                         "success": bool(ok), "success_reason": why, "prompt": task.prompt(dm.layout),
                         "target": dm.layout.target, "table_height": dm.layout.table_height,
                         "hand_scale": dm.demo.shape.scale, "standing": dm.head.standing,
                         "head_translation_m": float(np.linalg.norm(dm.head.move)),
                         "keypoints_world_t0": {k: list(map(float, v)) for k, v in kw.items()},
                         "object_poses_t0": {k: v.tolist() for k, v in dm.layout.poses.items()}})
    # what the operator knows at collection time (not ground truth): the task and each demo's instruction
    (out / "metadata.json").write_text(json.dumps({
        "task": task_name, "demos": [{"prompt": task.prompt(dm.layout), "t_start_s": t_dev0 + dm.t0,
                                      "t_end_s": t_dev0 + dm.t1} for dm in demos]}, indent=1))
    gt = out / "ground_truth"
    gt.mkdir()
    np.savez(gt / "frames.npz", T_world_cam=np.array(truth["T_world_cam"]), t_true_s=t_dev0 + t_frames,
             hand_kp_world=np.array([st.kp_world if pr else np.full((21, 3), np.nan)
                                     for st, pr in zip(states, truth["present"])]),
             object_poses=np.array([np.stack([st.poses[n] for n in names]) for st in states]),
             joint_angles=np.array([[st.joints[j] for j in joint_names] for st in states], float).reshape(len(states), len(joint_names)),
             joint_names=np.array(joint_names, dtype=str),
             demo_index=np.array([i if pr else -1 for i, pr in zip(truth["demo"], truth["present"])]),
             hand_visible=np.array(vis), T_device_rgb=T_DEVICE_RGB, T_world_device_true=T_wd_true,
             t_slam_s=t_dev0 + t_slam)
    meta = {"task": task_name, "seed": int(seed), "params": dataclasses.asdict(params), "object_names": names,
            "point_names": task.point_names(), "camera": cam.to_dict(), "t_device_start_s": t_dev0,
            "time_offset_s": offset, "demos": demos_gt, "frames": n_frames}
    (gt / "episode.json").write_text(json.dumps(meta, indent=1))
    return {"frames": n_frames, "success": all(d["success"] for d in demos_gt), "demos": len(demos)}


def tag_shot(task: Task, r, mc: "_Mocap", remap: "FisheyeRemap", state0, T_world_cam0: np.ndarray
             ) -> tuple[np.ndarray, np.ndarray]:
    """The mono-depth calibration shot: the ArUco tags laid on the table (the model's ``TAG_GROUP``), seen
    from the first frame's head pose ``T_world_cam0`` (4, 4), the objects where they start (``state0``), no
    hand. Returns its fisheye RGB (H, W, 3) and z-depth (H, W)."""
    import mujoco

    option = mujoco.MjvOption()
    option.geomgroup[TAG_GROUP] = 1
    pose_scene(task, mc, state0, False, T_world_cam0)
    return render_fisheye(r, mc.data, remap, option=option), render_fisheye(r, mc.data, remap, depth=True, option=option)


def render_frames(task: Task, renderers: list, mocaps: list["_Mocap"], remap: "FisheyeRemap", t_frames: np.ndarray,
                  hand_state, T_world_cam: np.ndarray, emit, depth_frames: frozenset[int] = frozenset()
                  ) -> dict[str, list]:
    """Render the head camera, at the poses ``T_world_cam`` (F, 4, 4), at each time of ``t_frames`` (F,) (the
    scene of the demonstration it falls in: one renderer and its mocap bodies per demonstration),
    passing each fisheye image (H, W, 3) and its time to ``emit``. Returns per frame: the true camera pose,
    the demonstrator's state, whether the hand is present, and the demonstration index; and ``depth``:
    frame index -> the fisheye z-depth (H, W) metres (0 outside the lens' field), for ``depth_frames``."""
    truth: dict[str, list] = {"T_world_cam": [], "state": [], "present": [], "demo": []}
    depth: dict[int, np.ndarray] = {}
    for k, t in enumerate(t_frames):
        i, st, present = hand_state(t)
        mc, r = mocaps[i], renderers[i]
        T = T_world_cam[k]
        pose_scene(task, mc, st, present, T)
        emit(render_fisheye(r, mc.data, remap), t)
        if k in depth_frames:
            depth[k] = render_fisheye(r, mc.data, remap, depth=True)
        for key, v in zip(truth, (T, st, present, i)):
            truth[key].append(v)
    truth["depth"] = depth
    return truth


def pose_scene(task: Task, mc: "_Mocap", st, present: bool, T_world_cam: np.ndarray) -> None:
    """Place the objects, their parts, the hand (under the floor when not ``present``) and the head camera."""
    import mujoco

    m, d = mc.model, mc.data
    for spec in task.objects:
        mc.set(spec.name, st.poses[spec.name])
        for part in spec.parts:
            mc.set(f"{spec.name}_{part.name}",
                   st.poses[spec.name] @ part.T_object_part(st.joints[f"{spec.name}/{part.name}"]))
    kp = st.kp_world if present else _hidden_hand(st.kp_world)
    mids, quats, halves = bone_poses(kp)
    for b in range(len(mids)):
        mid = mc.mid[f"bone{b}"]
        d.mocap_pos[mid], d.mocap_quat[mid] = mids[b], quats[b]
        m.geom_size[mc.bone_geom[b], 1] = halves[b]
    palm_T = st.T_world_palm.copy()
    palm_T[:3, 3] = palm_centre(kp) + palm_T[:3, :3] @ np.array([0, 0, 0.004])
    mc.set("palm", palm_T)
    d.mocap_pos[[mc.mid[f"kp{j}"] for j in range(21)]] = kp
    T_mj = T_world_cam.copy()
    T_mj[:3, :3] = T_world_cam[:3, :3] @ np.diag([1.0, -1.0, -1.0])
    mc.set("head", T_mj)
    mujoco.mj_kinematics(m, d)
    mujoco.mj_camlight(m, d)


def render_fisheye(r, data, remap: "FisheyeRemap", depth: bool = False, option=None) -> np.ndarray:
    """The head camera's pinhole render remapped onto the fisheye: RGB (H, W, 3) uint8 or z-depth (H, W).
    ``option``: the visual options (an ``mujoco.MjvOption``; MuJoCo's defaults when None)."""
    import mujoco

    if depth:
        r.enable_depth_rendering()
    r.update_scene(data, camera="rgb", scene_option=option)
    r.scene.flags[mujoco.mjtRndFlag.mjRND_SHADOW] = False
    r.scene.flags[mujoco.mjtRndFlag.mjRND_REFLECTION] = False
    img = r.render()
    if depth:
        r.disable_depth_rendering()
        return remap(img.astype(np.float32))
    return remap(img)


# ------------------------------------------------------------------------------------ cached batch
def episode_seed(seed: int, task: str, index: int) -> int:
    return int(np.random.SeedSequence([seed, sum(map(ord, task)), index]).generate_state(1)[0])


@lru_cache(maxsize=None)
def simulator_fingerprint(task: str) -> str:
    """The code a recording of ``task`` depends on: the shared simulator (this module and what it imports,
    task modules excepted: the registry imports them by name) and the task's own module."""
    return hash_parts(code_fingerprint(__name__), code_fingerprint(task_module(task)))


def recording_key(task: str, ep_seed: int, params: RecordParams) -> str:
    return hash_parts("record", task, ep_seed, params, simulator_fingerprint(task))


def _record_task(task: str, ep_seed: int, params: RecordParams, store: str, key: str) -> dict:
    final = Path(store) / key
    if (final / "ground_truth/episode.json").exists():
        return {"key": key, "status": "cached"}
    tmp = Path(store) / f".tmp-{key}-{uuid.uuid4().hex}"
    t0 = time.perf_counter()
    try:
        info = record_episode(task, ep_seed, params, tmp)
        os.rename(tmp, final)
    except OSError as e:  # another recorder finished the same key first: rename onto a non-empty folder
        shutil.rmtree(tmp, ignore_errors=True)
        if (final / "ground_truth/episode.json").exists():
            return {"key": key, "status": "cached"}
        raise RuntimeError(f"recording {task} (seed {ep_seed}) could not be moved into {final}: {e}") from e
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return {"key": key, "status": "recorded", "seconds": time.perf_counter() - t0, **info}


def record(root: Path, task: str, episodes: int, seed: int = 0, params: RecordParams | None = None,
           scheduler: str = "local", workers: int | None = None, progress: bool = True) -> list[dict]:
    """Record ``episodes`` demonstrations into ``root/<task>/ep<NNNN>`` (cached). Returns one dict each."""
    from tqdm import tqdm

    from pipeline.executors import LazyExecutor

    params = params or RecordParams()
    get_task(task)
    folder = root / task
    store = folder / ".store"
    store.mkdir(parents=True, exist_ok=True)
    jobs = []
    for i in range(episodes):
        s = episode_seed(seed, task, i)
        jobs.append((i, s, recording_key(task, s, params)))
    todo = [j for j in jobs if not (store / j[2] / "ground_truth/episode.json").exists()]
    results = {}
    ex = LazyExecutor(scheduler, workers)
    t0 = time.perf_counter()
    try:
        futs = {ex.submit(_record_task, task, s, params, str(store), key, key=f"record|{key[:12]}"): i
                for i, s, key in todo}
        for f in tqdm(ex.as_completed(list(futs)), total=len(futs), desc=f"record {task}", disable=not progress,
                      unit="demo"):
            r = f.result()
            results[r["key"]] = r
    finally:
        ex.close()
    wall = time.perf_counter() - t0
    # the visible set: exactly these episodes
    wanted = {f"ep{i:04d}" for i, _, _ in jobs}
    for p in folder.iterdir():
        if p.is_symlink() and p.name not in wanted:
            p.unlink(missing_ok=True)
    for i, s, key in jobs:  # each link replaced atomically: a concurrent recorder sees the old or the new one
        tmp_link = folder / f".ep{i:04d}.{uuid.uuid4().hex}"
        os.symlink(Path(".store") / key, tmp_link)
        os.replace(tmp_link, folder / f"ep{i:04d}")
    out = [{"episode": f"ep{i:04d}", "seed": s, "key": key, **results.get(key, {"status": "cached"})}
           for i, s, key in jobs]
    frames = sum(r.get("frames", 0) for r in out if r["status"] == "recorded")
    summary = {"task": task, "episodes": episodes, "recorded": len(todo), "wall_s": round(wall, 2),
               "frames_recorded": frames, "fps_total": round(frames / wall, 2) if todo and wall > 0 else None,
               "executor": ex.name, "params": dataclasses.asdict(params), "seed": seed}
    tmp_summary = folder / f".record_summary.{uuid.uuid4().hex}.json"
    tmp_summary.write_text(json.dumps({"summary": summary, "episodes": out}, indent=1))
    os.replace(tmp_summary, folder / "record_summary.json")
    if todo:
        from .pictures import contact_sheet, head_trajectories

        contact_sheet(folder, [f"ep{i:04d}" for i, _, _ in jobs], folder / "contact_sheet.png")
        head_trajectories(folder, [f"ep{i:04d}" for i, _, _ in jobs], folder / "head_trajectories.png")
    return out


def ensure_recordings(layout, task: str, episodes: int | None, scheduler: str = "local", workers: int | None = None,
                      sets: list[str] | None = None) -> None:
    """``make dataset`` without RECORDINGS=: record the simulated default on demand (cached)."""
    n = episodes or int(os.environ.get("EGOZERO_EPISODES", "100"))
    record(layout.root / "recordings", task, n, params=params_from_sets(sets or []), scheduler=scheduler,
           workers=workers)


def params_from_sets(sets: list[str]) -> RecordParams:
    """``record.X=V`` -> RecordParams (other scopes are left to the commands they belong to)."""
    from pipeline.settings import apply_fields, split_sets

    return apply_fields(RecordParams(), split_sets(sets, ("record",), others="ignore").get("record", {}), "record")


def cmd_record(args: argparse.Namespace) -> int:
    from pipeline.tasks import Layout as ProjectLayout

    layout = ProjectLayout.from_env(args.root)
    params = params_from_sets(args.sets)
    out = record(layout.root / "recordings", args.task, args.episodes, seed=args.seed, params=params,
                 scheduler=args.scheduler, workers=args.workers)
    s = json.loads((layout.root / "recordings" / args.task / "record_summary.json").read_text())["summary"]
    print(f"{args.task}: {s['episodes']} episodes, {s['recorded']} recorded in {s['wall_s']} s "
          f"({s['frames_recorded']} frames, {s['fps_total']} frames/s) on {s['executor']}; "
          f"{len(out) - s['recorded']} cached -> {layout.root / 'recordings' / args.task}")
    return 0


def add_parser(sub) -> None:
    p = sub.add_parser("record", help="record simulated Aria demonstrations (cached, parallel on Dask)")
    p.add_argument("--task", required=True)
    p.add_argument("--episodes", type=int, default=100)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--root", default=None)
    p.add_argument("--scheduler", default="local")
    p.add_argument("--workers", type=int, default=None)
    p.add_argument("--set", dest="sets", action="append", default=[], metavar="record.PARAM=VALUE")
    p.set_defaults(func=cmd_record)
