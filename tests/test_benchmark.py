"""The benchmark means what it says: held-out splits, success that needs the whole task, controls that must
fail, a door that stays where it is left, a phone that errs like a phone."""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]


def test_dev_and_test_scenes_are_disjoint_and_test_has_thirty_episodes():
    from sim_eval.robot.rollout import EvalParams, episodes_of, eval_rng
    from sim_eval.tasks import get_task

    task = get_task("bread")
    for i in range(5):
        dev = task.sample_layout(eval_rng("dev", 0, "bread", i), 0.76).poses["bread"]
        test = task.sample_layout(eval_rng("test", 0, "bread", i), 0.76).poses["bread"]
        assert np.linalg.norm(dev[:2, 3] - test[:2, 3]) > 1e-6
    assert episodes_of(EvalParams()) == 30 and episodes_of(EvalParams(split="dev")) == 15
    with pytest.raises(ValueError, match="split"):
        episodes_of(EvalParams(split="train"))


def test_the_oven_door_stays_where_it_is_left():
    """Released at 15, 30 and 45 deg (and nearly flat), the door moves less than 3 deg in 2 s."""
    import mujoco

    from sim_eval.robot.rollout import EvalParams, make_scene

    s = make_scene("oven", 0, EvalParams(split="dev"))
    j = s.model.joint("oven_door_hinge")
    adr = s.model.jnt_qposadr[j.id]
    q_arm = s.data.qpos[s.qadr].copy()
    for deg in (15, 30, 45, 80):
        s.reset(q_arm)
        s.data.qpos[adr] = np.radians(deg)
        mujoco.mj_forward(s.model, s.data)
        for _ in range(int(2.0 / s.model.opt.timestep)):
            mujoco.mj_step(s.model, s.data)
        assert abs(np.degrees(s.data.qpos[adr]) - deg) < 3.0, deg


class _Stopped:
    """The oracle's plan cut short: ``keep`` waypoints, then (``release``) the gripper opens where it is, and
    the last command holds."""

    name = "stopped"

    def __init__(self, scene, keep, release=False, skip=(), edit=None):
        from sim_eval.robot.oracle import interpolate, plan
        from sim_eval.tasks.base import Waypoint

        wps = plan(scene, scene.T_world_tcp())
        if edit is not None:  # the plan changed in one respect (its waypoints -> waypoints)
            wps = edit(wps)
        wps = [w for i, w in enumerate(wps) if i not in skip][:keep]
        if release:
            wps = wps + [Waypoint(wps[-1].T_world_tcp, False, 0.6)]
        self.cmds = interpolate(scene.T_world_tcp(), False, wps, 10.0)
        self.n = scene.task.horizon_steps

    def reset(self, obs):
        self.i = 0

    def act(self):
        c = self.cmds[min(self.i, len(self.cmds) - 1)]
        self.i += 1
        return c

    def horizon(self):
        return max(self.n, len(self.cmds) + 5)


def _run(task, actor_factory):
    from sim_eval.robot.rollout import EvalParams, run_episode

    p = EvalParams(split="dev", video_episodes=0, points="privileged")
    return run_episode(task, 1, p, actor_factory, ROOT / "datasets" / task / "labels.json")


@pytest.mark.slow
def test_controls_that_must_fail_fail_and_the_whole_oracle_succeeds():
    from sim_eval.robot.actors import NoopActor, OracleActor

    for task in ("bread", "oven", "fruit"):
        assert _run(task, lambda s: OracleActor(s))["success"], task
        r = _run(task, lambda s: NoopActor(s, 10.0))
        assert not r["success"] and r["phase"] == "never closed the gripper", (task, r["reason"])
    # the slice lifted and never released; the fruit held over the bowl
    r = _run("bread", lambda s: _Stopped(s, 4))
    assert not r["success"] and r["phase"] == "held, never released", r["reason"]
    r = _run("fruit", lambda s: _Stopped(s, 5))
    assert not r["success"] and r["phase"] == "held, never released", r["reason"]
    # the door pulled 20 deg, then let go: it stays there, and that is not open
    r = _run("oven", lambda s: _Stopped(s, 5, release=True))
    assert not r["success"] and 12 < r["joint_max_deg"]["oven/door"] < 30, (r["reason"], r["joint_max_deg"])


@pytest.mark.slow
def test_the_book_goes_in_only_when_it_is_seated_in_the_slot():
    """The oracle seats the book between its neighbours; a robot that does nothing, that holds the book above
    the slot, or that lets it go on the table beside the rack fails; a book tipped over in the slot fails."""
    from sim_eval.robot.actors import NoopActor, OracleActor
    from sim_eval.robot.rollout import EvalParams, make_scene
    from sim_eval.tasks import get_task
    from sim_eval.tasks.base import WorldState

    assert _run("book", lambda s: OracleActor(s))["success"]
    r = _run("book", lambda s: NoopActor(s, 10.0))
    assert not r["success"] and r["phase"] == "never closed the gripper", r["reason"]
    r = _run("book", lambda s: _Stopped(s, 5))  # carried over the slot, never lowered nor released
    assert not r["success"] and r["phase"] == "held, never released", r["reason"]
    r = _run("book", lambda s: _Stopped(s, 4, release=True))  # lifted, then let go where it was picked
    assert not r["success"] and r["phase"] == "lifted, not placed on the target", (r["phase"], r["reason"])
    task = get_task("book")
    layout = make_scene("book", 1, EvalParams(split="dev")).layout
    seated = dict(layout.poses, book=task.slot_T(layout))
    assert task.success(layout, WorldState(seated))[0]
    from scipy.spatial.transform import Rotation

    tipped = seated["book"].copy()
    tipped[:3, :3] = tipped[:3, :3] @ Rotation.from_euler("y", 20, degrees=True).as_matrix()
    assert not task.success(layout, WorldState(dict(seated, book=tipped)))[0]
    raised = seated["book"].copy()
    raised[2, 3] += 0.03
    ok, reason = task.success(layout, WorldState(dict(seated, book=raised)))
    assert not ok and "not seated" in reason


@pytest.mark.slow
def test_the_board_counts_as_swept_only_when_the_crumbs_reach_its_far_end():
    """The oracle sweeps the crumbs to the board's far end; a robot that does nothing, or that lifts the broom
    and puts it back without sweeping, fails. The predicate on crumbs
    placed by hand: where they start, 8 cm short of the strip, in it, past the far edge, off a side."""
    from geometry.se3 import make_T
    from sim_eval.robot.actors import NoopActor, OracleActor
    from sim_eval.robot.rollout import EvalParams, make_scene
    from sim_eval.tasks import get_task
    from sim_eval.tasks.base import WorldState
    from sim_eval.tasks.broom import BOARD_HX, BOARD_HY, BOARD_T, CRUMB_XY, CRUMBS

    r = _run("broom", lambda s: OracleActor(s))
    assert r["success"], r["reason"]
    r = _run("broom", lambda s: NoopActor(s, 10.0))
    assert not r["success"] and r["phase"] == "never closed the gripper", r["reason"]
    # lifted out of the basket, carried over the board, then put back: the stroke's three waypoints left out
    r = _run("broom", lambda s: _Stopped(s, 99, skip=(5, 6, 7)))
    assert not r["success"] and r["phase"] == "lifted, the crumbs not swept" and r["reason"].startswith("0 %"), r["reason"]

    task = get_task("broom")
    layout = make_scene("broom", 1, EvalParams(split="dev")).layout
    Tb = layout.poses["board"]

    def at(xy):
        return WorldState(dict(layout.poses, **{n: Tb @ make_T(np.eye(3), [x, y, BOARD_T]) for n, (x, y) in zip(CRUMBS, xy)}))

    assert not task.success(layout, WorldState(layout.poses))[0]
    assert not task.success(layout, at(np.c_[np.full(len(CRUMBS), BOARD_HX - 0.16), CRUMB_XY[:, 1]]))[0]
    assert task.success(layout, at(np.c_[np.full(len(CRUMBS), BOARD_HX - 0.05), CRUMB_XY[:, 1]]))[0]
    assert task.success(layout, at(np.c_[np.full(len(CRUMBS), BOARD_HX + 0.06), CRUMB_XY[:, 1]]))[0]
    assert not task.success(layout, at(np.c_[np.full(len(CRUMBS), BOARD_HX - 0.05), np.full(len(CRUMBS), BOARD_HY + 0.1)]))[0]
    most = np.c_[np.where(np.arange(len(CRUMBS)) < 14, BOARD_HX - 0.05, 0.0), CRUMB_XY[:, 1]]
    assert task.success(layout, at(most))[0]  # 14 of 20 = 70 %
    most[13, 0] = 0.0
    assert not task.success(layout, at(most))[0]


def test_the_recorded_broom_pushes_the_crumbs_ahead_of_it_whatever_order_times_are_asked():
    """The recording world's tool rule: no crumb moves before the stroke, every demonstration ends swept, and
    the crumbs at a time are the same whether the times before it were asked or not."""
    from sim_eval.recorder.demo import Demonstrator
    from sim_eval.tasks import get_task
    from sim_eval.tasks.base import WorldState
    from sim_eval.tasks.broom import CRUMBS

    task = get_task("broom")
    for seed in range(3):
        rng = np.random.default_rng(seed)
        layout = task.sample_layout(rng, 0.76)
        demo = Demonstrator(task, layout, rng, 0.5)
        t_stroke = demo.times[7]  # the stroke: keyframe 7 (0 the rest at the start), from times[7] to times[8]
        before = demo.state(t_stroke - 0.05).poses
        assert all(np.allclose(before[n], layout.poses[n]) for n in CRUMBS)
        fin = demo.final_state()
        ok, why = task.success(layout, WorldState(fin.poses, fin.joints))
        assert ok, why
        t = t_stroke + 0.37 * (demo.times[8] - t_stroke)  # part way along the stroke, off the rule's grid
        mid_after = demo.state(t).poses  # asked after the final state: stepped again from the start
        rng2 = np.random.default_rng(seed)
        task.sample_layout(rng2, 0.76)
        fresh = Demonstrator(task, layout, rng2, 0.5)
        for x in np.linspace(0.0, t, 7):  # asked in steps on the way
            walked = fresh.state(float(x)).poses
        moved = [n for n in CRUMBS if not np.allclose(mid_after[n], layout.poses[n])]
        assert 0 < len(moved) < len(CRUMBS)  # part way: some crumbs pushed, not yet all
        for n in CRUMBS:
            np.testing.assert_allclose(walked[n], mid_after[n], atol=1e-12)


def test_the_phone_depth_is_coarse_noisy_and_breaks_at_edges():
    from sim_eval.robot.phone import PhoneParams, sensor_images

    H, W = 480, 640
    depth = np.full((H, W), 1.0)
    depth[180:300, 260:380] = 0.8  # a box 20 cm in front of a wall 1 m away
    rgb = np.full((H, W, 3), 128, np.uint8)
    p = PhoneParams()
    img, d = sensor_images(rgb, depth, p, np.random.default_rng(0))
    flat = d[20:150, 20:200]
    assert abs(np.nanstd(flat) / p.depth_sigma_1m - 1.0) < 0.5  # ~1 cm at 1 m (upsampling smooths a little)
    assert np.isfinite(flat).all()  # no holes away from edges
    edge = np.isnan(d[170:310, 250:390])
    assert edge.any() and edge.mean() < 0.3  # holes at the box's edges only
    box = d[200:280, 280:360]
    assert abs(np.nanmedian(box) - 0.8) < 0.01
    assert abs(float((img.astype(float) - 128).std()) - p.rgb_noise_dn) < 0.5
    clean_rgb, clean_d = sensor_images(rgb, depth, PhoneParams(sensor=False), np.random.default_rng(0))
    assert clean_rgb is rgb and clean_d is depth


def test_novel_instances_look_and_measure_otherwise_and_stay_graspable():
    from sim_eval.robot.instances import MAX_GRIP_M, SCALE_RANGE, _narrowest, novel_instance
    from sim_eval.tasks import get_task
    from sim_eval.world.textures import texture

    for name in ("bread", "oven", "fruit"):
        task = get_task(name)
        novel = novel_instance(task, np.random.default_rng(1))
        assert novel.point_names() == task.point_names() and get_task(name) is task  # the registry's is untouched
        for a, b in zip(task.objects, novel.objects):
            s = b.geoms[0].size[0] / a.geoms[0].size[0]
            assert SCALE_RANGE[0] - 1e-9 <= s <= SCALE_RANGE[1] + 1e-9 or (a.movable and _narrowest(b) <= MAX_GRIP_M + 1e-9)
            if a.movable:
                assert _narrowest(b) <= max(MAX_GRIP_M, _narrowest(a)) + 1e-9
        for k in task.textures():
            old, new = texture(k, 0, task.looks, size=64), texture(k, 0, novel.looks, size=64)
            assert np.abs(old.astype(float) - new).mean() > 10.0, (name, k)


def test_dataset_figures_are_reported_on_held_out_demonstrations():
    from stages.report import markdown, summarise

    s = summarise({"ep0001": {"action_error_cm": 0.5}, "ep0050": {"action_error_cm": 0.9},
                   "ep0060-s1": {"action_error_cm": 1.1}}, {}, 3)
    assert s["figures_test"]["action_error_cm"]["median"] == 1.0 and s["figures_dev"]["action_error_cm"]["n"] == 1
    assert "| action label error (cm) | 1.00 |" in markdown("bread", s)
    few = summarise({"ep0001": {"action_error_cm": 0.5}}, {}, 1)  # a lab's first recordings: all dev
    assert not few["figures_test"] and "none is held out" in markdown("bread", few)


def _raised(dz, rows=range(5, 11)):
    """An edit of the erase oracle's plan: its row start, rows and steps between rows ``dz`` higher."""
    from sim_eval.tasks.base import Waypoint

    def edit(wps):
        out = list(wps)
        for i in rows:
            T = out[i].T_world_tcp.copy()
            T[2, 3] += dz
            out[i] = Waypoint(T, out[i].closed, out[i].duration_s)
        return out
    return edit


@pytest.mark.slow
def test_the_board_counts_as_wiped_only_when_most_ink_is_gone_and_the_board_stayed():
    """The oracle wipes the ink (three rows, the felt pressed 8 mm); doing nothing, wiping one row or two only,
    or wiping 1 cm above the board fail. The predicate on ink and boards placed by hand: 80 % wiped counts, 79 %
    does not, nor a board pushed 5 cm."""
    from geometry.se3 import make_T
    from sim_eval.robot.actors import NoopActor, OracleActor
    from sim_eval.robot.rollout import EvalParams, make_scene
    from sim_eval.tasks import get_task
    from sim_eval.tasks.base import WorldState
    from sim_eval.tasks.erase import INK, INK_Z, N_INK, WIPED_Z

    r = _run("erase", lambda s: OracleActor(s))
    assert r["success"], r["reason"]
    r = _run("erase", lambda s: NoopActor(s, 10.0))
    assert not r["success"] and r["phase"] == "never closed the gripper", r["reason"]
    r = _run("erase", lambda s: _Stopped(s, 99, skip=(7, 8, 9, 10)))  # the first row, then the eraser put down
    assert not r["success"] and r["phase"] == "lifted, the board not wiped", r["reason"]
    assert 20 <= int(r["reason"].split(" %")[0]) < 80, r["reason"]
    r = _run("erase", lambda s: _Stopped(s, 99, skip=(9, 10)))  # the first two rows of three
    assert not r["success"] and r["phase"] == "lifted, the board not wiped", r["reason"]
    r = _run("erase", lambda s: _Stopped(s, 99, edit=_raised(0.008 + 0.010)))
    assert not r["success"] and r["reason"].startswith("0 % of the ink wiped"), r["reason"]

    task = get_task("erase")
    layout = make_scene("erase", 1, EvalParams(split="dev")).layout

    def state(n_wiped, board_shift=0.0):
        poses = dict(layout.poses)
        for k, n in enumerate(INK):
            if k < n_wiped:
                poses[n] = poses[n] @ make_T(np.eye(3), [0.0, 0.0, WIPED_Z - INK_Z])
        if board_shift:
            poses = {n: make_T(np.eye(3), [board_shift, 0.0, 0.0]) @ T if n == "board" or n in INK else T
                     for n, T in poses.items()}
        return WorldState(poses)

    assert not task.success(layout, state(0))[0]
    need = int(np.ceil(0.8 * N_INK))
    assert task.success(layout, state(need))[0] and not task.success(layout, state(need - 1))[0]
    assert task.success(layout, state(N_INK, 0.045))[0]
    ok, why = task.success(layout, state(N_INK, 0.05))
    assert not ok and "pushed" in why, why


def test_the_recorded_eraser_wipes_what_its_pressed_pad_passes_whatever_order_times_are_asked():
    """The recording world's rule: no ink goes before the pad is down on the board, every demonstration ends
    wiped, a part of the ink is gone after the first row, and the ink at a time does not depend on which times
    were asked before."""
    from sim_eval.recorder.demo import Demonstrator
    from sim_eval.tasks import get_task
    from sim_eval.tasks.base import WorldState
    from sim_eval.tasks.erase import INK

    task = get_task("erase")
    for seed in range(3):
        rng = np.random.default_rng(seed)
        layout = task.sample_layout(rng, 0.76)
        demo = Demonstrator(task, layout, rng, 0.5)
        t_row = demo.times[7]  # keyframe 7 (0 the rest at the start): the first row, from times[7] to times[8]
        before = demo.state(t_row - 0.3).poses
        assert all(np.allclose(before[n], layout.poses[n]) for n in INK)
        fin = demo.final_state()
        ok, why = task.success(layout, WorldState(fin.poses, fin.joints))
        assert ok, why
        t = t_row + 0.61 * (demo.times[8] - t_row)  # part way along the first row, off the rule's grid
        mid_after = demo.state(t).poses
        rng2 = np.random.default_rng(seed)
        task.sample_layout(rng2, 0.76)
        fresh = Demonstrator(task, layout, rng2, 0.5)
        for x in np.linspace(0.0, t, 7):
            walked = fresh.state(float(x)).poses
        wiped = [n for n in INK if not np.allclose(mid_after[n], layout.poses[n])]
        assert 0 < len(wiped) < len(INK)  # part way: some wiped, not yet all
        for n in INK:
            np.testing.assert_allclose(walked[n], mid_after[n], atol=1e-12)


def test_ink_fixed_on_the_board_moves_with_it_and_touches_nothing():
    """``ObjectSpec.parent``: in the robot scene each ink cell is a body nested in the whiteboard's (no joint of
    its own) whose geoms never collide: the board slid and turned carries every cell, and none is in contact."""
    import mujoco

    from sim_eval.robot.rollout import EvalParams, make_scene
    from sim_eval.tasks.erase import INK

    s = make_scene("erase", 0, EvalParams(split="dev"))
    m, d = s.model, s.data
    ids = [m.body(n).id for n in INK]
    assert all(m.body_jntnum[b] == 0 and m.body_parentid[b] == m.body("board").id for b in ids)
    assert all(m.geom_contype[g] == 0 and m.geom_conaffinity[g] == 0 for b in ids for g in range(m.ngeom)
               if m.geom_bodyid[g] == b)
    before = {n: s.object_poses()[n] for n in ("board", *INK)}
    adr = m.jnt_qposadr[m.joint("board_free").id]
    d.qpos[adr:adr + 3] += [0.05, -0.02, 0.0]
    d.qpos[adr + 3:adr + 7] = [np.cos(0.1), 0.0, 0.0, np.sin(0.1)]
    mujoco.mj_forward(m, d)
    after = s.object_poses()
    T_move = after["board"] @ np.linalg.inv(before["board"])
    for n in INK:
        np.testing.assert_allclose(after[n], T_move @ before[n], atol=1e-9)
    for _ in range(50):
        s.step()
    assert not any(int(m.geom_bodyid[c.geom1]) in ids or int(m.geom_bodyid[c.geom2]) in ids for c in d.contact[:d.ncon])


def test_the_eraser_is_put_down_nearer_the_person_than_where_it_was_taken():
    """Both the person and the oracle let go of the eraser PUT_DOWN_X along the board's -x from where they
    took it (not back in its place, where letting go and the first grasp look alike to a policy)."""
    from sim_eval.robot.rollout import EvalParams, make_scene
    from sim_eval.tasks import get_task
    from sim_eval.tasks.erase import PUT_DOWN_X

    task = get_task("erase")
    for ep in range(3):
        layout = make_scene("erase", ep, EvalParams(split="dev")).layout
        x_board = layout.poses["board"][:3, 0]
        kfs = task.keyframes(layout, np.random.default_rng(ep))
        closes = [k for k in range(1, len(kfs)) if kfs[k].closure >= 1.0 > kfs[k - 1].closure]
        opens = [k for k in range(1, len(kfs)) if kfs[k].closure < 1.0 <= kfs[k - 1].closure]
        take, let_go = np.array(kfs[closes[0]].pos), np.array(kfs[opens[-1]].pos)
        d = let_go - take
        assert abs(d @ x_board + PUT_DOWN_X) < 0.003 and np.linalg.norm(d[:2] - (d @ x_board) * x_board[:2]) < 0.003
        wps = task.oracle_plan(layout, np.eye(4))  # any start pose: it only picks the yaw
        shut = [k for k in range(1, len(wps)) if wps[k].closed and not wps[k - 1].closed]
        opened = [k for k in range(1, len(wps)) if not wps[k].closed and wps[k - 1].closed]
        d = wps[opened[-1]].T_world_tcp[:3, 3] - wps[shut[0]].T_world_tcp[:3, 3]
        assert np.allclose(d, -PUT_DOWN_X * x_board, atol=1e-9)


@pytest.mark.slow
def test_the_towel_counts_as_folded_only_when_its_near_edge_lies_on_its_far_edge():
    """The oracle folds the towel (the hem along a half circle onto the far end); doing nothing, lifting the hem
    and dropping it in place, and letting go at 75 deg fail. The predicate on edges placed by hand: the near edge
    4 cm from the far edge and above it counts; 6 cm short, under it, or the far edge dragged 5 cm do not; the
    recording world's panels count folded at 175 deg and not at 90."""
    from sim_eval.robot.actors import NoopActor, OracleActor
    from sim_eval.robot.rollout import EvalParams, make_scene
    from sim_eval.tasks import get_task
    from sim_eval.tasks.base import Waypoint, WorldState
    from sim_eval.tasks.towel import GRID, far_edge_start

    r = _run("towel", lambda s: OracleActor(s))
    assert r["success"], r["reason"]
    r = _run("towel", lambda s: NoopActor(s, 10.0))
    assert not r["success"] and r["phase"] == "never closed the gripper", r["reason"]

    def lifted(wps):  # above the hem, down, close, then straight up 12 cm
        T = wps[2].T_world_tcp.copy()
        T[2, 3] += 0.12
        return wps[:3] + [Waypoint(T, True, 1.0)]

    r = _run("towel", lambda s: _Stopped(s, 4, release=True, edit=lifted))
    assert not r["success"] and r["phase"] == "lifted, not folded onto the far end", r["reason"]
    r = _run("towel", lambda s: _Stopped(s, 8, release=True))  # the half circle up to 75 deg, then let go
    assert not r["success"] and r["object_rise_cm"] > 10, r["reason"]

    task = get_task("towel")
    layout = make_scene("towel", 1, EvalParams(split="dev")).layout
    far0 = far_edge_start(layout)
    x_towel = layout.poses["towel"][:3, 0]

    def cloth(near, far):  # a robot scene's vertices: only the edges matter to the predicate
        v = np.repeat(far0[None], GRID, 0)
        v[0], v[-1] = near, far
        return WorldState(layout.poses, extras={"towel_vertices": v.reshape(-1, 3)})

    up = np.array([0.0, 0.0, 0.004])
    assert task.success(layout, cloth(far0 + up - 0.04 * x_towel, far0))[0]
    assert not task.success(layout, cloth(far0 + up - 0.06 * x_towel, far0))[0]
    assert not task.success(layout, cloth(far0 - up, far0))[0]
    ok, why = task.success(layout, cloth(far0 + up + 0.05 * x_towel, far0 + 0.05 * x_towel))
    assert not ok and "dragged" in why, why
    panels = lambda deg: WorldState(layout.poses, {"towel/near": np.radians(deg)})  # noqa: E731
    assert task.success(layout, panels(175))[0]
    assert not task.success(layout, panels(90))[0] and not task.success(layout, panels(0))[0]


def test_the_recorded_towel_folds_about_its_fold_line_under_the_pinch():
    """The recording world: the near half stays flat until the pinch closes, the pinch point follows the hem
    along a half circle about the fold line, and every demonstration ends folded, the hem laid FOLD_INSET_M
    inside the far edge at a full fold."""
    from sim_eval.recorder.demo import Demonstrator
    from sim_eval.tasks import get_task
    from sim_eval.tasks.base import WorldState
    from sim_eval.tasks.towel import FOLD_INSET_M, FOLD_X, HEM, HEM_R, PANEL_T, TOWEL_HX

    task = get_task("towel")
    for seed in range(3):
        rng = np.random.default_rng(seed)
        layout = task.sample_layout(rng, 0.76)
        demo = Demonstrator(task, layout, rng, 0.5)
        t0, t1 = demo.times[4], demo.times[5]  # keyframe 4 (0 the rest at the start): the fold
        assert demo.joints(t0 - 0.05)["towel/near"] == 0.0
        mid = demo.joints(0.5 * (t0 + t1))["towel/near"]
        assert 1.2 < mid < 1.9
        T = layout.poses["towel"]
        for t in np.linspace(t0, t1, 7):
            hem = demo.pinch_point(float(t))
            q = np.linalg.inv(T)[:3, :3] @ (hem - T[:3, 3])
            assert abs(np.hypot(q[0] - FOLD_X, q[2] - PANEL_T) - np.hypot(TOWEL_HX + FOLD_X, HEM_R - PANEL_T)) < 1e-9
            assert abs(q[1]) < 1e-9
            np.testing.assert_allclose(hem, task.site_world(layout, HEM, demo.joints(float(t))), atol=1e-9)
        fin = demo.final_state()
        ok, why = task.success(layout, WorldState(fin.poses, fin.joints))
        assert ok, why
    T = layout.poses["towel"]
    q = np.linalg.inv(T)[:3, :3] @ (task.site_world(layout, HEM, {"towel/near": np.pi}) - T[:3, 3])
    assert abs(q[0] - (TOWEL_HX - FOLD_INSET_M)) < 1e-9


def test_the_cloth_lies_on_the_table_hangs_from_its_hem_and_never_touches_the_robot():
    """The robot scene's towel: a flex whose vertices rest on the table, every contact bit apart from the
    robot's; the hem lifted 10 cm lifts the near edge with it while the far edge stays."""

    from sim_eval.robot.rollout import EvalParams, make_scene
    from sim_eval.tasks.towel import CLOTH_R, GRID, HEM_R

    s = make_scene("towel", 0, EvalParams(split="dev"))
    m, d = s.model, s.data
    for _ in range(250):
        s.step()
    v = s.world_state().extras["towel_vertices"].reshape(GRID, GRID, 3)
    h = s.layout.table_height
    assert np.all(np.abs(v[..., 2] - h - CLOTH_R) < 0.0015), v[..., 2].min() - h
    flex_bits = int(m.flex_contype[0]) | int(m.flex_conaffinity[0])
    root = m.body("panda_base").id
    robot = [g for g in range(m.ngeom) if int(m.body_rootid[m.geom_bodyid[g]]) == root]
    assert robot and all(not (int(m.geom_contype[g]) | int(m.geom_conaffinity[g])) & flex_bits for g in robot)
    far0 = v[-1].copy()
    adr = m.jnt_qposadr[m.joint("towel_hem_free").id]
    z0 = d.qpos[adr + 2]
    for k in range(400):  # the hem raised 10 cm over 0.8 s (its weight held by setting it)
        d.qpos[adr + 2] = z0 + 0.10 * min(1.0, k / 300)
        d.qvel[m.jnt_dofadr[m.joint("towel_hem_free").id]:][:6] = 0.0
        s.step()
    v = s.world_state().extras["towel_vertices"].reshape(GRID, GRID, 3)
    assert np.all(v[0, :, 2] > h + HEM_R + 0.08)
    assert np.max(np.linalg.norm(v[-1] - far0, axis=1)) < 0.01
