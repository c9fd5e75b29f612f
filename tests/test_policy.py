"""The point policy: fitting a tiny synthetic store, temporal aggregation, history windows, checkpoints."""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch

from pipeline.store import write_store
from policies.data import Samples, load_store, split_by_source, window
from policies.inference import Agent, Policy, TemporalAggregator
from policies.model import PointPolicy, PolicyConfig
from policies.trainer import TrainConfig, load_model, train


def _synthetic_store(path: Path, n_src: int = 8, copies: int = 2, N: int = 4, T: int = 30) -> None:
    """Actions that go in a straight line from a start point to the first object point, then close."""
    rng = np.random.default_rng(0)
    eps = {}
    for s in range(n_src):
        for k in range(copies + 1):
            pts = rng.uniform(-0.3, 0.3, (N, 3)) + [0, 0, 0.6]
            start = np.array([0.0, -0.2, 0.4]) + rng.normal(0, 0.02, 3)
            w = np.linspace(0, 1, T)[:, None]
            mid = (1 - w) * start + w * pts[0]
            a = np.c_[mid - [0.02, 0, 0], mid + [0.02, 0, 0], np.where(w[:, 0] > 0.8, 1.0, -1.0)]
            eid = f"ep{s:03d}" + (f"-a{k}" if k else "")
            eps[eid] = ({"object_points": pts.astype(np.float32), "actions": a.astype(np.float32),
                         "gravity": np.array([0.0, 1.0, 0.0], np.float32)},
                        {"source_episode": f"ep{s:03d}", "augmentation": "none" if k == 0 else {"seed": k}})
    write_store(path, eps, {"task": "synthetic", "content_key": "synthetic-v1", "point_names": [f"p{i}" for i in range(N)]})


def test_history_and_chunk_windows_are_clamped_at_both_ends():
    a = np.arange(5, dtype=float)[:, None].repeat(7, 1)
    h, c = window(a, 0, 3, 2)
    assert h[:, 0].tolist() == [0, 0, 0] and c[:, 0].tolist() == [1, 2]
    h, c = window(a, 4, 3, 2)
    assert h[:, 0].tolist() == [2, 3, 4] and c[:, 0].tolist() == [4, 4]
    h, c = window(a, 3, 3, 2)
    assert h[:, 0].tolist() == [1, 2, 3] and c[:, 0].tolist() == [4, 4]


def test_split_keeps_every_copy_of_a_demonstration_on_one_side(tmp_path):
    _synthetic_store(tmp_path / "s.zarr")
    st = load_store(tmp_path / "s.zarr")
    tr, va = split_by_source(st.episodes, 0.25, 0)
    assert {e.source for e in tr}.isdisjoint({e.source for e in va})
    assert va and all(not e.augmented for e in va) and len(tr) == 6 * 3


def test_temporal_aggregation_matches_a_hand_computed_weighted_mean():
    agg = TemporalAggregator(chunk=3, m=0.01)
    c0 = np.zeros((3, 7)); c0[:, 0] = [1, 2, 3]; c0[:, 6] = [-1, -1, 1]
    c1 = np.zeros((3, 7)); c1[:, 0] = [5, 6, 7]; c1[:, 6] = [1, 1, 1]
    c2 = np.zeros((3, 7)); c2[:, 0] = [9, 10, 11]; c2[:, 6] = [1, 1, 1]
    agg.add(0, c0)  # predicts steps 1..3
    agg.add(1, c1)  # 2..4
    agg.add(2, c2)  # 3..5
    w = np.exp(-0.01 * np.arange(3))  # i = 0: the oldest prediction
    a3 = agg.action(3)
    assert np.isclose(a3[0], (w @ [3, 6, 9]) / w.sum())
    assert a3[6] == 1.0
    agg2 = TemporalAggregator(chunk=3, axial=False)
    agg2.add(0, c0); agg2.add(1, -c1)
    a2 = agg2.action(2)  # gripper: (-1 * w0 + -1 * w1) / sum < 0 -> open
    assert np.isclose(a2[0], (w[:2] @ [2, -5]) / w[:2].sum()) and a2[6] == -1.0
    with pytest.raises(KeyError):
        agg2.action(2)  # consumed


def test_aggregating_the_first_steps_of_each_chunk_drops_the_far_predictions():
    c = [np.zeros((3, 7)) for _ in range(3)]
    for k, ch in enumerate(c):
        ch[:, 0] = 10 * k + np.arange(1, 4)  # chunk k predicts 10k + 1, 10k + 2, 10k + 3 for steps k+1 .. k+3
    full, two, one = (TemporalAggregator(chunk=3, m=0.01, steps=s) for s in (0, 2, 1))
    for agg in (full, two, one):
        for k, ch in enumerate(c):
            agg.add(k, ch)
    w = np.exp(-0.01 * np.arange(3))
    assert np.isclose(full.action(3)[0], (w @ [3, 12, 21]) / w.sum())  # step 3: every chunk's prediction
    assert np.isclose(two.action(3)[0], (w[:2] @ [12, 21]) / w[:2].sum())  # chunk 0's third action left out
    assert one.action(3)[0] == 21  # the newest chunk's first action alone
    with pytest.raises(KeyError):
        one.action(4)  # a one-step mean covers no step past the newest chunk's first
    with pytest.raises(ValueError, match="within 0..3"):
        TemporalAggregator(chunk=3, steps=4)


def test_axial_aggregation_keeps_the_closing_axis_of_predictions_that_swap_thumb_and_index():
    thumb, index = np.array([0.0, -0.02, 0.1]), np.array([0.0, 0.02, 0.1])
    a = np.concatenate([thumb, index, [1.0]])
    b = np.concatenate([index + [0.004, 0, 0], thumb + [0.004, 0, 0], [1.0]])  # the other labelling, shifted
    for axial in (True, False):
        agg = TemporalAggregator(chunk=2, axial=axial)
        agg.add(0, np.stack([a, a]))
        agg.add(1, np.stack([b, b]))
        first = agg.action(1)  # one prediction: as it is
        assert np.allclose(first, a)
        mixed = agg.action(2)  # a and b, w = exp(-0.01 i)
        w = np.exp(-0.01 * np.arange(2))
        half = mixed[3:6] - mixed[0:3]
        if axial:  # b enters swapped: the axis keeps its 4 cm length, the midpoint moves by b's shift
            assert np.allclose(half, index - thumb)
            assert np.isclose(0.5 * (mixed[0] + mixed[3]), w[1] * 0.004 / w.sum())
        else:  # the plain mean of opposite labellings: almost no axis left
            assert np.linalg.norm(half) < 0.001


@pytest.mark.parametrize("frame,head,orient", [("hand", "mlp", "camera"), ("camera", "mlp", "camera"),
                                               ("hand", "pointer", "camera"), ("hand", "pointer", "gravity")])
def test_training_fits_a_tiny_store_and_the_checkpoint_round_trips(tmp_path, frame, head, orient):
    _synthetic_store(tmp_path / "s.zarr")
    pcfg = PolicyConfig(width=48, layers=2, heads=2, dropout=0.0, frame=frame, head=head, orient=orient)
    tcfg = TrainConfig(steps=600, batch=64, lr=1e-3, warmup=20, eval_every=200, checkpoint_every=200, val_fraction=0.125,
                       point_noise_prob=0.0)
    run = train(tmp_path / "s.zarr", tmp_path / "runs", pcfg, tcfg, progress=False)
    log = json.loads((run / "losses.json").read_text())
    first, last = np.mean(log["train"][:10]), np.mean(log["train"][-20:])
    assert last < first / 5 and last < 2.0, (first, last)  # the hand frame starts 10x lower
    assert (run / "DONE").exists() and (run / "loss.png").exists()
    assert train(tmp_path / "s.zarr", tmp_path / "runs", pcfg, tcfg, progress=False) == run  # reused
    m1, m2 = load_model(run), load_model(run)
    p, h = torch.randn(3, 4, 3), torch.randn(3, 10, 7)
    assert torch.equal(m1(p, h), m2(p, h))
    # an agent runs closed loop: history filled with the start pose, one action per step
    agent = Agent(Policy(m1))
    st = load_store(tmp_path / "s.zarr")
    agent.reset(st.episodes[0].object_points, st.episodes[0].actions[0], st.episodes[0].gravity)
    acts = np.stack([agent.step() for _ in range(5)])
    assert acts.shape == (5, 7) and set(np.unique(acts[:, 6])) <= {-1.0, 1.0}


def test_interrupted_training_resumes_from_its_checkpoint(tmp_path, monkeypatch):
    _synthetic_store(tmp_path / "s.zarr")
    pcfg = PolicyConfig(width=32, layers=1, heads=2, dropout=0.0)
    tcfg = TrainConfig(steps=60, batch=32, checkpoint_every=20, eval_every=20)
    run_a = train(tmp_path / "s.zarr", tmp_path / "a", pcfg, tcfg, progress=False)  # uninterrupted
    # the same training, killed after its step-40 checkpoint, then started again
    real_step = torch.optim.AdamW.step
    calls = {"n": 0}

    def stop_after_41_steps(self, *a, **k):
        calls["n"] += 1
        if calls["n"] > 41:
            raise KeyboardInterrupt
        return real_step(self, *a, **k)

    monkeypatch.setattr(torch.optim.AdamW, "step", stop_after_41_steps)
    with pytest.raises(KeyboardInterrupt):
        train(tmp_path / "s.zarr", tmp_path / "b", pcfg, tcfg, progress=False)
    monkeypatch.setattr(torch.optim.AdamW, "step", real_step)
    run_dir = tmp_path / "b" / run_a.name
    assert (run_dir / "checkpoint.pt").exists() and not (run_dir / "DONE").exists()
    run_b = train(tmp_path / "s.zarr", tmp_path / "b", pcfg, tcfg, progress=False)
    wa = torch.load(run_a / "weights.pt", weights_only=True)
    wb = torch.load(run_b / "weights.pt", weights_only=True)
    assert all(torch.allclose(wa[k], wb[k], atol=1e-5) for k in wa)


@pytest.mark.parametrize("head,mid_spread,modes", [("mlp", False, 1), ("pointer", False, 1), ("pointer", True, 1),
                                                   ("mlp", False, 3), ("pointer", True, 4)])
def test_hand_frame_policy_is_translation_equivariant(head, mid_spread, modes):
    torch.manual_seed(0)
    m = PointPolicy(PolicyConfig(points=4, width=32, layers=1, heads=2, dropout=0.0, frame="hand", head=head,
                                 mid_spread=mid_spread, modes=modes)).eval()
    p, h = torch.randn(2, 4, 3), torch.randn(2, 10, 7)
    d = torch.tensor([0.3, -0.2, 0.5])
    shift = torch.cat([d, d, torch.zeros(1)])
    with torch.no_grad():
        a, b = m(p, h), m(p + d, h + shift)
    assert torch.allclose(b, a + shift, atol=1e-5)


@pytest.mark.parametrize("frame", ["hand", "camera"])
def test_pointer_head_grasps_at_the_point_it_selects_along_the_axis_it_selects(frame):
    """With the last layer set to put the midpoint on anchor k (an object point, or the last midpoint) and the
    half thumb-to-index vector at c times object point j about the centroid, every chunk step's thumb and
    index are exactly anchor k -/+ c (p_j - centroid)."""
    N, l, c = 4, 3, 0.3
    m = PointPolicy(PolicyConfig(points=N, chunk=l, width=32, layers=1, heads=2, dropout=0.0, frame=frame,
                                 head="pointer", mid_spread=False)).eval()
    p, h = torch.randn(2, N, 3), torch.randn(2, 10, 7)
    anchors = torch.cat([p, 0.5 * (h[:, -1:, 0:3] + h[:, -1:, 3:6])], 1)  # (B, N + 1, 3)
    last = m.head[-1]
    for k in range(N + 1):
        j = k % N
        with torch.no_grad():
            last.weight.zero_()
            bias = torch.zeros(l, PointPolicy._pointer_width(N))
            bias[:, k] = 60.0  # midpoint weights: anchor k
            bias[:, (N + 1) + 3 + j] = c  # half-vector coefficient on point j
            last.bias.copy_(bias.flatten())
            out = m(p, h)
        half = c * (p[:, j] - p.mean(1))
        mid = anchors[:, k]
        assert torch.allclose(out[..., 0:3], (mid - half)[:, None].expand(-1, l, -1), atol=1e-5)
        assert torch.allclose(out[..., 3:6], (mid + half)[:, None].expand(-1, l, -1), atol=1e-5)


def test_the_midpoints_spread_term_places_it_off_an_anchor_along_the_objects_own_axes():
    """mid_spread: with the midpoint on anchor k and its spread coefficient e on point j, the midpoint is
    anchor k + e (p_j - centroid): an offset that turns with the objects (rotating them rotates it)."""
    N, l, e = 4, 3, -0.7
    m = PointPolicy(PolicyConfig(points=N, chunk=l, width=32, layers=1, heads=2, dropout=0.0, frame="camera",
                                 head="pointer", mid_spread=True)).eval()
    width = PointPolicy._pointer_width(N, True)
    assert width == PointPolicy._pointer_width(N) + N
    p, h = torch.randn(2, N, 3), torch.randn(2, 10, 7)
    with torch.no_grad():
        m.head[-1].weight.zero_()
        bias = torch.zeros(l, width)
        bias[:, 1] = 60.0  # the midpoint's weights: object point 1
        bias[:, width - N + 2] = e  # its spread coefficient on point 2
        m.head[-1].bias.copy_(bias.flatten())
        out = m(p, h)
    mid = 0.5 * (out[..., 0:3] + out[..., 3:6])
    want = p[:, 1] + e * (p[:, 2] - p.mean(1))
    assert torch.allclose(mid, want[:, None].expand(-1, l, -1), atol=1e-5)
    from scipy.spatial.transform import Rotation

    R = torch.as_tensor(Rotation.from_euler("z", 40, degrees=True).as_matrix(), dtype=torch.float32)
    with torch.no_grad():
        turned = m(p @ R.T, h)  # the objects turned about the origin, where anchor 1 - e * spread still is
    mid_t = 0.5 * (turned[..., 0:3] + turned[..., 3:6])
    assert torch.allclose(mid_t, (want @ R.T)[:, None].expand(-1, l, -1), atol=1e-5)  # the offset turned too


def _rigid(seed: int) -> tuple[np.ndarray, np.ndarray]:
    from scipy.spatial.transform import Rotation

    return Rotation.random(random_state=seed).as_matrix(), np.random.default_rng(seed).normal(0, 0.5, 3)


def _move(points, actions, R, t):
    a = np.array(actions, float, copy=True)
    a[..., 0:3], a[..., 3:6] = a[..., 0:3] @ R.T + t, a[..., 3:6] @ R.T + t
    return points @ R.T + t, a


def test_gravity_frame_is_the_same_from_any_camera_pose():
    """The canonical frame of a scene seen from a camera moved by any rigid transform gives the same numbers
    (to 1e-9), its z axis is up, and the round trip back to the camera frame is exact."""
    from policies.frames import canonical_frame, from_canonical_action, to_canonical

    rng = np.random.default_rng(3)
    pts, acts = rng.uniform(-0.3, 0.3, (6, 3)) + [0, 0, 0.6], np.c_[rng.normal(0, 0.2, (5, 6)), np.ones(5)]
    g = np.array([0.1, 0.9, 0.3]) / np.linalg.norm([0.1, 0.9, 0.3])
    R0, o0 = canonical_frame(pts, acts[0], g)
    p0, a0 = to_canonical(pts, acts, R0, o0)
    assert np.allclose(R0 @ -g, [0, 0, 1], atol=1e-12) and np.allclose(R0 @ R0.T, np.eye(3), atol=1e-12)
    assert np.allclose(from_canonical_action(a0, R0, o0), acts, atol=1e-12)
    for seed in range(5):
        R, t = _rigid(seed)
        q, b = _move(pts, acts, R, t)
        R1, o1 = canonical_frame(q, b[0], R @ g)
        p1, a1 = to_canonical(q, b, R1, o1)
        assert np.allclose(p1, p0, atol=1e-9) and np.allclose(a1, a0, atol=1e-9)
    with pytest.raises(ValueError, match="gravity"):
        canonical_frame(pts, acts[0], np.zeros(3))


def test_gravity_oriented_agent_acts_the_same_in_any_camera_frame():
    """An agent with orient='gravity' fed a scene from a moved camera returns the moved actions."""
    torch.manual_seed(0)
    m = PointPolicy(PolicyConfig(points=4, width=32, layers=1, heads=2, dropout=0.0, head="pointer",
                                 orient="gravity")).eval()
    rng = np.random.default_rng(1)
    pts, start, g = rng.uniform(-0.3, 0.3, (4, 3)) + [0, 0, 0.6], np.r_[0.0, -0.2, 0.4, 0.04, -0.2, 0.4, -1.0], np.array([0, 1.0, 0])
    a = Agent(Policy(m))
    a.reset(pts, start, g)
    ref = np.stack([a.step() for _ in range(6)])
    R, t = _rigid(7)
    q, s = _move(pts, start, R, t)
    a.reset(q, s, R @ g)
    got = np.stack([a.step() for _ in range(6)])
    assert np.allclose(got, _move(np.zeros((1, 3)), ref, R, t)[1], atol=1e-4)
    with pytest.raises(ValueError, match="gravity"):
        a.reset(pts, start)



def test_closed_loop_check_finds_the_grasp_and_release_and_scores_a_perfect_policy_zero(tmp_path):
    """The grasp and release points of a hand-built action sequence; and a policy that replays the label
    exactly (a stand-in only for the network: the rollout, aggregation and scoring are the real ones) scores
    0 cm."""
    from policies.closed_loop import first_close, first_release, grasp_errors, grasp_point, release_point
    from policies.data import Episode

    T = 12
    mid = np.c_[np.linspace(0, 0.11, T), np.zeros(T), np.full(T, 0.5)]
    g = np.where((np.arange(T) >= 4) & (np.arange(T) < 9), 1.0, -1.0)
    acts = np.c_[mid - [0, 0.02, 0], mid + [0, 0.02, 0], g]
    assert first_close(acts) == 4 and first_release(acts) == 9
    assert np.allclose(grasp_point(acts), mid[4]) and np.allclose(release_point(acts), mid[9])
    assert first_close(np.c_[acts[:, :6], -np.ones(T)]) is None

    class Replay:  # predicts the label's next chunk from the step reached (its history's length)
        cfg = PolicyConfig(points=2, history=3, chunk=4, orient="camera")

        def __init__(self):
            self.t = 0

        def act(self, points, history):
            self.t += 1
            return acts[np.clip(np.arange(self.t, self.t + 4), 0, T - 1)]

    ep = Episode("e", "e", False, np.zeros((2, 3), np.float32), acts.astype(np.float32))
    r = grasp_errors(Replay(), [ep])
    assert r["grasp_error_cm_median"] < 1e-6 and r["release_error_cm_median"] < 1e-6 and r["never_closed"] == 0


def test_object_relative_closing_gives_one_sign_relative_to_the_grasped_object():
    """A slice (4 corners) at random yaws, grasped across its width with the person's sign flipping at a
    yaw threshold: after relabelling, thumb -> index points the same way relative to the slice's corners in
    every episode, and rigidly moved copies keep their source's choice."""
    from policies.data import Episode, object_relative_closing
    from scipy.spatial.transform import Rotation

    rng = np.random.default_rng(4)
    corners = np.array([[-0.05, -0.025, 0], [-0.05, 0.025, 0], [0.05, -0.025, 0], [0.05, 0.025, 0]])
    names = ["bread/fl", "bread/fr", "bread/bl", "bread/br", "plate/centre"]
    eps, yaws = [], []
    for k in range(40):
        yaw = rng.uniform(-np.pi, np.pi)
        R = Rotation.from_euler("z", yaw).as_matrix()
        c = np.array([rng.uniform(-0.2, 0.2), rng.uniform(-0.2, 0.2), 0.5])
        pts = np.vstack([corners @ R.T + c, [[0.3, 0.0, 0.5]]])
        width = R[:, 1] * (1.0 if np.cos(yaw) > 0 else -1.0)  # the person's sign: a step in the yaw
        mid = c + [0, 0, -0.01]
        acts = np.zeros((6, 7))
        acts[:, 0:3], acts[:, 3:6], acts[:, 6] = mid - 0.02 * width, mid + 0.02 * width, [-1, -1, 1, 1, 1, 1]
        eps.append(Episode(f"e{k}", f"e{k}", False, pts.astype(np.float32), acts.astype(np.float32)))
        yaws.append(yaw)
        G = Rotation.random(random_state=k).as_matrix()  # an augmented copy, rigidly moved
        eps.append(Episode(f"e{k}-a0", f"e{k}", True, (pts @ G.T + 0.1).astype(np.float32),
                           np.c_[acts[:, :3] @ G.T + 0.1, acts[:, 3:6] @ G.T + 0.1, acts[:, 6]].astype(np.float32)))
    out, info = object_relative_closing(eps, names)
    assert info["object"] == "bread" and 0 < info["swapped"] < len(eps)
    signs = [np.sign((e.actions[2, 3:6] - e.actions[2, 0:3]) @ (e.object_points[1] - e.object_points[0])) for e in out]
    assert len(set(signs)) == 1  # one sign relative to the slice's own fl -> fr direction
    before = [np.sign((e.actions[2, 3:6] - e.actions[2, 0:3]) @ (e.object_points[1] - e.object_points[0])) for e in eps]
    assert len(set(before)) == 2  # the labels had both
    for e0, e1 in zip(out, eps):  # only exchanged, never moved
        assert np.allclose(0.5 * (e0.actions[:, :3] + e0.actions[:, 3:6]), 0.5 * (e1.actions[:, :3] + e1.actions[:, 3:6]))


def _line_demo(times: np.ndarray, close_at: float) -> np.ndarray:
    """Tips 4 cm apart along y, their midpoint at x = 0.3 t (m) for each time t in [0, 1] (any spacing),
    closed (+1) from ``close_at`` on: (T, 7)."""
    mid = np.stack([0.3 * times, np.zeros_like(times), np.full_like(times, 0.5)], 1)
    a = np.concatenate([mid - [0, 0.02, 0], mid + [0, 0.02, 0], np.where(times >= close_at, 1.0, -1.0)[:, None]], 1)
    return a


def test_waypoints_are_one_step_apart_along_the_path_whatever_the_speed():
    from policies.waypoints import resample_by_path

    even = _line_demo(np.linspace(0, 1, 41), close_at=0.25)
    warped = _line_demo(np.linspace(0, 1, 61) ** 2, close_at=0.25)  # slow, then fast: the same path (both
    # have a sample at t = 0.25)
    r_even, r_warped = (resample_by_path(a, 0.02, smooth_steps=0) for a in (even, warped))
    assert np.allclose(r_even, r_warped, atol=1e-6)  # the clock is gone
    x = 0.5 * (r_even[:, 0] + r_even[:, 3])
    assert x[0] == 0 and np.isclose(x[-1], 0.3)  # the first and the last action kept
    gaps = np.diff(x)
    assert np.all(gaps >= 0.02 / 3 - 1e-6) and np.all(gaps <= 0.02 * 4 / 3 + 1e-6)
    assert np.sum(np.isclose(gaps, 0.02)) >= len(gaps) - 3  # uniform but beside the gripper's change and the end
    k = int(np.argmax(r_even[:, 6] > 0))  # the gripper changes once, exactly where the demonstration's did
    assert np.isclose(x[k], 0.075) and np.all(r_even[:k, 6] < 0) and np.all(r_even[k:, 6] > 0)
    assert np.allclose(r_even[:, 3:6] - r_even[:, 0:3], [0, 0.04, 0])  # the tips stay 4 cm apart


def test_closing_in_place_counts_as_travel_and_noise_does_not():
    from policies.waypoints import path_length, resample_by_path

    a = np.zeros((21, 7))
    half = np.linspace(0.04, 0.01, 21)  # the tips close from 8 to 2 cm apart, the midpoint still
    a[:, 1], a[:, 4], a[:, 6] = -half, half, np.where(np.arange(21) >= 15, 1.0, -1.0)
    assert np.isclose(path_length(a, 0)[-1], 0.03)  # each tip moves 3 cm
    r = resample_by_path(a, 0.005, smooth_steps=0)
    assert len(r) >= 6 and np.isclose(r[-1, 4], 0.01) and np.diff(r[:, 6] > 0).sum() == 1
    rng = np.random.default_rng(0)
    still = np.tile(a[:1], (60, 1)) + np.concatenate([rng.normal(0, 0.005, (60, 6)), np.zeros((60, 1))], 1)
    assert path_length(still, 1.0)[-1] < 0.6 * path_length(still, 0)[-1]  # smoothing discounts jitter
    with pytest.raises(ValueError, match="> 0"):
        resample_by_path(a, 0.0)


def test_the_mixture_head_acts_on_its_most_probable_mode_and_scores_the_mixtures_likelihood():
    """Two modes set by hand (the last layer's biases): mode 0 every position at +a, mode 1 at -a, mode 1 the
    more probable. The action is mode 1's chunk, not the mean of the two; the loss of a target at +a is the
    mixture's negative log-likelihood computed here by hand (each dimension weighted as the fixed-sigma loss
    weights it), and it is far lower than the deterministic loss of the more probable mode alone."""
    N, l, a = 4, 2, 0.05
    cfg = PolicyConfig(points=N, chunk=l, width=32, layers=1, heads=2, dropout=0.0, frame="camera", head="mlp",
                       modes=2)
    m = PointPolicy(cfg).eval()
    per = m.mode_width + 1 + 6
    assert m.head[-1].out_features == 2 * per
    bias = torch.zeros(2, per)
    for k, (sign, logit) in enumerate(((1.0, 0.0), (-1.0, 1.0))):
        chunk = torch.full((l, 7), sign * a)
        chunk[:, 6] = 1.0
        bias[k, :m.mode_width] = chunk.flatten()
        bias[k, m.mode_width] = logit
        bias[k, m.mode_width + 1:] = 0.0  # log-sigma halfway between its bounds
    with torch.no_grad():
        m.head[-1].weight.zero_()
        m.head[-1].bias.copy_(bias.flatten())
    p, h = torch.randn(3, N, 3), torch.randn(3, 10, 7)
    with torch.no_grad():
        act = m(p, h)
        y = torch.full((3, l, 7), a)
        y[..., 6] = 1.0
        loss, _ = m.training_loss(p, h, y)
    assert torch.allclose(act[..., :6], torch.full((3, l, 6), -a)) and torch.allclose(act[..., 6], torch.ones(3, l))
    from policies.model import LOG_SIGMA_MAX, LOG_SIGMA_MIN

    log_s = np.array([0.5 * (LOG_SIGMA_MIN + LOG_SIGMA_MAX)] * 6 + [np.log(cfg.sigma)])
    c = np.array([cfg.position_weight / 6] * 6 + [cfg.gripper_weight]) * 7
    ll = []
    for mu in (a, -a):
        err = np.array([a - mu] * 6 + [0.0])
        ll.append(l * np.sum(c * (-0.5 * (err / np.exp(log_s)) ** 2 - log_s - 0.5 * np.log(2 * np.pi))))
    log_pi = np.log(np.exp([0.0, 1.0]) / np.exp([0.0, 1.0]).sum())
    want = -np.logaddexp(log_pi[0] + ll[0], log_pi[1] + ll[1]) / (l * 7)
    assert abs(float(loss) - want) < 1e-4 * max(1.0, abs(want))
    det, _ = m.loss(act, y)  # the release's loss of the chosen mode: the target is 2a away
    assert float(loss) < float(det) - 1.0


def test_embedding_scale_is_a_rescaling_of_the_input_maps():
    """embed_scale k multiplies the positions entering the embeddings: a policy with scale k and input maps
    whose position weights are divided by k computes exactly what the unscaled one does."""
    torch.manual_seed(0)
    cfg = PolicyConfig(points=4, width=32, layers=1, heads=2, dropout=0.0)
    a = PointPolicy(cfg).eval()
    b = PointPolicy(PolicyConfig(**{**cfg.to_dict(), "embed_scale": 10.0})).eval()
    b.load_state_dict(a.state_dict())
    with torch.no_grad():
        b.point_in.weight /= 10.0
        b.action_in.weight[:, :6] /= 10.0
    p, h = torch.randn(2, 4, 3), torch.randn(2, 10, 7)
    with torch.no_grad():
        assert torch.allclose(a(p, h), b(p, h), atol=1e-5)
        assert not torch.allclose(a(p, h), PointPolicy(cfg).eval()(p, h), atol=1e-3)


def test_a_run_written_before_the_newer_policy_fields_loads_as_it_was_trained(tmp_path):
    """A config.json without ``modes`` or ``embed_scale`` is read as the deterministic, unscaled policy it was."""
    cfg = PolicyConfig(points=4, width=32, layers=1, heads=2, dropout=0.0)
    m = PointPolicy(cfg)
    old = {k: v for k, v in cfg.to_dict().items() if k not in ("modes", "embed_scale")}
    (tmp_path / "config.json").write_text(json.dumps({"policy": old}))
    torch.save(m.state_dict(), tmp_path / "weights.pt")
    loaded = load_model(tmp_path)
    assert loaded.cfg.modes == 1 and loaded.cfg.embed_scale == 1.0
    p, h = torch.randn(2, 4, 3), torch.randn(2, 10, 7)
    with torch.no_grad():
        assert torch.equal(loaded(p, h), m.eval()(p, h))
