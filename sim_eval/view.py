"""``egozero view``: one demonstration or one evaluation episode as a rerun recording (.rrd).

    egozero view --task bread --episode ep0001 [--out views/bread-ep0001.rrd]
    egozero view --task bread --eval evals/bread/<key> --episode 3 [--out ...]

Open the file with ``rerun FILE`` (the viewer ships with ``rerun-sdk``, the version projectaria-tools
declares), or in the browser at https://app.rerun.io.

A demonstration is read from the run cache through the store's provenance (what the DAG computed, not a
recomputation), in its first camera frame (``world`` = cam0, OpenCV axes RDF, metres), timeline ``frame``:

- ``image``: the Aria RGB frames (JPEG); ``image/tracks``: the tracked 2D object points, green where the
  epipolar filter and triangulation kept the view, red where they did not;
- ``world/camera``: the head camera's pose T_cam0_cam per frame, and its path;
- ``world/hand``: the fused 21 hand keypoints; ``world/actions/{thumb,index}``: the action points, and
  ``world/actions/path`` the whole action path;
- ``world/object_points``: the triangulated object points, ``world/object_points/covariance`` their 2-sigma
  ellipsoids;
- ``world/ground_truth/{object_points,hand}``: the simulator's truth where the recording has it (the true
  hand in the true first camera frame).

An evaluation episode (an ``evals/<task>/<key>`` folder and an episode index), timeline ``step``, world
frame of the robot's scene (z up): ``phone/image`` the phone frame the robot saw (rendered again from the
episode's scene and the evaluation's parameters), ``world/object_points`` its object points (placed with
the scene's phone pose), ``world/tcp`` and ``world/tcp_command`` the TCP and commanded paths,
``world/object`` the moved object's path, with the gripper state as colour.
"""
from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

import numpy as np

GREEN, RED, GREY = (40, 200, 60), (230, 40, 40), (160, 160, 160)


def _jpeg(rgb: np.ndarray):
    import rerun as rr

    from pipeline.export import jpeg_bytes

    return rr.EncodedImage(contents=jpeg_bytes(rgb, 85), media_type="image/jpeg")


def _ellipsoids(centres: np.ndarray, cov: np.ndarray, sigmas: float = 2.0):
    """rerun Ellipsoids3D of ``cov`` (N, 3, 3) at ``centres`` (N, 3): half sizes ``sigmas`` standard deviations."""
    from scipy.spatial.transform import Rotation

    import rerun as rr
    half, quats = [], []
    for C in cov:
        w, V = np.linalg.eigh(0.5 * (C + C.T))
        if np.linalg.det(V) < 0:
            V[:, 0] *= -1
        half.append(sigmas * np.sqrt(np.clip(w, 1e-12, None)))
        quats.append(Rotation.from_matrix(V).as_quat())  # x, y, z, w
    return rr.Ellipsoids3D(centers=centres, half_sizes=np.array(half),
                           quaternions=[rr.Quaternion(xyzw=q) for q in quats], colors=[GREY])


def _entries(root: Path, task: str, episode: str, store: str) -> dict[str, Any]:
    import zarr

    from pipeline.cache import CacheStore
    from pipeline.tasks import Layout

    layout = Layout.from_env(str(root))
    path = layout.dataset_dir(task) / store
    if not path.exists():
        raise FileNotFoundError(f"no dataset store {path}: build it with `egozero dataset --task {task}`")
    keys = zarr.open_group(str(path), mode="r").attrs.get("episode_keys", {})
    if episode not in keys:
        raise KeyError(f"{path}: no episode {episode!r} in its provenance (kept episodes: "
                       f"{', '.join(sorted(keys)[:8])}{' ...' if len(keys) > 8 else ''})")
    cache = CacheStore(layout.cache)
    return {stage: cache.open(stage, key) for stage, key in keys[episode].items()}


def demo_recording(root: Path, task: str, episode: str, out: Path, store: str = "dataset.zarr") -> dict[str, int]:
    """Write demonstration ``episode`` of ``task`` to ``out`` (.rrd). Returns {entity: frames logged}."""
    import rerun as rr
    e = _entries(root, task, episode, store)
    ing, fus, act, trk = e["ingest"], e["hand_fusion"], e["actions"], e["tracking"]
    epi, tri = e["epipolar_filter"], e["triangulate"]
    from stages.aria_reader import iter_frames

    frames = iter_frames(Path(ing.attrs["recording_path"]), ing["frame_index"])  # decoded one at a time
    T_world_cam = ing["T_world_cam"]
    t_s = ing["t_s"]
    T_cam0_cam = np.linalg.inv(T_world_cam[0]) @ T_world_cam
    names = list(tri.attrs["point_names"])
    counts: dict[str, int] = {}

    def count(entity: str) -> None:
        counts[entity] = counts.get(entity, 0) + 1

    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    rec = rr.RecordingStream("egozero", recording_id=f"{task}-{episode}")
    rec.save(str(out))
    rec.log("world", rr.ViewCoordinates.RDF, static=True)
    pts, cov = tri["object_points"], tri["covariance"]
    ok = tri["ok"]
    rec.log("world/object_points", rr.Points3D(pts[ok], labels=[n for n, k in zip(names, ok) if k], colors=[GREEN],
                                                 radii=0.006), static=True)
    rec.log("world/object_points/covariance", _ellipsoids(pts[ok], cov[ok]), static=True)
    rec.log("world/camera/path", rr.LineStrips3D([T_cam0_cam[:, :3, 3]], colors=[GREY]), static=True)
    acts, act_valid = act["actions"], act["valid"]
    rec.log("world/actions/path", rr.LineStrips3D([acts[act_valid, :3], acts[act_valid, 3:6]],
                                                  colors=[(240, 160, 30), (60, 120, 240)]), static=True)
    if "quality" in e and "object_points_true" in e["quality"].group:
        q = e["quality"]
        rec.log("world/ground_truth/object_points", rr.Points3D(q["object_points_true"], labels=names,
                                                                colors=[(250, 250, 250)], radii=0.004), static=True)
    gt = _ground_truth(Path(ing.attrs["recording_path"]))

    kp, kp_valid = fus["kp_cam0"], fus["valid"]
    frames_tracked = {int(f): j for j, f in enumerate(trk["frames"])}
    uv, keep = epi["uv"], epi["keep"] & tri["inliers"]
    visible = trk["visible"]
    for i in range(len(t_s)):
        rec.set_time("frame", sequence=i)
        rec.set_time("time", duration=float(t_s[i] - t_s[0]))
        rec.log("image", _jpeg(next(frames)))
        count("image")
        R, t = T_cam0_cam[i, :3, :3], T_cam0_cam[i, :3, 3]
        rec.log("world/camera", rr.Transform3D(translation=t, mat3x3=R))
        count("world/camera")
        if kp_valid[i]:
            rec.log("world/hand", rr.Points3D(kp[i], colors=[(250, 200, 150)], radii=0.004))
            count("world/hand")
        if act_valid[i]:
            closed = acts[i, 6] > 0
            rec.log("world/actions/thumb", rr.Points3D(acts[i, None, :3], colors=[RED if closed else GREEN], radii=0.008))
            rec.log("world/actions/index", rr.Points3D(acts[i, None, 3:6], colors=[RED if closed else GREEN], radii=0.008))
            count("world/actions/thumb")
            count("world/actions/index")
        j = frames_tracked.get(i)
        if j is not None:
            vis = visible[:, j]
            rec.log("image/tracks", rr.Points2D(uv[vis, j], labels=[n for n, v in zip(names, vis) if v],
                                                colors=[GREEN if k else RED for k in keep[vis, j]], radii=3))
            count("image/tracks")
        if gt is not None:
            k = int(np.argmin(np.abs(gt["t_s"] - t_s[i])))
            if gt["visible"][k]:
                rec.log("world/ground_truth/hand", rr.Points3D(gt["hand_cam0"][k], colors=[(250, 250, 250)], radii=0.003))
                count("world/ground_truth/hand")
    rec.flush()
    rec.disconnect()  # closes the file (writes its footer)
    return counts


def _ground_truth(recording: Path) -> dict[str, np.ndarray] | None:
    """The true hand in the true first camera frame, per ground-truth frame (None: no ground truth)."""
    path = recording / "ground_truth" / "frames.npz"
    if not path.exists():
        return None
    z = np.load(path)
    T0 = np.linalg.inv(z["T_world_cam"][0])
    hand = z["hand_kp_world"] @ T0[:3, :3].T + T0[:3, 3]
    return {"t_s": z["t_true_s"], "hand_cam0": hand, "visible": z["hand_visible"].astype(bool)}


def _params(d: dict) -> Any:
    """The EvalParams an evaluation ran with, from its report's ``params`` (typed by ``apply_fields``)."""
    from pipeline.settings import apply_fields

    from .robot.rollout import EvalParams

    def flat(prefix: str, v: Any) -> dict[str, Any]:
        if isinstance(v, dict):
            return {k2: v2 for k, x in v.items() for k2, v2 in flat(f"{prefix}{k}.", x).items()}
        return {prefix[:-1]: v}

    return apply_fields(EvalParams(), flat("", d), "the evaluation's params")


def eval_recording(eval_dir: Path, episode: int, out: Path) -> dict[str, int]:
    """Write evaluation episode ``episode`` of the evaluation folder ``eval_dir`` to ``out`` (.rrd)."""
    import os

    os.environ.setdefault("MUJOCO_GL", "egl")  # headless rendering of the phone frame
    from .robot.perception import render_phone
    from .robot.phone import sensor_images
    from .robot.rollout import make_scene

    import rerun as rr
    eval_dir = Path(eval_dir)
    rep_path, ep_path = eval_dir / "report.json", eval_dir / "episodes" / f"ep{episode:03d}.json"
    for p in (rep_path, ep_path):
        if not p.exists():
            raise FileNotFoundError(f"{p}: missing (an `egozero eval` folder under evals/<task>/ and an episode it ran)")
    rep, r = json.loads(rep_path.read_text()), json.loads(ep_path.read_text())
    p = _params(rep["params"])
    scene = make_scene(rep["task"], episode, p)
    rgb, _ = sensor_images(*render_phone(scene), scene.cfg.phone, np.random.default_rng([scene.seed, 0xD47]))
    T_world_phone = scene.T_world_phone  # the truth; the robot placed its points with its ArUco estimate (~1 mm)
    counts: dict[str, int] = {}
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    rec = rr.RecordingStream("egozero", recording_id=f"{rep['task']}-eval-{rep['key'][:8]}-{episode}")
    rec.save(str(out))
    rec.log("world", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
    rec.log("phone/image", _jpeg(rgb), static=True)
    counts["phone/image"] = 1
    pts_cam = np.asarray(r.get("points_cam") or [], float).reshape(-1, 3)
    if len(pts_cam):
        pts_w = pts_cam @ T_world_phone[:3, :3].T + T_world_phone[:3, 3]
        rec.log("world/object_points", rr.Points3D(pts_w, labels=r.get("point_names"), colors=[GREEN], radii=0.008),
                static=True)
        counts["world/object_points"] = 1
    tcp, cmd = np.asarray(r["tcp_path"], float), np.asarray(r["tcp_command_path"], float)
    obj = np.asarray(r.get("object_path") or [], float).reshape(-1, 3)
    closed = np.asarray(r["gripper_closed_path"], bool)
    rec.log("world/tcp/path", rr.LineStrips3D([tcp], colors=[GREY]), static=True)
    rec.log("world/tcp_command/path", rr.LineStrips3D([cmd], colors=[(60, 120, 240)]), static=True)
    for i in range(len(tcp)):
        rec.set_time("step", sequence=i)
        c = RED if closed[i] else GREEN
        rec.log("world/tcp", rr.Points3D(tcp[i, None], colors=[c], radii=0.01))
        rec.log("world/tcp_command", rr.Points3D(cmd[i, None], colors=[(60, 120, 240)], radii=0.006))
        counts["world/tcp"] = counts.get("world/tcp", 0) + 1
        counts["world/tcp_command"] = counts.get("world/tcp_command", 0) + 1
        if i < len(obj):
            rec.log("world/object", rr.Points3D(obj[i, None], colors=[(250, 250, 250)], radii=0.01))
            counts["world/object"] = counts.get("world/object", 0) + 1
    rec.log("summary", rr.TextDocument(f"{rep['task']} episode {episode} ({p.split}): "
                                       f"{'success' if r['success'] else 'failure'}; {r.get('phase', '')}; {r.get('reason', '')}"),
            static=True)
    rec.flush()
    rec.disconnect()  # closes the file (writes its footer)
    return counts


def cmd_view(args: argparse.Namespace) -> int:
    from pipeline.tasks import Layout

    root = Layout.from_env(args.root).root
    if args.eval:
        ep = int(args.episode)
        out = Path(args.out or root / "views" / f"{args.task}-eval-{Path(args.eval).name[:8]}-{ep:03d}.rrd")
        counts = eval_recording(Path(args.eval), ep, out)
    else:
        out = Path(args.out or root / "views" / f"{args.task}-{args.episode}.rrd")
        counts = demo_recording(root, args.task, args.episode, out, args.store)
    print(f"wrote {out} ({', '.join(f'{k} {v}' for k, v in sorted(counts.items()))}); open it with `rerun {out}`")
    return 0


def add_parser(sub: Any) -> None:
    p = sub.add_parser("view", help="one demonstration (or evaluation episode) as a rerun recording (.rrd)")
    p.add_argument("--task", required=True)
    p.add_argument("--episode", required=True, help="a demonstration id (ep0001), or with --eval an episode index")
    p.add_argument("--eval", default=None, metavar="DIR", help="an evaluation folder evals/<task>/<key>")
    p.add_argument("--root", default=None, help="project root (default: . or $EGOZERO_ROOT)")
    p.add_argument("--store", default="dataset.zarr", help="the store whose provenance names the cache entries")
    p.add_argument("--out", default=None, help="the .rrd to write (default views/...)")
    p.set_defaults(func=cmd_view)
