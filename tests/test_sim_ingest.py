"""Simulated Aria recordings read back with Meta's readers, and the ingest stage, against ground truth."""
from __future__ import annotations

import dataclasses
import json
import os
import shutil
from pathlib import Path

import numpy as np
import pytest

from geometry.camera import fisheye624
from pipeline.cli import main as cli_main
from geometry.hands import openpose_to_aria
from geometry.se3 import apply, inv, rot_angle_deg
from pipeline.stage import EpisodeSource, Inputs
from sim_eval.recorder.record import RecordParams, record, record_episode
from stages.aria_reader import RecordingError
from stages.ingest import IngestParams, discover, ingest
from pipeline.sources import DigestMemo

SMALL = RecordParams(width=256)


@pytest.fixture(scope="session")
def recs(tmp_path_factory):
    root = tmp_path_factory.mktemp("recs")
    out = {}
    for task in ("bread", "oven", "fruit", "book"):
        record_episode(task, 7, SMALL, root / task)
        out[task] = root / task
    record_episode("bread", 8, dataclasses.replace(SMALL, demos_per_recording=3), root / "multi")
    out["multi"] = root / "multi"
    record_episode("bread", 9, dataclasses.replace(SMALL, time_offset_ms=150.0), root / "offset")
    out["offset"] = root / "offset"
    return out


def _ingest(folder: Path, segment=None):
    src = EpisodeSource(folder.name, str(folder), "x", segment)
    return ingest.fn(Inputs(folder.name, {}, src), IngestParams())


def _gt(folder: Path):
    return np.load(folder / "ground_truth/frames.npz"), json.loads((folder / "ground_truth/episode.json").read_text())


@pytest.mark.parametrize("task", ["bread", "oven", "fruit", "book"])
def test_every_demo_ends_in_success_and_mps_files_read_back_with_projectaria(recs, task):
    from projectaria_tools.core import mps
    from projectaria_tools.core.mps import hand_tracking as ht

    folder = recs[task]
    gt, meta = _gt(folder)
    assert all(d["success"] for d in meta["demos"]), meta["demos"]
    traj = mps.read_closed_loop_trajectory(str(folder / "mps/slam/closed_loop_trajectory.csv"))
    t = np.array([p.tracking_timestamp.total_seconds() for p in traj])
    assert np.median(np.diff(t)) <= 1 / 100 + 1e-9  # >= 100 Hz
    T = np.stack([p.transform_world_device.to_matrix() for p in traj])
    idx = np.abs(gt["t_slam_s"][None, :] - t[:, None]).argmin(1)
    assert np.abs(gt["t_slam_s"][idx] - t).max() < 1e-6
    D = inv(gt["T_world_device_true"][idx]) @ T
    assert np.abs(D[:, :3, 3]).max() < 0.006 and rot_angle_deg(D[:, :3, :3]).max() < 0.6  # ~1 mm, 0.1 deg noise
    assert 0.0003 < np.linalg.norm(D[:, :3, 3], axis=1).mean() < 0.003
    cal = mps.read_online_calibration(str(folder / "mps/slam/online_calibration.jsonl"))[0].get_camera_calib("camera-rgb")
    np.testing.assert_allclose(cal.get_projection_params(), meta["camera"]["params"])
    np.testing.assert_allclose(cal.get_transform_device_camera().to_matrix(), gt["T_device_rgb"], atol=1e-9)
    assert cal.get_time_offset_sec_device_camera() == pytest.approx(meta["time_offset_s"])
    # Meta's own fisheye projection agrees with ours on the recorded calibration
    cam = fisheye624(meta["camera"]["params"], meta["camera"]["width"], meta["camera"]["height"])
    pts = np.array([[0.1, -0.05, 0.6], [-0.3, 0.2, 0.5], [0.0, 0.0, 1.0]])
    ours, ok = cam.project(pts)
    theirs = np.array([cal.project_no_checks(p) for p in pts])
    np.testing.assert_allclose(ours, theirs, atol=1e-6)
    # hand tracking: Aria landmark order, device frame, bias + noise of a few mm; -1 when out of view
    rows = ht.read_hand_tracking_results(str(folder / "mps/hand_tracking/hand_tracking_results.csv"))
    errs, seen = [], 0
    for r in rows:
        ts = r.tracking_timestamp.total_seconds()
        assert r.left_hand is None
        if r.right_hand is None:
            continue
        seen += 1
        k = int(np.argmin(np.abs(gt["t_slam_s"] - ts)))
        kp_w = _true_kp(gt, ts)
        if kp_w is None:
            continue
        kp_dev = apply(inv(gt["T_world_device_true"][k]), openpose_to_aria(kp_w)[None])[0]
        errs.append(np.linalg.norm(np.asarray(r.right_hand.landmark_positions_device) - kp_dev, axis=1).mean())
    assert seen > 0.5 * len(rows)
    assert 0.002 < np.median(errs) < 0.035


def _true_kp(gt, t):
    tt = gt["t_true_s"]
    k = int(np.argmin(np.abs(tt - t)))
    if abs(tt[k] - t) > 0.01 or np.isnan(gt["hand_kp_world"][k]).any():
        return None
    return gt["hand_kp_world"][k]


@pytest.mark.parametrize("name", ["bread", "offset"])
def test_ingest_poses_match_ground_truth_with_the_time_offset_applied_once(recs, name):
    folder = recs[name]
    gt, meta = _gt(folder)
    out = _ingest(folder)
    t = out.arrays["t_s"]
    idx = np.array([int(np.argmin(np.abs(gt["t_true_s"] - x))) for x in t])
    assert np.abs(gt["t_true_s"][idx] - t).max() < 1e-6  # exposure times recovered exactly
    D = inv(gt["T_world_cam"][idx]) @ out.arrays["T_world_cam"]
    assert np.linalg.norm(D[:, :3, 3], axis=1).max() < 0.004
    assert rot_angle_deg(D[:, :3, :3]).max() < 0.4
    assert out.attrs["camera"]["model"] == "fisheye624" and out.attrs["camera"]["width"] == 256
    assert out.arrays["first_rgb"].shape == (256, 256, 3) and out.arrays["first_rgb"].dtype == np.uint8
    assert out.attrs["image_size"] == [256, 256] and "rgb" not in out.arrays  # no decoded video in the cache
    assert 0.8 < out.arrays["hand_valid"].mean() <= 1.0 and out.arrays["mps_valid"].mean() > 0.8
    # the hand model's keypoints are in the RGB camera frame: within their simulated error of the truth
    kp_cam_true = np.stack([apply(inv(gt["T_world_cam"][i]), gt["hand_kp_world"][i][None])[0] for i in idx])
    ok = out.arrays["hand_valid"] & ~np.isnan(kp_cam_true).any((1, 2))
    depth_err = np.abs(out.arrays["hand_kp_cam"][ok, :, 2].mean(1) - kp_cam_true[ok, :, 2].mean(1))
    assert 0.02 < np.median(depth_err) < 0.15  # N(0, 8 cm) depth error of a HaMeR-like model


def test_wrong_time_offset_would_be_detected(recs):
    """Control for the test above: using the capture timestamps without the offset misplaces the camera."""
    folder = recs["offset"]
    gt, meta = _gt(folder)
    out = _ingest(folder)
    from geometry.se3 import interpolate
    from stages.aria_reader import read_trajectory

    tr = read_trajectory(folder)
    t_wrong = out.arrays["capture_timestamp_ns"] * 1e-9
    keep = (t_wrong > tr.t_s[0]) & (t_wrong < tr.t_s[-1])
    T_wrong = interpolate(tr.t_s, tr.T_world_device, t_wrong[keep]) @ out.arrays["T_device_cam"]
    D = inv(out.arrays["T_world_cam"][keep]) @ T_wrong
    assert np.linalg.norm(D[:, :3, 3], axis=1).max() > 0.005


def test_a_recording_with_three_demonstrations_is_segmented_into_three(recs):
    folder = recs["multi"]
    gt, meta = _gt(folder)
    root = folder.parent / "segroot"
    root.mkdir(exist_ok=True)
    link = root / "multi"
    if not link.exists():
        link.symlink_to(folder)
    eps = discover(str(root), DigestMemo(None))
    assert [e.episode_id for e in eps] == ["multi-s0", "multi-s1", "multi-s2"]
    segments = []
    for e, d in zip(eps, meta["demos"]):
        start = meta["t_device_start_s"] + d["t_start_s"]
        end = meta["t_device_start_s"] + d["t_end_s"]
        assert e.segment["start_ns"] * 1e-9 < start + d["t_grasp_s"] - d["t_start_s"]  # the grasp is inside
        assert abs(e.segment["end_ns"] * 1e-9 - end) < 1.0
        out = _ingest(folder, e.segment)
        assert start - 1.0 < out.arrays["t_s"][0] and out.arrays["t_s"][-1] < end + 1.0
        segments.append(out)
    # each segment's frames are read from the recording at their stream positions: every decoded frame,
    # independently, is the one at that position, and the first is the cached first_rgb
    import cv2

    from stages.aria_reader import FrameSequence

    cap, video = cv2.VideoCapture(str(folder / "rgb/frames.avi")), []
    while True:
        ok, img = cap.read()
        if not ok:
            break
        video.append(img[..., ::-1])
    assert len(video) == len(np.loadtxt(folder / "rgb/frame_timestamps.csv", delimiter=",", skiprows=1))
    for out in segments:
        idx = out.arrays["frame_index"]
        assert np.array_equal(out.arrays["first_rgb"], video[idx[0]])
        seq = FrameSequence(folder, idx[:12], *out.attrs["image_size"])
        assert seq.shape == (12, 256, 256, 3) and len(seq) == 12
        assert all(np.array_equal(f, video[i]) for f, i in zip(seq, idx[:12]))
        assert np.array_equal(seq[5], video[idx[5]])
    from stages.aria_reader import RecordingError

    with pytest.raises(RecordingError, match="frames.avi: missing file: the stages read the frames from the recording"):
        next(iter(FrameSequence(folder.parent / "nowhere", [0], 256, 256)))


def _break(folder: Path, how: str) -> None:
    if how == "missing":
        (folder / "mps/slam/closed_loop_trajectory.csv").unlink()
    elif how == "columns":
        p = folder / "mps/slam/closed_loop_trajectory.csv"
        p.write_text(p.read_text().replace("tx_world_device", "x_world_device", 1))
    elif how == "nan":
        p = folder / "mps/slam/closed_loop_trajectory.csv"
        lines = p.read_text().splitlines()
        cells = lines[10].split(",")
        cells[3] = "nan"
        lines[10] = ",".join(cells)
        p.write_text("\n".join(lines) + "\n")
    elif how == "order":
        p = folder / "rgb/frame_timestamps.csv"
        lines = p.read_text().splitlines()
        lines[5], lines[6] = lines[6], lines[5]
        p.write_text("\n".join(lines) + "\n")
    elif how == "overlap":
        p = folder / "rgb/frame_timestamps.csv"
        lines = p.read_text().splitlines()
        p.write_text("\n".join([lines[0]] + [f"{i},{int(line.split(',')[1]) + 10**12}" for i, line in
                                             enumerate(lines[1:])]) + "\n")
    elif how == "truncated":
        p = folder / "rgb/frames.avi"
        p.write_bytes(p.read_bytes()[: p.stat().st_size // 2])


BREAKS = {"missing": "closed_loop_trajectory.csv: missing file",
          "columns": "closed_loop_trajectory.csv: wrong columns",
          "nan": "closed_loop_trajectory.csv: NaN value at row 11",
          "order": "frame_timestamps.csv: non-monotonic frame timestamps",
          "overlap": "frame_timestamps.csv: no overlap between the frames",
          "truncated": "frames.avi: truncated video"}


def test_bad_recordings_fail_with_file_and_cause_and_the_batch_goes_on(recs, tmp_path):
    rec_root = tmp_path / "recordings" / "bread"
    rec_root.mkdir(parents=True)
    shutil.copytree(recs["bread"], rec_root / "good")
    for how in BREAKS:
        shutil.copytree(recs["bread"], rec_root / f"bad_{how}")
        _break(rec_root / f"bad_{how}", how)
    (tmp_path / "datasets/bread").mkdir(parents=True)
    (tmp_path / "datasets/bread/task.toml").write_text('dag = "stages.dag:build"\nsimulated = true\n')
    rc = cli_main(["dataset", "--task", "bread", "--root", str(tmp_path), "--scheduler", "sync", "--quiet",
                   "--no-record", "--only", "ingest"])
    assert rc == 1
    m = json.loads(sorted((tmp_path / "datasets/bread/runs").glob("*.json"))[-1].read_text())
    assert m["stages"]["ingest"]["computed"] == ["good"]
    errors = {f["episode"]: f["error"] for f in m["failed"]}
    assert set(errors) == {f"bad_{h}" for h in BREAKS}
    for how, needle in BREAKS.items():
        assert needle in errors[f"bad_{how}"], (how, errors[f"bad_{how}"])
        assert str(rec_root / f"bad_{how}") in errors[f"bad_{how}"]  # names the recording's file


def test_record_command_is_cached_and_deterministic(tmp_path):
    tiny = dataclasses.replace(SMALL, width=128, fps=5.0)  # byte-equality does not need big frames
    a = record(tmp_path / "a", "bread", 2, seed=3, params=tiny, scheduler="sync", progress=False)
    again = record(tmp_path / "a", "bread", 2, seed=3, params=tiny, scheduler="sync", progress=False)
    assert [r["status"] for r in a] == ["recorded", "recorded"]
    assert [r["status"] for r in again] == ["cached", "cached"]
    b = record(tmp_path / "b", "bread", 1, seed=3, params=tiny, scheduler="sync", progress=False)
    assert b[0]["key"] == a[0]["key"]
    for rel in ("mps/slam/closed_loop_trajectory.csv", "mps/hand_tracking/hand_tracking_results.csv",
                "hand_model/keypoints.npz"):
        assert (tmp_path / "a/bread/ep0000" / rel).read_bytes() == (tmp_path / "b/bread/ep0000" / rel).read_bytes()
    assert (tmp_path / "a/bread/contact_sheet.png").stat().st_size > 1000
    assert (tmp_path / "a/bread/head_trajectories.png").stat().st_size > 1000


def test_two_recorders_of_the_same_task_at_once_both_finish(tmp_path):
    """Two ``egozero record`` processes on one folder, at once: whichever moves a recording into place
    second finds it done and counts it cached; both exit 0 and the recording is whole."""
    import subprocess
    import sys

    cmd = [sys.executable, "-m", "pipeline.cli", "record", "--task", "bread", "--episodes", "1", "--seed", "4",
           "--root", str(tmp_path), "--scheduler", "sync", "--set", "record.width=128", "--set", "record.fps=5"]
    env = {**os.environ, "MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl")}
    procs = [subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)
             for _ in range(2)]
    outs = [p.communicate(timeout=300) for p in procs]
    assert [p.returncode for p in procs] == [0, 0], [o[1][-2000:] for o in outs]
    rec = tmp_path / "recordings/bread/ep0000"
    assert (rec / "ground_truth/episode.json").exists() and (rec / "sidecars/mono_depth/depth.npz").exists()
    assert not [p for p in (tmp_path / "recordings/bread/.store").iterdir() if p.name.startswith(".tmp")]


def test_the_calibration_shot_shows_its_tags_and_the_frames_do_not(tmp_path):
    """The tags share the frames' model in a geom group the frames' render leaves out (one renderer a
    recording): tags are found in the calibration shot (3 or more of its 5: the lens' edge blurs some), none
    in any frame."""
    import cv2

    from geometry.aruco import detect_corners
    from sim_eval.recorder.mono_depth import MonoSidecarParams

    record_episode("bread", 3, RecordParams(), tmp_path / "r")  # 512 px: the tags are too small at 256
    shot = cv2.imread(str(tmp_path / "r/sidecars/mono_depth/tags_rgb.jpg"))[:, :, ::-1]
    found = detect_corners(np.ascontiguousarray(shot))
    assert len(found) >= 3 and set(found) <= set(range(MonoSidecarParams().n_tags))
    cap = cv2.VideoCapture(str(tmp_path / "r/rgb/frames.avi"))
    n = 0
    while True:
        ok, frame = cap.read()
        if not ok:
            break
        n += 1
        assert not detect_corners(np.ascontiguousarray(frame[:, :, ::-1])), f"a tag in frame {n - 1}"
    assert n > 50
