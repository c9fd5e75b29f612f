"""The simulated tasks' layouts: what each randomises, and what stays observable."""
import numpy as np
import pytest

from sim_eval.tasks import get_task
from sim_eval.tasks.base import place_apart as _place
from sim_eval.tasks.base import yaw_of as _yaw_of
from sim_eval.tasks.fruit import BOWL_YAW_RANGE
from sim_eval.world.textures import texture


def test_fruit_bowl_yaw_stays_within_half_its_wall_period_and_the_rest_of_the_layout_is_drawn_as_before():
    task = get_task("fruit")
    yaws = []
    for seed in range(200):
        layout = task.sample_layout(np.random.default_rng(seed), 0.76)
        yaws.append(_yaw_of(layout.poses["bowl"]))
        # the same stream, drawn as before the bowl's range: positions, the fruits' yaws and the target
        rng = np.random.default_rng(seed)
        pts = _place(rng, 4, [s.radius for s in task.objects], min_gap=0.04)
        free = [rng.uniform(-np.pi, np.pi) for _ in range(4)]
        for k, name in enumerate(("lemon", "lime", "tangerine", "bowl")):
            np.testing.assert_allclose(layout.poses[name][:2, 3], pts[k], atol=1e-12)
            if name != "bowl":
                assert abs(np.angle(np.exp(1j * (_yaw_of(layout.poses[name]) - free[k])))) < 1e-9
        assert layout.target == str(rng.choice(("lemon", "lime", "tangerine")))
    yaws = np.abs(yaws)
    assert yaws.max() <= BOWL_YAW_RANGE + 1e-9
    assert yaws.max() > 0.8 * BOWL_YAW_RANGE  # the range is used, not one fixed yaw


def test_the_bowls_twelve_walls_each_look_different():
    walls = [texture(f"bowl_wall{k}", seed=0, looks=get_task("fruit").looks, size=64).astype(float) for k in range(12)]
    for i in range(12):
        for j in range(i + 1, 12):
            assert np.abs(walls[i] - walls[j]).mean() > 10.0, (i, j)


def test_the_bowls_points_lie_on_its_surfaces_the_wall_points_on_the_faces_the_person_sees():
    from scipy.spatial.transform import Rotation

    bowl = get_task("fruit").spec("bowl")
    for name, p in bowl.keypoints.items():
        on = []
        for g in bowl.geoms:
            local = Rotation.from_euler("xyz", g.euler).inv().apply(np.asarray(p) - np.asarray(g.pos))
            s = np.asarray(g.size, float)
            if g.type == "box" and (np.abs(local) <= s + 1e-6).all():
                on += [(k, np.sign(local[k])) for k in range(3) if abs(abs(local[k]) - s[k]) < 1e-6]
            if g.type == "cylinder" and np.hypot(*local[:2]) <= s[0] + 1e-9 and abs(local[2] - s[1]) < 1e-9:
                on.append((2, 1.0))  # the base's top
        assert on, f"bowl/{name} is on no surface of the bowl"
        if name.startswith("far"):  # the inner face (the wall's local -x) of a wall beyond the centre
            assert (0, -1.0) in on and p[0] > 0, name
        if name.startswith("near"):  # the outer face (local +x) of a wall on the person's side
            assert (0, 1.0) in on and p[0] < 0, name


def test_a_further_reference_view_is_told_apart_by_the_side_the_camera_sees_the_object_from():
    """``view_azimuths``: the camera's azimuth in the object's frame, whatever the object's own yaw (a known
    answer), and in a part's object's frame for a part group (the broom's head)."""
    from geometry.se3 import inv, make_T
    from scipy.spatial.transform import Rotation

    from sim_eval.recorder.labels import view_azimuths
    from sim_eval.tasks import get_task

    spec = get_task("broom")
    for yaw in (0.0, 0.7, -2.5):
        T_world_obj = make_T(Rotation.from_euler("z", yaw).as_matrix(), [0.3, -0.2, 0.8])
        cam_obj = np.array([-0.5, 0.5, 0.4])  # the camera behind and to the left of the object, above it
        T_world_cam = make_T(np.eye(3), T_world_obj[:3, :3] @ cam_obj + T_world_obj[:3, 3])
        poses_cam = {"broom": inv(T_world_cam) @ T_world_obj}
        az = view_azimuths(spec, ["broom"], poses_cam)
        assert np.degrees(az[0]) == pytest.approx(135.0, abs=1e-6)
    # the broom's labels hold one further view of the head, and the task asks for a different side
    assert spec.extra_views == (("broom",), 1) and spec.extra_view_spread_deg >= 20.0


def test_the_labels_check_finds_a_moved_point_and_a_changed_pixel_and_nothing_in_labels_rendered_alike(tmp_path):
    """``labels --check`` renders the labels anew and compares them: labels rendered on this machine by this
    code compare the same; a reference image with one pixel changed, and a labelled point moved 3 px, are named
    with what changed, and the command exits 1."""
    import json
    import os
    import subprocess
    import sys

    import cv2

    env = dict(os.environ, MUJOCO_GL="egl")
    cmd = [sys.executable, "-m", "sim_eval.recorder.labels", "--task", "towel", "--out", str(tmp_path)]
    assert subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=300).returncode == 0
    same = subprocess.run(cmd + ["--check"], env=env, capture_output=True, text=True, timeout=300)
    assert same.returncode == 0 and same.stdout.split("\n")[:2] == ["labels.json: same", "reference.png: same"], same.stdout
    img = cv2.imread(str(tmp_path / "reference.png"))
    img[10, 20] = 255 - img[10, 20]
    cv2.imwrite(str(tmp_path / "reference.png"), img)
    labels = json.loads((tmp_path / "labels.json").read_text())
    name = sorted(labels["points"])[0]
    labels["points"][name][0] += 3.0
    region = sorted(labels["regions"])[0]
    labels["regions"][region] = labels["regions"][region][:-1]  # one corner fewer
    (tmp_path / "labels.json").write_text(json.dumps(labels))
    changed = subprocess.run(cmd + ["--check"], env=env, capture_output=True, text=True, timeout=300)
    assert changed.returncode == 1
    assert f"0:points:{name} moved 3.00 px" in changed.stdout
    assert f"0:regions:{region} has another number of corners" in changed.stdout
    assert "reference.png: 0.0 % of the pixels differ, by at most" in changed.stdout  # 1 pixel of 512 x 512
