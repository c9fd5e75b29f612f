"""The grasp-scatter figures' geometry: the grasp frame and the commanded grasp's offset, with known answers."""
from __future__ import annotations

import json

import numpy as np

from benchmarks.eval_grasps import grasp_offsets
from benchmarks.store_grasps import grasp_frame


def test_the_grasp_frame_is_right_handed_with_y_along_the_closing_axis_and_z_down():
    F = grasp_frame(np.array([0.0, 0.0, 0.0]), np.array([0.0, 0.05, 0.01]), np.array([0.0, 0.0, -1.0]))
    assert np.allclose(F @ F.T, np.eye(3)) and np.isclose(np.linalg.det(F), 1.0)
    assert np.allclose(F[1], np.array([0.0, 0.05, 0.01]) / np.linalg.norm([0.0, 0.05, 0.01]))
    assert F[2] @ np.array([0.0, 0.0, -1.0]) > 0.98 and np.allclose(F[0], [-1.0, 0.0, 0.0])  # x = y cross z


def test_an_episodes_grasp_offset_is_read_in_the_commanded_grippers_frame(tmp_path):
    (tmp_path / "episodes").mkdir()
    yaw = np.radians(90)
    T = np.eye(4)
    T[:3, :3] = [[np.cos(yaw), -np.sin(yaw), 0], [np.sin(yaw), np.cos(yaw), 0], [0, 0, 1]]
    T[:3, 3] = [0.5, 0.1, 0.9]
    O = np.eye(4)
    O[:3, 3] = T[:3, 3] + T[:3, :3] @ [0.012, -0.004, 0.003]  # 12 mm across the closing axis
    for i, (err, ok) in enumerate([(5.0, True), (120.0, False)]):  # the second: a wrong match, left out
        (tmp_path / "episodes" / f"ep{i:03d}.json").write_text(json.dumps(
            {"success": ok, "point_error_mm": [err], "first_grasp": {"step": 3, "T_world_tcp_command": T.tolist(),
                                                                    "T_world_object": O.tolist()}}))
    (tmp_path / "episodes" / "ep002.json").write_text(json.dumps({"success": False, "point_error_mm": [4.0]}))
    R, ok = grasp_offsets(tmp_path, 30.0)
    assert R.shape == (1, 3) and ok.tolist() == [True]
    assert np.allclose(R[0], [0.012, -0.004, 0.003])
