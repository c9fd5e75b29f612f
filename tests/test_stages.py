"""Processing stages with known answers: synthetic geometry, planted outliers, warped images."""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from geometry import se3
from geometry.camera import pinhole
from sim_eval.world.hand import HandShape, keypoints_palm
from sim_eval.recorder.record import RecordParams, rgb_camera
from stages.actions import ActionParams, gripper_from_distance, moving_majority
from stages.augment import AugmentParams, augment_episode
from stages.correspondence import CorrespondenceParams, map_labels, refine_points
from stages.labels import Labels
from stages.matching import _plausible, apply_homography, local_area_scale
from stages.epipolar_filter import EpipolarParams, filter_track
from stages.episode import EpisodeParams, select_frames
from geometry.rigid import kabsch
from stages.hand_fusion import fuse_keypoints, offset_statistics, palm_frame, shrink
from stages.outliers import mad_reject
from stages.shapes import ShapeParams, complete, object_shapes
from stages.shapes import kabsch as kabsch_rt
from stages.tracking import LucasKanadeParams, lucas_kanade
from stages.triangulate import TriangulateParams, triangulate_linear, triangulate_track

REPO = Path(__file__).resolve().parents[1]
FISHEYE = rgb_camera(RecordParams(width=512))


def _random_T(rng, scale=0.3):
    return se3.make_T(Rotation.random(random_state=rng).as_matrix(), rng.normal(0, scale, 3))


def _hand(rng, n=1):
    kp = keypoints_palm(HandShape(float(rng.uniform(0.85, 1.15))), float(rng.uniform(0, 1)))
    return np.stack([se3.apply(_random_T(rng), kp[None])[0] + [0, 0, 0.5] for _ in range(n)])


# ---------------------------------------------------------------- hand fusion
def test_palm_frame_is_a_rigid_frame_that_moves_with_the_hand():
    rng = np.random.default_rng(0)
    kp = _hand(rng, 5)
    T = palm_frame(kp)
    R = T[:, :3, :3]
    assert np.allclose(R @ np.swapaxes(R, 1, 2), np.eye(3), atol=1e-12)
    assert np.allclose(np.linalg.det(R), 1.0)
    assert np.allclose(T[:, :3, 3], kp[:, [1, 5, 9]].mean(1))
    G = _random_T(rng)
    assert np.allclose(palm_frame(se3.apply(G, kp[0][None])[0]), G @ T[0], atol=1e-12)


def test_fuse_keypoints_recovers_the_truth_from_a_wrongly_placed_model_hand():
    rng = np.random.default_rng(1)
    T_len = 12
    truth_world = _hand(rng, T_len)  # (T, 21, 3)
    T_world_cam = np.stack([_random_T(rng, 0.5) for _ in range(T_len)])
    truth_cam = se3.apply(se3.inv(T_world_cam), truth_world)
    # the model: the right shape under a wrong rigid transform per frame
    wrong = np.stack([_random_T(rng, 0.2) for _ in range(T_len)])
    kp_model = se3.apply(wrong, truth_cam)
    fused = fuse_keypoints(kp_model, palm_frame(truth_cam), T_world_cam)
    truth_cam0 = se3.apply(se3.inv(T_world_cam[0]), truth_world)
    assert np.max(np.abs(fused - truth_cam0)) < 1e-9


def test_kabsch_recovers_a_rigid_transform():
    rng = np.random.default_rng(2)
    P = rng.normal(size=(4, 21, 3))
    G = np.stack([_random_T(rng) for _ in range(4)])
    assert np.allclose(kabsch(P, se3.apply(G, P)), G, atol=1e-10)


def _model_offsets(rng, bias, frames=100, tau_frames=0.0):
    """offsets_t = model - MPS = -bias + the hand model's per-frame error (lateral 2 cm, depth 8 cm; AR(1) with
    time constant ``tau_frames`` frames when > 0) with 5 % gross failures."""
    w = rng.normal(0, 1, (frames, 3)) * [0.02, 0.02, 0.08]
    if tau_frames > 0:
        a = np.exp(-1.0 / tau_frames)
        for t in range(1, frames):
            w[t] = a * w[t - 1] + np.sqrt(1 - a * a) * w[t]
    w[rng.random(frames) < 0.05] += rng.normal(0, 0.5, 3)
    return w - bias


def test_offset_statistics_measure_a_constant_placement_error_and_its_uncertainty():
    rng = np.random.default_rng(3)
    z = []
    for _ in range(200):
        bias = rng.normal(0, 0.008, 3)
        mu, cov, n_eff = offset_statistics(_model_offsets(rng, bias))
        assert 60 < n_eff <= 100  # the failures (5 %) are left out
        z.append((mu + bias) / np.sqrt(np.diag(cov)))
    z = np.array(z)
    assert np.all(np.abs(z.mean(0)) < 0.25) and np.all(np.abs(z.std(0) - 1.0) < 0.2)  # unbiased, honest spread
    assert np.all(shrink(np.ones(3), np.eye(3), 0.0) == 0.0)  # no prior spread: no correction


def test_offset_statistics_trust_persistent_model_errors_less():
    """A random walk (errors that persist over frames) has few effective samples: a wider covariance."""
    rng = np.random.default_rng(4)
    white = rng.normal(0, 0.02, (200, 3))
    walk = np.cumsum(rng.normal(0, 0.004, (200, 3)), 0)
    _, c_white, n_white = offset_statistics(white + 0.01)
    _, c_walk, n_walk = offset_statistics(walk - walk.mean(0) + 0.01)
    assert n_walk < 0.2 * n_white
    assert np.trace(c_walk) > np.trace(c_white)


@pytest.mark.parametrize("bias_sigma, tau_frames", [(0.004, 0.0), (0.015, 0.0), (0.008, 7.5)])
def test_the_learnt_prior_keeps_labels_no_worse_under_other_error_models(bias_sigma, tau_frames):
    """MPS bias 4 mm or 15 mm, or hand-model errors correlated over half a second (7.5 frames at 15 fps): the
    prior is learnt from the demonstrations, and the corrected placement is no worse than MPS's own."""
    from stages.mps_prior import prior_spread

    rng = np.random.default_rng(int(1000 * bias_sigma + tau_frames))
    biases = rng.normal(0, bias_sigma, (60, 3))
    stats = [offset_statistics(_model_offsets(rng, b, tau_frames=tau_frames)) for b in biases]
    sigma = prior_spread(np.stack([m for m, _, _ in stats]), np.stack([c for _, c, _ in stats]))
    after = np.array([shrink(m, c, sigma) + b for (m, c, _), b in zip(stats, biases)])  # residual MPS error
    rms_before, rms_after = np.sqrt((biases ** 2).sum(1).mean()), np.sqrt((after ** 2).sum(1).mean())
    assert rms_after <= rms_before, (rms_before, rms_after, sigma)
    assert np.all(sigma < 3 * bias_sigma)  # the learnt spread is of the right order, not a fixed number


def _oven_like(rng, n_demos=20, noise=0.003):
    """(demos (E, 7, 3) in random camera frames, names, the true shape (7, 3)): a 6-point box object and a
    1-point object (no shape)."""
    box = np.array([[0, 0, 0], [0.3, 0, 0], [0, 0.2, 0], [0.3, 0.2, 0], [0, 0, 0.15], [0.3, 0.2, 0.15]], float)
    names = [f"oven/p{k}" for k in range(6)] + ["fruit/top"]
    demos = []
    for _ in range(n_demos):
        T = _random_T(rng)
        pts = np.vstack([se3.apply(T, box[None])[0], rng.normal(0, 0.3, (1, 3))])
        demos.append(pts + rng.normal(0, noise, pts.shape))
    return np.array(demos), names, box


def test_object_shapes_recover_the_layout_from_demonstrations_in_random_frames():
    rng = np.random.default_rng(11)
    demos, names, box = _oven_like(rng)
    demos[3, 2] = np.nan  # a demonstration that missed a point does not count for that object
    demos[5, 4] += [0.2, 0.0, 0.0]  # a gross error in one demonstration: the median ignores it
    shapes = object_shapes(demos, names)
    assert set(shapes) == {"oven"}  # one point is no shape
    s = shapes["oven"]
    assert s.demonstrations == 19 and s.indices.tolist() == list(range(6))
    R, t = kabsch_rt(s.points, box)
    assert np.abs(s.points @ R.T + t - box).max() < 0.004


def test_completion_puts_back_missing_and_disagreeing_points_and_leaves_the_rest():
    rng = np.random.default_rng(12)
    demos, names, box = _oven_like(rng)
    shapes = object_shapes(demos, names)
    T = _random_T(rng)
    truth = np.vstack([se3.apply(T, box[None])[0], [[0.1, 0.2, 0.5]]])
    seen = truth.copy()
    seen[1] = np.nan  # not measured
    seen[4] += [0.0, 0.0, 0.3]  # a depth that fell on the wall behind
    conf = np.ones(7)
    conf[5] = 0.1  # its group was not found: not trusted, replaced
    done, replaced, residual = complete(seen, conf, shapes, ShapeParams(refit=False))
    assert replaced.tolist() == [False, True, False, False, True, True, False]
    assert np.abs(done - truth).max() < 0.01
    assert np.array_equal(done[[0, 2, 3, 6]], seen[[0, 2, 3, 6]])  # measured and agreeing: kept as measured
    refit, replaced_refit, _ = complete(seen, conf, shapes, ShapeParams())  # the default: all from the fit
    assert np.array_equal(replaced_refit, replaced) and np.abs(refit - truth).max() < 0.01
    assert np.array_equal(refit[6], seen[6])  # a point without a shape stays as measured
    assert residual[4] > 0.25 and np.isnan(residual[1]) and np.isnan(residual[6])
    # with only two agreeing points nothing can be trusted: the missing point stays missing
    few = seen.copy()
    few[[2, 3]] = np.nan
    done, replaced, _ = complete(few, conf, shapes, ShapeParams())
    assert not replaced.any() and np.isnan(done[1]).all()


def test_refit_averages_the_errors_of_the_agreeing_points():
    """Measured points with 8 mm of noise each: the fitted shape (from 40 demonstrations) is closer to the truth."""
    rng = np.random.default_rng(13)
    demos, names, box = _oven_like(rng, n_demos=40, noise=0.008)
    shapes = object_shapes(demos, names)
    before, after = [], []
    for _ in range(50):
        truth = np.vstack([se3.apply(_random_T(rng), box[None])[0], [[0.1, 0.2, 0.5]]])
        seen = truth + np.vstack([rng.normal(0, 0.008, (6, 3)), np.zeros((1, 3))])
        done, replaced, _ = complete(seen, np.ones(7), shapes, ShapeParams(inlier_m=0.05, replace_m=0.05))
        assert not replaced.any()
        before.append(np.linalg.norm(seen - truth, axis=1)[:6].mean())
        after.append(np.linalg.norm(done - truth, axis=1)[:6].mean())
    assert np.mean(after) < 0.8 * np.mean(before)


# ---------------------------------------------------------------- actions and episodes
def test_gripper_closes_below_seven_centimetres_with_a_moving_majority():
    d = np.array([0.10] * 10 + [0.05] * 10 + [0.10] + [0.05] * 5 + [0.10] * 10)  # one open blip inside
    g = gripper_from_distance(d, np.ones(len(d), bool), 15.0, ActionParams())
    assert np.all(g[:9] == -1) and np.all(g[11:26] == 1) and np.all(g[-8:] == -1)
    assert set(np.unique(g)) == {-1.0, 1.0}
    assert moving_majority(np.array([1, 0, 1], bool), np.array([True, False, True]), 3).all()


def test_episode_drops_stationary_points_and_keeps_gripper_changes():
    a = np.zeros((6, 7))
    a[:, 6] = -1
    a[:, 0] = a[:, 3] = [0.0, 0.002, 0.004, 0.03, 0.031, 0.06]
    a[4, 6] = 1  # a gripper change at a stationary point is kept
    keep = select_frames(a, np.ones(6, bool), EpisodeParams())
    assert keep.tolist() == [0, 3, 4, 5]
    assert select_frames(a, np.ones(6, bool), EpisodeParams(subsample=2)).tolist() == [0, 4]


def test_mad_rule_rejects_the_planted_demonstration():
    rng = np.random.default_rng(3)
    dist = 0.3 + rng.normal(0, 0.01, (30, 6))
    dist[7, :3] += 0.4  # three points far off
    dist[9, 0] += 0.4  # one point only: kept (the rule needs two)
    rejected, exceed, thr, _ = mad_reject(dist, k=3.0, min_points=2)
    assert rejected[7] and not rejected[9]
    assert rejected.sum() <= 2
    assert exceed[7, :3].all()


def test_a_decisive_point_rejects_alone_and_an_unknown_name_is_an_error():
    """The grasped object's one point far from the grasp (a fruit's top triangulated 7 cm deep) drops its
    demonstration alone once named ``decisive``; the other points keep needing two."""
    from stages.outliers import MadParams, outliers

    rng = np.random.default_rng(4)
    dist = 0.02 + rng.normal(0, 0.002, (30, 4))
    dist[5, 0] += 0.05  # the grasped point only
    dist[6, 2] += 0.05  # another point only
    rejected, _, _, _ = mad_reject(dist, k=3.0, min_points=2, decisive=np.array([True, False, False, False]))
    assert rejected[5] and not rejected[6] and rejected.sum() == 1
    assert not mad_reject(dist, k=3.0, min_points=2)[0][5]  # without it: kept
    out = outliers.fn(_episode_inputs(dist), MadParams(k=3.0, decisive=("p0",)))
    assert "a decisive point" in out["ep0005"].drop and out["ep0006"].drop is None
    with pytest.raises(ValueError, match="decisive names"):
        outliers.fn(_episode_inputs(dist), MadParams(k=3.0, decisive=("target/top",)))


class _Entry(dict):
    """A cache entry as a stage sees it: arrays by name, and attrs."""

    def __init__(self, arrays, attrs):
        super().__init__(arrays)
        self.attrs = attrs


def _episode_inputs(dist: np.ndarray) -> dict:
    """Fan-in inputs for ``outliers``: demonstration d's point n at distance dist[d, n] from its grasp."""
    inputs = {}
    for d, row in enumerate(dist):
        acts = np.zeros((5, 7))
        acts[:, :3] = [0.0, 0.0, 0.5]  # thumb and index together: the grasp midpoint is (0, 0, 0.5)
        acts[:, 3:6] = [0.0, 0.0, 0.5]
        pts = np.array([[r, 0.0, 0.5] for r in row])
        inputs[f"ep{d:04d}"] = {"episode": _Entry({"object_points": pts, "actions": acts},
                                                  {"point_names": [f"p{n}" for n in range(dist.shape[1])],
                                                   "first_grasp": 2})}
    return inputs


def test_fan_in_rules_below_their_minimum_keep_every_demonstration_and_say_so():
    """A lab's first 3 recordings: the MAD rule (k = 1) would drop good ones by chance; below
    outliers.min_demonstrations it keeps them and says why. From 10 on it runs and catches a planted one."""
    from pipeline.stage import TASK_LEVEL
    from stages.outliers import MadParams, outliers
    from stages.shapes import shapes

    rng = np.random.default_rng(5)
    dist = 0.3 + rng.normal(0, 0.01, (3, 6))
    forced = outliers.fn(_episode_inputs(dist), MadParams(min_demonstrations=3))
    assert sum(o.drop is not None for e, o in forced.items() if e != TASK_LEVEL) >= 1  # what happened to that lab
    out = outliers.fn(_episode_inputs(dist), MadParams())
    assert all(o.drop is None for o in out.values())
    assert out[TASK_LEVEL].attrs["skipped"].startswith("MAD rule not applied: 3 demonstrations < ")
    dist = 0.3 + rng.normal(0, 0.01, (12, 6))
    dist[4] += 0.2
    out = outliers.fn(_episode_inputs(dist), MadParams())
    assert out["ep0004"].drop and "skipped" not in out[TASK_LEVEL].attrs
    # mean shapes: an object measured whole in fewer demonstrations than the minimum gets none and is named
    names = ["box/a", "box/b", "box/c", "box/d"]
    layout = np.array([[0, 0, 0], [0.1, 0, 0], [0, 0.08, 0], [0.05, 0.05, 0.03]])

    def tri(n):
        return {f"ep{d:04d}": {"triangulate": _Entry({"object_points": layout + [0, 0, 0.5 + 0.01 * d],
                                                      "ok": np.ones(4, bool)}, {"point_names": names, "failed": []})}
                for d in range(n)}

    few = shapes.fn(tri(2), ShapeParams())
    assert "no mean shape: all its points measured in 2 demonstrations" in few[TASK_LEVEL].attrs["unshaped"]["box"]
    assert np.isnan(few[TASK_LEVEL].arrays["shape"]).all()
    enough = shapes.fn(tri(4), ShapeParams())
    assert "unshaped" not in enough[TASK_LEVEL].attrs and np.isfinite(enough[TASK_LEVEL].arrays["shape"]).all()
    assert not shapes.fn(tri(4), ShapeParams(min_demonstrations=5))[TASK_LEVEL].attrs["objects"]


def test_augmented_copies_move_points_and_actions_rigidly_and_reproducibly():
    rng = np.random.default_rng(4)
    pts, acts = rng.normal(size=(9, 3)), np.c_[rng.normal(size=(20, 6)), np.sign(rng.normal(size=20))]
    p = AugmentParams(copies=5, point_noise_prob=0.0)
    P, A, R, t, seeds = augment_episode(pts, acts, "ep0001", p)
    assert P.shape == (6, 9, 3) and A.shape == (6, 20, 7) and seeds[0] is None
    d0 = np.linalg.norm(pts[:, None] - acts[None, :, :3], axis=-1)
    for k in range(1, 6):
        assert np.allclose(np.linalg.norm(P[k][:, None] - A[k][None, :, :3], axis=-1), d0, atol=1e-5)
        angle = np.degrees(np.linalg.norm(Rotation.from_matrix(R[k]).as_rotvec()))
        assert angle <= 30.0 + 1e-6 and np.all(np.abs(t[k]) <= 0.5)
        assert np.array_equal(A[k][:, 6], acts[:, 6])
    P2, A2, *_ = augment_episode(pts, acts, "ep0001", p)
    assert np.array_equal(P, P2) and np.array_equal(A, A2)
    P0, *_ = augment_episode(pts, acts, "ep0001", AugmentParams(copies=0))
    assert P0.shape == (1, 9, 3)


# ---------------------------------------------------------------- triangulation and the epipolar filter
def _track(rng, V=50, sigma=0.5, outliers=0.3, camera=FISHEYE, baseline=0.25):
    X = np.array([rng.uniform(-0.1, 0.1), rng.uniform(-0.05, 0.1), rng.uniform(0.4, 0.7)])
    T = np.stack([se3.look_at(np.array([-baseline / 2 + baseline * i / (V - 1), rng.normal(0, 0.04 * baseline), 0.0]),
                              X + rng.normal(0, 0.03, 3), up=np.array([0, -1.0, 0])) for i in range(V)])
    T = se3.inv(T[0])[None] @ T
    uv, ok = camera.project(se3.apply(se3.inv(T), np.repeat(X[None, None], V, 0))[:, 0])
    assert ok.all()
    obs = uv + rng.normal(0, sigma, uv.shape)
    bad = rng.random(V) < outliers
    obs[bad] += rng.choice([-1, 1], (bad.sum(), 2)) * rng.uniform(15, 60, (bad.sum(), 2))
    return X, T, obs, bad


@pytest.mark.parametrize("camera", [FISHEYE, pinhole(400, 400, 255.5, 255.5, 512, 512)], ids=["fisheye", "pinhole"])
def test_triangulation_recovers_known_points_despite_gross_outliers(camera):
    rng = np.random.default_rng(5)
    errs, lin = [], []
    for _ in range(20):
        X, T, obs, bad = _track(rng, camera=camera)
        r = triangulate_track(obs, T, camera)
        assert r.ok, r.reason
        errs.append(np.linalg.norm(r.point_cam0 - X))
        lin.append(np.linalg.norm(triangulate_linear(obs[None], T, camera)[0] - X))
        assert (r.inliers & bad).sum() == 0  # no gross outlier accepted
        assert r.inliers[~bad].mean() > 0.9
        assert r.reproj_error_px < 1.5 and r.covariance.shape == (3, 3)
    assert np.median(errs) < 0.004  # metres
    assert np.median(lin) > 5 * np.median(errs)  # the plain linear method is wrecked by the outliers


def test_triangulation_flags_too_little_motion_and_is_reproducible():
    rng = np.random.default_rng(6)
    X, T, obs, _ = _track(rng, baseline=0.004, outliers=0.0)
    r = triangulate_track(obs, T, FISHEYE)
    assert not r.ok and "too little motion" in r.reason and np.isnan(r.point_cam0).all()
    X, T, obs, _ = _track(rng)
    a, b = triangulate_track(obs, T, FISHEYE), triangulate_track(obs, T, FISHEYE)
    assert np.array_equal(a.point_cam0, b.point_cam0) and np.array_equal(a.inliers, b.inliers)
    shifted = triangulate_track(obs, T, FISHEYE, TriangulateParams(depth_bias=0.05))
    assert abs(np.linalg.norm(shifted.point_cam0) - np.linalg.norm(a.point_cam0) - 0.05) < 1e-9


def test_epipolar_filter_removes_planted_outliers():
    rng = np.random.default_rng(7)
    removed, kept = [], []
    for _ in range(10):
        X, T, obs, bad = _track(rng, outliers=0.3)
        keep, _ = filter_track(obs, np.ones(len(obs), bool), T, FISHEYE, EpipolarParams())
        removed.append((~keep[bad]).mean())
        kept.append(keep[~bad].mean())
    assert np.mean(removed) > 0.9 and np.mean(kept) > 0.9


# ---------------------------------------------------------------- correspondence and tracking on images
def _labels(task="bread") -> Labels:
    return Labels.load(REPO / "datasets" / task / "labels.json")


def test_local_area_scale_is_the_jacobian_determinant_and_rejects_steep_perspective():
    uv = np.array([[10.0, 20.0], [200.0, 30.0], [180.0, 150.0], [15.0, 140.0]])
    A = np.array([[1.2, 0.3, 5.0], [-0.2, 0.9, 7.0], [0.0, 0.0, 1.0]])
    assert np.allclose(local_area_scale(A, uv), np.linalg.det(A[:2, :2]))  # affine: the same everywhere
    H = np.array([[1.0, 0.1, 3.0], [0.05, 1.1, -2.0], [4e-4, -2e-4, 1.0]])
    eps = 1e-5
    for u, v in uv:  # against a numerical Jacobian
        f = lambda x, y: (H @ [x, y, 1.0])[:2] / (H @ [x, y, 1.0])[2]  # noqa: E731
        J = np.stack([(f(u + eps, v) - f(u - eps, v)) / (2 * eps), (f(u, v + eps) - f(u, v - eps)) / (2 * eps)], 1)
        assert np.isclose(local_area_scale(H, np.array([[u, v]]))[0], np.linalg.det(J), rtol=1e-6)
    steep = np.array([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [1e-2, 0.0, 1.0]])  # far side ~20x smaller in area
    shape = (480, 640)
    assert _plausible(H, uv, shape, max_scale_ratio=10.0)
    assert not _plausible(steep, uv, shape, max_scale_ratio=10.0)
    assert _plausible(steep, uv, shape)  # without the bound it passes the older checks


def test_reference_features_are_computed_once_per_reference_and_region():
    """The reference's SIFT + ASIFT features, memoised by content: equal to computing them afresh, the same
    read-only arrays for an equal reference and region, others for another region."""
    import cv2

    from stages import matching

    rng = np.random.default_rng(5)
    ref = cv2.GaussianBlur((rng.random((120, 160)) * 255).astype(np.uint8), (3, 3), 0)
    mask = np.zeros_like(ref)
    mask[30:90, 40:120] = 255
    p = matching.ClassicalParams()
    direct = matching.reference_features(ref, mask, p, cv2.SIFT_create(contrastThreshold=matching.SIFT_CONTRAST_THRESHOLD))
    first = matching.reference_features_memoised(ref, mask, p)
    assert len(first[0]) > 20 and np.array_equal(first[0], direct[0]) and np.array_equal(first[1], direct[1])
    assert matching.reference_features_memoised(ref.copy(), mask.copy(), p)[0] is first[0]  # by content
    assert not first[0].flags.writeable and not first[1].flags.writeable
    other = mask.copy()
    other[30:60] = 0
    assert len(matching.reference_features_memoised(ref, other, p)[0]) < len(first[0])


def test_labels_carry_through_a_known_image_warp():
    import cv2

    lab = _labels()
    H = cv2.getRotationMatrix2D((256, 256), 25.0, 1.1)
    H[:, 2] += [12.0, -7.0]
    img = cv2.warpAffine(lab.image, H, (512, 512), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REFLECT)
    uv, conf, diag, radius, region = map_labels(lab, img, CorrespondenceParams())[:5]
    assert (radius > 5).all()
    truth = np.array([lab.points[n] for n in lab.point_names]) @ H[:, :2].T + H[:, 2]
    err = np.linalg.norm(uv - truth, axis=1)
    assert np.median(err) < 0.5 and err.max() < 1.5, (err, diag)
    assert (conf > 0.5).all()
    for i, n in enumerate(lab.point_names):  # each point's object outline, carried by the same warp
        g = next(g for g, pts in lab.groups.items() if n in pts)
        outline = lab.regions[g] @ H[:, :2].T + H[:, 2]
        assert np.isnan(region[i, len(outline):]).all()
        assert np.abs(region[i, :len(outline)] - outline).max() < 2.0


def test_a_full_resolution_frame_is_matched_at_the_working_width_and_its_pixels_scaled_back():
    """A 1408 px frame (Aria's full resolution) is matched at ``match_width_px`` = 512 and its pixels, object radii
    and outlines come back in the frame's own pixels; a frame at the working width is matched as it is."""
    import cv2

    from stages.correspondence import map_labels_at_width, map_labels_stretched

    lab = _labels()
    H = cv2.getRotationMatrix2D((256, 256), 25.0, 1.1)
    H[:, 2] += [12.0, -7.0]
    img = cv2.warpAffine(lab.image, H, (512, 512), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REFLECT)
    big = cv2.resize(img, (1408, 1408), interpolation=cv2.INTER_CUBIC)
    s = 1408 / 512
    truth = np.array([lab.points[n] for n in lab.point_names]) @ H[:, :2].T + H[:, 2]
    uv, conf, diag, radius, region = map_labels_at_width(lab, big, CorrespondenceParams(match_width_px=512), None)
    err = np.linalg.norm(uv - ((truth + 0.5) * s - 0.5), axis=1)
    assert np.median(err) < 0.5 * s and err.max() < 2.0 * s and (conf > 0.5).all(), (err, diag)
    uv5, conf5, _, radius5, region5 = map_labels_at_width(lab, img, CorrespondenceParams(match_width_px=512), None)
    plain = map_labels_stretched(lab, img, CorrespondenceParams())
    assert np.array_equal(uv5, plain.uv) and np.array_equal(conf5, plain.confidence)
    assert np.allclose(radius, radius5 * s, rtol=0.05)
    ok = np.isfinite(region).all(-1)
    assert ok.sum() > 10 and np.abs(region[ok] - ((region5[ok] + 0.5) * s - 0.5)).max() < 3.0 * s


def test_a_grasped_object_matched_elsewhere_takes_the_placement_that_holds_the_grasp():
    """take_grasped: the slice placed 100 px from where the hand closes takes its most confident other placement
    whose outline holds the grasp point (not the first alternative, which does not), with its points, outline,
    radius, confidence and how; the plate is left alone; a grasp point inside the kept outline, or no
    alternative holding it, leaves the slice as matched; a group the labels lack is an error."""
    from stages.correspondence import Hypothesis, MappedLabels, take_grasped

    lab = _labels()
    names, groups = lab.point_names, lab.groups
    bi = [names.index(n) for n in groups["bread"]]
    square = lambda c, r: np.array([[c[0] - r, c[1] - r], [c[0] + r, c[1] - r], [c[0] + r, c[1] + r], [c[0] - r, c[1] + r]])  # noqa: E731
    uv = np.zeros((len(names), 2))
    region = np.full((len(names), 4, 2), np.nan)
    for g, c in (("bread", (300.0, 200.0)), ("plate", (100.0, 100.0))):
        idx = [names.index(n) for n in groups[g]]
        uv[idx] = np.asarray(c) + np.arange(len(idx))[:, None]
        region[idx] = square(c, 10)
    m = MappedLabels(uv, np.full(len(names), 0.9), {g: {"how": "ncc", "confidence": 0.9} for g in groups},
                     np.full(len(names), 11.3), region,
                     {"bread": [Hypothesis(np.full((len(bi), 2), 50.0), 0.8, square((50.0, 50.0), 10), "far"),
                                Hypothesis(np.full((len(bi), 2), 200.0), 0.6, square((200.0, 200.0), 12), "here")],
                      "plate": []})
    grasp = np.array([203.0, 198.0])
    out = take_grasped(lab, m, ("bread",), grasp, 3.0)
    assert np.allclose(out.uv[bi], 200.0) and np.allclose(out.confidence[bi], 0.6)
    assert np.allclose(out.region_uv[bi[0]], square((200.0, 200.0), 12)) and np.isclose(out.radius_px[bi[0]], 24 / np.sqrt(np.pi))
    assert out.diag["bread"]["how"].startswith("here") and out.diag["plate"] == m.diag["plate"]
    rest = [i for i in range(len(names)) if i not in bi]
    assert np.array_equal(out.uv[rest], uv[rest])
    assert np.array_equal(take_grasped(lab, m, ("bread",), np.array([305.0, 195.0]), 3.0).uv, uv)  # held already
    assert np.array_equal(take_grasped(lab, m, ("bread",), np.array([400.0, 400.0]), 3.0).uv, uv)  # none holds it
    assert np.allclose(take_grasped(lab, m, ("bread",), np.array([214.0, 200.0]), 3.0).uv[bi], 200.0)  # 2 px beyond
    assert np.array_equal(take_grasped(lab, m, ("bread",), np.array([216.0, 200.0]), 3.0).uv, uv)  # 4 px beyond
    with pytest.raises(ValueError, match="loaf"):
        take_grasped(lab, m, ("loaf",), grasp, 3.0)


def test_a_further_reference_view_is_chosen_where_the_main_one_shows_another_side():
    import cv2

    lab = _labels()
    rng = np.random.default_rng(3)
    # the main reference shows the plate's "other side": its region painted with an unrelated texture
    other = lab.image.copy()
    mask = cv2.fillPoly(np.zeros(other.shape[:2], np.uint8), [lab.regions["plate"].astype(np.int32)], 255) > 0
    noise = cv2.GaussianBlur(rng.integers(0, 255, other.shape, dtype=np.uint8), (7, 7), 2.0)
    other[mask] = noise[mask]
    # a further view shows the plate as the image will: the true reference, rotated by 12 deg
    R = cv2.getRotationMatrix2D((250.0, 260.0), 12.0, 1.0)
    side = cv2.warpAffine(lab.image, R, (512, 512), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REFLECT)
    rot = lambda uv: uv @ R[:, :2].T + R[:, 2]  # noqa: E731
    view = Labels(lab.task, side, {n: rot(lab.points[n]) for n in lab.groups["plate"]},
                  {"plate": lab.groups["plate"]}, {"plate": rot(lab.regions["plate"])}, lab.point_names, [])
    main = Labels(lab.task, other, lab.points, lab.groups, lab.regions, lab.point_names, [])
    H = cv2.getRotationMatrix2D((256, 256), -8.0, 1.05)
    H[:, 2] += [6.0, -4.0]
    img = cv2.warpAffine(lab.image, H, (512, 512), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REFLECT)
    plate = [lab.point_names.index(n) for n in lab.groups["plate"]]
    truth = np.array([lab.points[n] for n in lab.point_names])[plate] @ H[:, :2].T + H[:, 2]
    p = CorrespondenceParams()
    uv1, _, diag1 = map_labels(main, img, p)[:3]
    main.views.append(view)
    uv2, conf2, diag2 = map_labels(main, img, p)[:3]
    err1 = np.linalg.norm(uv1[plate] - truth, axis=1)
    err2 = np.linalg.norm(uv2[plate] - truth, axis=1)
    assert diag2["plate"]["how"].startswith("view 1:") and diag2["bread"]["how"].startswith("view 0:"), diag2
    assert err2.max() < 1.0, (err2, diag2)
    assert not (np.nanmax(err1) < 5.0), (err1, diag1)  # the main view alone cannot place the plate
    np.testing.assert_allclose(uv2[[i for i in range(len(uv2)) if i not in plate]],
                               uv1[[i for i in range(len(uv1)) if i not in plate]])  # the bread: main view


def test_labels_with_further_views_load_rescale_and_name_what_is_wrong(tmp_path):
    import json
    import shutil

    src = REPO / "datasets" / "bread"
    d = json.loads((src / "labels.json").read_text())
    shutil.copy(src / d["image"], tmp_path / d["image"])
    shutil.copy(src / d["image"], tmp_path / "side.png")
    pts = {n: d["points"][n] for n in d["groups"]["plate"]}
    d["views"] = [{"image": "side.png", "groups": ["plate"], "points": pts, "regions": {"plate": d["regions"]["plate"]}}]
    (tmp_path / "labels.json").write_text(json.dumps(d))
    lab = Labels.load(tmp_path / "labels.json")
    assert len(lab.all_views()) == 2 and list(lab.views[0].groups) == ["plate"]
    half = lab.rescaled(256, 256)
    assert half.views[0].image.shape == (256, 256, 3)
    np.testing.assert_allclose(half.views[0].points["plate/centre"], (np.array(pts["plate/centre"]) + 0.5) / 2 - 0.5)
    files = CorrespondenceParams(labels=str(tmp_path / "labels.json")).data_files(tmp_path)
    assert tmp_path / "side.png" in files  # the view's image enters the stage's key
    d["views"][0]["groups"] = ["bowl"]
    (tmp_path / "labels.json").write_text(json.dumps(d))
    with pytest.raises(ValueError, match=r"labels .*labels.json: view 0 \(side.png\) labels unknown groups \['bowl'\]"):
        Labels.load(tmp_path / "labels.json")


def test_point_refinement_finds_points_that_the_homography_misplaced_and_leaves_flat_patches():
    import cv2

    lab = _labels()
    ref_g = cv2.cvtColor(lab.image, cv2.COLOR_RGB2GRAY)
    H = cv2.getRotationMatrix2D((256, 256), 10.0, 1.05)
    H[:, 2] += [5.0, 3.0]
    img_g = cv2.warpAffine(ref_g, H, (512, 512), flags=cv2.INTER_CUBIC, borderMode=cv2.BORDER_REFLECT)
    pts = np.array([lab.points[n] for n in lab.point_names])
    truth = pts @ H[:, :2].T + H[:, 2]
    # the homography used is off by (2.6, -1.8) px: as for a point off its group's plane
    W = np.vstack([H, [0, 0, 1]])
    W_off = np.array([[1, 0, 2.6], [0, 1, -1.8], [0, 0, 1.0]]) @ W
    uv = apply_homography(W_off, pts)
    shift = refine_points(ref_g, W_off, img_g, uv, CorrespondenceParams())
    textured = np.linalg.norm(shift, axis=1) > 0
    assert textured.mean() > 0.5
    err = np.linalg.norm(uv + shift - truth, axis=1)[textured]  # from 3.2 px (parabolic sub-pixel peak)
    assert np.median(err) < 0.35 and err.max() < 0.8
    assert np.allclose(shift[~textured], 0.0)
    # a flat image: nothing to refine on; a vertical bar: it could slide along it, so it is left alone
    assert np.all(refine_points(np.full_like(ref_g, 128), W_off, np.full_like(img_g, 128), uv, CorrespondenceParams()) == 0)
    bar = np.full((512, 512), 60, np.uint8)
    bar[:, 250:256] = 220
    assert np.all(refine_points(bar, np.eye(3), bar, np.array([[253.0, 256.0]]), CorrespondenceParams()) == 0)
    assert np.all(refine_points(ref_g, W_off, img_g, uv, CorrespondenceParams(refine_half_px=0)) == 0)  # the paper


def test_lucas_kanade_tracks_a_known_motion_and_respects_the_occlusion_mask():
    import cv2

    lab = _labels()
    F = 12
    shifts = np.cumsum(np.tile([[1.3, -0.7]], (F, 1)), 0) - [1.3, -0.7]
    frames = np.stack([cv2.warpAffine(lab.image, np.float32([[1, 0, s[0]], [0, 1, s[1]]]), (512, 512),
                                      flags=cv2.INTER_CUBIC, borderMode=cv2.BORDER_REFLECT) for s in shifts])
    uv0 = np.array([lab.points[n] for n in lab.point_names])
    occ = np.zeros((F, 512, 512), np.uint8)
    p0 = np.round(uv0[0] + shifts[5]).astype(int)
    occ[5, p0[1] - 6:p0[1] + 7, p0[0] - 6:p0[0] + 7] = 255  # point 0 hidden in frame 5
    uv, vis = lucas_kanade(frames, uv0, occ, LucasKanadeParams())
    assert not vis[0, 5] and vis[0, 6]  # occluded, then picked up again
    truth = uv0[:, None] + shifts[None]
    err = np.linalg.norm(uv - truth, axis=-1)[vis]
    assert vis.mean() > 0.9 and np.median(err) < 0.1 and err.max() < 0.5


def test_full_resolution_frames_are_tracked_at_the_working_width_and_scaled_back():
    """A known motion at 1408 px tracked at ``track_width_px`` (704): the tracked pixels come back in the frames'
    own, within a pixel of the truth; the occlusion mask is scaled with the frames; a frame no wider than the
    working width is tracked as it is, array for array."""
    import cv2

    from stages.tracking import track_at_width

    lab = _labels()
    F, s = 8, 1408 / 512
    shifts = np.cumsum(np.tile([[3.1, -1.9]], (F, 1)), 0) - [3.1, -1.9]  # px at 1408
    big = cv2.resize(lab.image, (1408, 1408), interpolation=cv2.INTER_CUBIC)
    frames = np.stack([cv2.warpAffine(big, np.float32([[1, 0, d[0]], [0, 1, d[1]]]), (1408, 1408),
                                      flags=cv2.INTER_CUBIC, borderMode=cv2.BORDER_REFLECT) for d in shifts])
    uv0 = (np.array([lab.points[n] for n in lab.point_names]) + 0.5) * s - 0.5
    occ = np.zeros((F, 1408, 1408), np.uint8)
    p0 = np.round(uv0[0] + shifts[4]).astype(int)
    occ[4, p0[1] - 20:p0[1] + 21, p0[0] - 20:p0[0] + 21] = 255  # point 0 hidden in frame 4
    radius, region = np.full(len(uv0), 40.0), np.full((len(uv0), 3, 2), np.nan)
    uv, vis = track_at_width(lucas_kanade, frames, uv0, occ, LucasKanadeParams(), radius, region, 704)
    assert uv.shape == (len(uv0), F, 2) and not vis[0, 4] and vis[0, 5]
    err = np.linalg.norm(uv - (uv0[:, None] + shifts[None]), axis=-1)[vis]
    assert vis.mean() > 0.9 and np.median(err) < 0.5 and err.max() < 1.5, err
    small = frames[:3, ::2, ::2].copy()
    same = track_at_width(lucas_kanade, small, uv0 / 2, occ[:3, ::2, ::2], LucasKanadeParams(), radius / 2, region, 704)
    plain = lucas_kanade(small, uv0 / 2, occ[:3, ::2, ::2], LucasKanadeParams(), radius / 2, object_region_uv0=region)
    assert all(np.array_equal(a, b, equal_nan=True) for a, b in zip(same, plain))


def test_a_small_object_is_aligned_as_a_whole_where_its_background_moves_otherwise():
    """A textured disc 9 px in radius moves 1.1 px a frame over a textured background that moves 0.2 px (it
    is farther away: parallax). A point about 2 px inside the disc's outline, tracked with a patch around it, is
    pulled by the background (errors up to ~2 px); aligned as a whole object, masked to its region, it
    follows the disc."""
    import cv2

    def texture(seed: int) -> np.ndarray:
        return cv2.GaussianBlur(np.random.default_rng(seed).integers(0, 255, (512, 512), dtype=np.uint8), (0, 0), 1.5)

    background = texture(1).astype(np.float32)
    disc_texture = cv2.normalize(texture(2), None, 150, 255, cv2.NORM_MINMAX).astype(np.float32)
    radius, F = 9.0, 10
    disc = np.zeros((512, 512), np.float32)
    cv2.circle(disc, (256 * 16, 256 * 16), int(radius * 16), 1.0, -1, cv2.LINE_AA, 4)
    moved = lambda img, s: cv2.warpAffine(img, np.float32([[1, 0, s[0]], [0, 1, s[1]]]), (512, 512),  # noqa: E731
                                          flags=cv2.INTER_CUBIC, borderMode=cv2.BORDER_REFLECT)
    obj = np.arange(F)[:, None] * [1.1, 0.6]
    bg = np.arange(F)[:, None] * [0.2, 0.1]
    frames = []
    for t in range(F):
        m = moved(disc, obj[t])
        f = moved(background, bg[t]) * (1 - m) + moved(disc_texture, obj[t]) * m
        frames.append(np.repeat(np.clip(f, 0, 255).astype(np.uint8)[..., None], 3, 2))
    frames = np.stack(frames)
    uv0 = np.array([[256.0, 249.0], [262.0, 259.0]])
    a = np.linspace(0, 2 * np.pi, 32, endpoint=False)
    outline = np.array([256.0, 256.0]) + radius * np.c_[np.cos(a), np.sin(a)]
    regions = np.repeat(outline[None], 2, 0)
    occ = np.zeros((F, 512, 512), np.uint8)
    truth = uv0[:, None] + obj[None]
    err = {}
    for limit in (0.0, 12.0):
        uv, vis = lucas_kanade(frames, uv0, occ, LucasKanadeParams(whole_object_max_radius_px=limit),
                               np.full(2, radius), regions)
        assert vis.all()
        err[limit] = np.linalg.norm(uv - truth, axis=-1)
    assert err[0.0][1].max() > 1.0  # the patch around the point near the outline: pulled by the background
    assert err[12.0].max() < 0.5 and np.median(err[12.0]) < 0.3
    # an object larger than the limit keeps the patch: the same tracks as with the option off
    uv_big, _ = lucas_kanade(frames, uv0, occ, LucasKanadeParams(whole_object_max_radius_px=8.0), np.full(2, radius),
                             regions)
    assert np.allclose(np.linalg.norm(uv_big - truth, axis=-1), err[0.0])


def test_the_closest_fingertip_reference_keeps_a_rarer_layout_and_still_catches_a_misplaced_point():
    """Two layouts: a second object 0.30 m from the grasp in 9 demonstrations and 0.55 m in 3 (the broom's
    basket left or right of its board). The hand works at every point (passes within 1-2 cm). Measured from the
    first grasp (the release), the 3 correct demonstrations of the rarer layout are dropped; from the closest
    fingertip (the paper's text) none is, and a demonstration whose points lie 15 cm from where the hand
    worked is."""
    from stages.outliers import MadParams, hand_distances, outliers

    rng = np.random.default_rng(11)
    inputs, far = {}, {9, 10, 11}
    for d in range(13):
        grasp = np.array([0.0, 0.0, 0.5])
        other = grasp + [0.55 if d in far else 0.30, 0.0, 0.0]
        pts = np.array([grasp + [0.01, 0, 0], grasp + [0, 0.01, 0], other + [0, 0.02, 0], other + [0, -0.02, 0]])
        pts += rng.normal(0, 0.002, pts.shape)
        # the fingertips: at the grasp (steps 0-4), then carried over the other object (5-9)
        path = np.r_[np.repeat(grasp[None], 5, 0), np.linspace(grasp, other, 5) + [0, 0, 0.015]]
        if d == 12:
            pts[2:] += [0.0, 0.15, 0.0]  # the second object matched 15 cm to the side of where the hand went
        acts = np.c_[path, path + [0, 0.005, 0], np.ones(10)]
        inputs[f"ep{d:04d}"] = {"episode": _Entry({"object_points": pts, "actions": acts},
                                                  {"point_names": ["a/0", "a/1", "b/0", "b/1"], "first_grasp": 2})}
    assert np.allclose(hand_distances(pts[:1], acts, 2, "first_grasp"), 0.01, atol=0.01)
    dropped = {p.reference: {e for e, o in outliers.fn(inputs, p).items() if getattr(o, "drop", None)}
               for p in (MadParams(k=3.0), MadParams(k=3.0, reference="closest_fingertip"))}
    assert {"ep0009", "ep0010", "ep0011"} <= dropped["first_grasp"]
    assert dropped["closest_fingertip"] == {"ep0012"}
    with pytest.raises(ValueError, match="outliers.reference"):
        MadParams(reference="wrist")


def test_a_face_seen_obliquely_is_found_on_the_frame_stretched_back():
    """The oven's front squeezed 3x along x (a face turned away from the head): the plain search finds no
    front, the stretched retry (``correspondence.stretches``) puts every front point within 2 px of the truth;
    without stretches it is the plain search, array for array."""
    import cv2

    from stages.correspondence import OBLIQUE_STRETCHES, map_labels_stretched

    lab = _labels("oven")
    A = np.array([[1 / 3.0, 0.0, 256.0 - 256.0 / 3.0], [0.0, 1.0, 0.0]])
    img = cv2.warpAffine(lab.image, A, (512, 512), flags=cv2.INTER_AREA, borderMode=cv2.BORDER_REFLECT)
    truth = np.array([lab.points[n] for n in lab.point_names]) @ A[:, :2].T + A[:, 2]
    front = [lab.point_names.index(n) for n in lab.groups["oven_front"]]
    plain = map_labels(lab, img, CorrespondenceParams())
    assert plain.diag["oven_front"]["confidence"] < 0.1, plain.diag
    same = map_labels_stretched(lab, img, CorrespondenceParams())
    assert all(np.array_equal(a, b, equal_nan=True) for a, b in zip(plain[:2], same[:2]))
    m = map_labels_stretched(lab, img, CorrespondenceParams(stretches=OBLIQUE_STRETCHES))
    err = np.linalg.norm(m.uv[front] - truth[front], axis=1)
    assert err.max() < 2.0 and m.diag["oven_front"]["confidence"] > 0.5, (err, m.diag)
    assert "stretched x" in m.diag["oven_front"]["how"]
    assert np.isfinite(m.region_uv[front[0]]).all(1).sum() >= 3  # the outline comes back in the frame's pixels
    # the excluded pixels (a hand) are excluded on the stretched frames too: with the front covered, nothing is found
    box = np.zeros(img.shape[:2], np.uint8)
    x0, y0 = np.floor(truth[front].min(0)).astype(int) - 15
    x1, y1 = np.ceil(truth[front].max(0)).astype(int) + 15
    box[y0:y1, x0:x1] = 1
    hidden = map_labels_stretched(lab, img, CorrespondenceParams(stretches=OBLIQUE_STRETCHES), box)
    assert not (np.linalg.norm(hidden.uv[front] - truth[front], axis=1) < 5.0).all(), hidden.diag
    with pytest.raises(ValueError, match="stretches"):
        CorrespondenceParams(stretches=((2, 1.5),))


def test_the_matcher_reports_its_other_placements_and_keeps_the_same_match():
    """Two slices of bread in one frame, the reference's and a copy turned 90 deg: one is kept, the other is
    among the alternatives (``map_labels(..., alternatives=True)``), within 1 px of its points, alternatives
    best first; asking for them changes nothing of what is kept (array for array, the diagnostics too)."""
    import cv2

    lab = _labels("bread")
    g = "bread"
    pts = np.array([lab.points[n] for n in lab.groups[g]])
    M = cv2.getRotationMatrix2D(tuple(float(v) for v in lab.regions[g].mean(0)), 90, 1.0)
    M[:, 2] += [0, 120]
    mask = np.zeros(lab.image.shape[:2], np.uint8)
    cv2.fillPoly(mask, [lab.regions[g].astype(np.int32)], 255)
    copy_mask = cv2.warpAffine(cv2.dilate(mask, np.ones((7, 7), np.uint8)), M, (512, 512))
    img = np.where(copy_mask[..., None] > 0, cv2.warpAffine(lab.image, M, (512, 512)), lab.image)
    truths = [pts, pts @ M[:, :2].T + M[:, 2]]
    idx = [lab.point_names.index(n) for n in lab.groups[g]]
    m = map_labels(lab, img, CorrespondenceParams(), alternatives=True)
    err = [np.linalg.norm(m.uv[idx] - t, axis=1).max() for t in truths]
    kept = int(np.argmin(err))
    assert err[kept] < 2.0, err
    other = truths[1 - kept]
    assert min(np.linalg.norm(h.uv - other, axis=1).max() for h in m.alternatives[g]) < 1.0
    conf = [h.confidence for h in m.alternatives[g]]
    assert conf == sorted(conf, reverse=True) and all(h.outline.shape[1] == 2 for h in m.alternatives[g])
    plain = map_labels(lab, img, CorrespondenceParams())
    assert plain.alternatives is None and plain.diag == m.diag
    assert all(np.array_equal(a, b, equal_nan=True) for a, b in zip(plain[:2] + plain[3:5], m[:2] + m[3:5]))


def test_the_pinched_point_is_placed_over_the_pinch_at_its_learnt_height():
    """``pinch``: 12 demonstrations, gravity tilted in the first camera frame as a head sees it, each with a
    fruit's top 19 mm over the tips' midpoint at the first closed frame (the camera's constant MPS correction
    applied first). The triangulated tops are off by up to 3 cm, mostly along the camera's ray, one of them
    grossly: every top goes to the vertical through its pinch, at the median height over it (within a few mm of
    19 mm), the other points stay; a demonstration that never closes keeps its triangulated top; below the
    minimum nothing moves and the task level says why; an unknown name is an error."""
    from pipeline.stage import TASK_LEVEL
    from stages.pinch import PinchParams, pinch

    rng = np.random.default_rng(11)
    R_world_cam0 = Rotation.from_euler("x", -125, degrees=True).as_matrix()  # looking down at the table
    gravity_world = np.array([0.0, 0.0, -1.0])
    up_cam0 = -(R_world_cam0.T @ gravity_world)
    correction = np.array([0.004, -0.003, 0.002])  # MPS's constant error, camera frame
    names = ["target/top", "bowl/centre"]

    def demo(d: int, closes: bool = True):
        T = np.tile(np.eye(4), (6, 1, 1))
        T[:, :3, :3] = R_world_cam0  # a still head: the correction is the same in every frame
        mid_true = np.array([0.05 * d - 0.3, 0.1, 0.55]) + rng.normal(0, 0.02, 3)
        top_true = mid_true + 0.019 * up_cam0
        ray = top_true / np.linalg.norm(top_true)
        err = (0.03 if d == 3 else rng.normal(0, 0.012)) * ray + rng.normal(0, 0.003, 3)  # along the ray, mostly
        acts = np.zeros((6, 7))
        acts[:, 0:3] = mid_true - [0.025, 0, 0] - correction  # as the hand stage measures: before the correction
        acts[:, 3:6] = mid_true + [0.025, 0, 0] - correction
        acts[:, 6] = -1.0
        if closes:
            acts[3:, 6] = 1.0
        bowl = np.array([0.1, 0.2, 0.7])
        return {"ingest": _Entry({"T_world_cam": T, "gravity_world": gravity_world}, {}),
                "actions": _Entry({"actions": acts}, {"first_grasp": 3 if closes else None}),
                "shapes": _Entry({"object_points": np.array([top_true + err, bowl])}, {"point_names": names}),
                "mps_prior": _Entry({"correction_cam_m": correction}, {})}, top_true, bowl

    built = {f"ep{d:04d}": demo(d, closes=d != 7) for d in range(12)}
    inputs = {e: v[0] for e, v in built.items()}
    out = pinch.fn(inputs, PinchParams(points=("target/top",)))
    assert out[TASK_LEVEL].attrs["demonstrations"] == 11
    assert out[TASK_LEVEL].arrays["height_m"][0] == pytest.approx(0.019, abs=0.006)
    for e, (_, top_true, bowl) in built.items():
        pts = out[e].arrays["object_points"]
        assert np.allclose(pts[1], bowl)  # not named: as it was
        if e == "ep0007":  # never closes: as triangulated
            assert np.allclose(pts[0], inputs[e]["shapes"]["object_points"][0]) and not out[e].attrs["moved"]
            continue
        off = pts[0] - top_true
        assert np.linalg.norm(off - (off @ up_cam0) * up_cam0) < 1e-9  # on the pinch's vertical
        assert abs(off @ up_cam0) < 0.006 and out[e].attrs["moved"] == ["target/top"]
    few = pinch.fn(dict(list(inputs.items())[:3]), PinchParams(points=("target/top",)))
    assert "need >= 5" in few[TASK_LEVEL].attrs["reason"] and not any(
        few[e].attrs["moved"] for e in few if e != TASK_LEVEL)
    assert all(np.array_equal(o.arrays["object_points"], inputs[e]["shapes"]["object_points"])
               for e, o in pinch.fn(inputs, PinchParams()).items() if e != TASK_LEVEL)  # the default: nothing
    with pytest.raises(ValueError, match="pinch.points names"):
        pinch.fn(inputs, PinchParams(points=("lemon/top",)))


def _bar_scene(F: int, bar_dx: float, background_dx: float) -> np.ndarray:
    """(F, 256, 512, 3) frames: a bright horizontal bar 7 px thick and 69 px long, with a textured cap at either
    end, moving ``bar_dx`` px a frame along x over a textured background moving ``background_dx`` (farther away:
    parallax). The bar's centre starts at pixel (128, 128)."""
    import cv2

    rng = np.random.default_rng(0)
    yy, xx = np.mgrid[0:256, 0:512].astype(np.float32)
    bg = cv2.GaussianBlur(rng.normal(0, 1, (256, 512)).astype(np.float32), (0, 0), 3)
    bg = 90 + 25 * bg / bg.std()
    cap = 128 + 60 * cv2.GaussianBlur(rng.normal(0, 1, (17, 17)).astype(np.float32), (0, 0), 1.5)
    frames = []
    for t in range(F):
        img = cv2.warpAffine(bg, np.float32([[1, 0, background_dx * t], [0, 1, 0]]), (512, 256),
                             borderMode=cv2.BORDER_REFLECT)
        x0 = 128 + bar_dx * t
        img[(np.abs(yy - 128) <= 3) & (np.abs(xx - x0) <= 34)] = 220
        for cx in (x0 - 40, x0 + 40):
            M = np.float32([[1, 0, cx - 8], [0, 1, 120]])
            drawn = cv2.warpAffine(cap, M, (512, 256), flags=cv2.INTER_LINEAR)
            inside = (np.abs(xx - cx) <= 7.5) & (np.abs(yy - 128) <= 7.5)
            img[inside] = drawn[inside]
        frames.append(np.repeat(np.clip(img, 0, 255).astype(np.uint8)[..., None], 3, 2))
    return np.stack(frames)


def test_an_edge_point_s_patch_is_stretched_along_the_edge_and_stops_sliding():
    """A point on the middle of a bar (an edge: its 13 px patch sees only the bar's two long sides) while the
    bar moves 1.5 px a frame and the background behind it 1.0: the square patch slides with the background,
    0.5 px a frame along the bar; the patch stretched along the bar (``edge_min_ratio``) reaches its textured
    caps and follows the bar. A point on a cap (a corner-like patch) keeps its square patch."""
    import cv2

    from stages.tracking import patch_halves

    F = 12
    frames = _bar_scene(F, 1.5, 1.0)
    uv0 = np.array([[128.0, 128.0], [168.0, 128.0]])  # the bar's middle, its right cap
    truth = uv0[:, None] + np.arange(F)[None, :, None] * np.array([1.5, 0.0])
    gray0 = cv2.cvtColor(frames[0], cv2.COLOR_RGB2GRAY)
    square, stretched = LucasKanadeParams(), LucasKanadeParams(edge_min_ratio=0.05)
    assert patch_halves(square, gray0, uv0).tolist() == [[6, 6], [6, 6]]
    halves = patch_halves(stretched, gray0, uv0)
    assert halves[1].tolist() == [6, 6] and halves[0][1] == 6 and 30 <= halves[0][0] <= 48, halves
    occ = np.zeros((F, 256, 512), np.uint8)
    errors = {}
    for name, p in (("square", square), ("stretched", stretched)):
        uv, vis = lucas_kanade(frames, uv0, occ, p)
        assert vis.all()
        errors[name] = np.abs(uv - truth)[..., 0]  # (N, F) along the bar
    assert errors["square"][0, -1] > 4.0  # slid with the background
    assert errors["stretched"][0].max() < 0.5
    assert errors["stretched"][1].max() < 0.5 and np.array_equal(errors["stretched"][1], errors["square"][1])
