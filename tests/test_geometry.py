"""Camera models and SE(3) helpers with known answers."""
import numpy as np
from scipy.spatial.transform import Rotation, Slerp

from geometry import se3
from geometry.camera import fisheye624, pinhole
from sim_eval.recorder.record import RecordParams, rgb_camera


def _points(n=2000, seed=0):
    rng = np.random.default_rng(seed)
    p = rng.uniform(-1, 1, (n, 3))
    p[:, 2] = np.abs(p[:, 2]) + 0.05
    return p


def test_fisheye_project_unproject_round_trip_and_projectaria_agreement():
    from projectaria_tools.core import calibration
    from projectaria_tools.core.sophus import SE3

    cam = rgb_camera(RecordParams())
    p = _points()
    uv, ok = cam.project(p)
    assert 0.3 < ok.mean() < 1.0
    rays = cam.unproject(uv[ok])
    np.testing.assert_allclose(rays, p[ok] / np.linalg.norm(p[ok], axis=1, keepdims=True), atol=1e-9)
    aria = calibration.CameraCalibration("camera-rgb", calibration.CameraModelType.FISHEYE624, np.array(cam.params),
                                         SE3(), cam.width, cam.height, None, np.pi, "sim")
    np.testing.assert_allclose(uv[ok][:50], np.array([aria.project_no_checks(x) for x in p[ok][:50]]), atol=1e-6)


def test_scaled_camera_projects_to_scaled_pixels():
    cam = rgb_camera(RecordParams(width=512))
    big = cam.scaled(1408, 1408)
    p = _points(200, 1)
    uv, ok = cam.project(p)
    uv2, ok2 = big.project(p)
    np.testing.assert_allclose((uv2[ok & ok2] + 0.5), (uv[ok & ok2] + 0.5) * 1408 / 512, atol=1e-6)
    pin = pinhole(500, 500, 319.5, 239.5, 640, 480)
    uvp, okp = pin.project(np.array([[0.0, 0.0, 2.0], [0.2, -0.1, 1.0]]))
    np.testing.assert_allclose(uvp, [[319.5, 239.5], [419.5, 189.5]])
    np.testing.assert_allclose(pin.unproject(uvp)[1], np.array([0.2, -0.1, 1.0]) / np.linalg.norm([0.2, -0.1, 1.0]))


def test_fisheye_rejects_wrong_parameter_count():
    import pytest

    with pytest.raises(ValueError, match="15 parameters"):
        fisheye624([1.0] * 14, 10, 10)


def test_se3_inverse_and_interpolation_on_the_group():
    rng = np.random.default_rng(3)
    R = Rotation.random(6, random_state=4)
    T = se3.make_T(R.as_matrix(), rng.normal(size=(6, 3)))
    np.testing.assert_allclose(se3.inv(T) @ T, np.tile(np.eye(4), (6, 1, 1)), atol=1e-12)
    times = np.arange(6.0)
    q = np.array([0.0, 0.5, 2.25, 5.0])
    out = se3.interpolate(times, T, q)
    np.testing.assert_allclose(out[0], T[0], atol=1e-12)
    np.testing.assert_allclose(out[-1], T[-1], atol=1e-12)
    np.testing.assert_allclose(out[1][:3, :3], Slerp(times, R)([0.5]).as_matrix()[0], atol=1e-12)
    np.testing.assert_allclose(out[2][:3, 3], 0.75 * T[2, :3, 3] + 0.25 * T[3, :3, 3], atol=1e-12)
    w = rng.random(5)
    pairs = se3.interpolate_pairs(T[:5], T[1:], w)
    for i in range(5):
        np.testing.assert_allclose(pairs[i], se3.interpolate(np.array([0.0, 1.0]), T[i:i + 2], w[i:i + 1])[0],
                                   atol=1e-12)
    import pytest

    with pytest.raises(ValueError, match="outside"):
        se3.interpolate(times, T, np.array([6.5]))


def test_tag_pose_through_the_fisheye_recovers_a_known_pose():
    """A tag's corners projected through the Aria fisheye at a known pose: ``tag_pose`` (rays + PnP) gives the
    pose back, and so its corners' depths, which the mono-depth calibration fits to."""
    from geometry.aruco import tag_corners, tag_pose

    cam = rgb_camera(RecordParams())
    for rot, t in [([170, 10, 30], [0.05, 0.10, 0.55]), ([150, -20, -60], [-0.20, 0.15, 0.70])]:
        T_cam_tag = se3.make_T(Rotation.from_euler("xyz", rot, degrees=True).as_matrix(), t)
        uv, vis = cam.project(tag_corners(T_cam_tag, 0.08))
        assert vis.all()
        T = tag_pose(uv, cam, 0.08)
        np.testing.assert_allclose(T[:3, 3], t, atol=1e-6)
        np.testing.assert_allclose(tag_corners(T, 0.08)[:, 2], tag_corners(T_cam_tag, 0.08)[:, 2], atol=1e-6)


def test_depth_map_sampling_is_bilinear_on_pixel_centres():
    from stages.point_sources import sample_map

    S, W = 64, 256
    q = (np.arange(S) + 0.5) * (W / S) - 0.5  # image-pixel coordinate of each map pixel's centre
    depth = 0.5 + 0.001 * q[None, :] + 0.002 * q[:, None]  # a plane in image pixels
    uv = np.array([[10.3, 20.7], [100.0, 3.0], [200.5, 180.25]])
    np.testing.assert_allclose(sample_map(depth, uv, W), 0.5 + 0.001 * uv[:, 0] + 0.002 * uv[:, 1], atol=1e-9)
    assert np.isnan(sample_map(depth, np.array([[-5.0, 10.0], [np.nan, 1.0]]), W)).all()
    hole = depth.copy()
    hole[10, 10] = 0.0  # nothing imaged there: no value next to it
    assert np.isnan(sample_map(hole, np.array([[q[10] + 1.0, q[10] + 1.0]]), W))[0]
