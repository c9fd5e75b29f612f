"""``triangulate``: each tracked object point -> one 3D point in the first camera frame.

Per point (``triangulate_track``):
1. a robust start with ``pycolmap.estimate_triangulation`` (LO-RANSAC on the reprojection error, seeded);
2. refinement on the inliers: Huber loss on the reprojection error through the real camera model plus
   ``lambda_z * z``, inside box bounds in the first camera frame (scipy ``least_squares``, a vectorised
   finite-difference Jacobian: one projection call per Jacobian for all views);
3. inliers re-selected at the refined point and refined once more if they changed.
Per point: inlier count, mean inlier reprojection error (px), largest triangulation angle (deg), covariance
(sigma^2 (J^T J)^-1 with sigma from the residuals). Too little motion (largest angle below
``min_angle_deg``) or too few inliers is flagged with its reason; such a point is never returned.

Stage outputs: object_points (N, 3) first camera frame (NaN where not ok) · ok (N,) · inliers (N, T) ·
reproj_error_px (N,) · max_angle_deg (N,) · covariance (N, 3, 3) · n_inliers (N,). The episode is dropped
when any point fails (a policy needs all N points).
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.optimize import least_squares

from geometry import se3
from geometry.camera import Camera
from pipeline.stage import Output, stage


@dataclass(frozen=True)
class TriangulateParams:
    ransac_max_error_px: float = 5.0  # the release's threshold
    ransac_trials: int = 1000  # the release's iterations (here: the maximum of a dynamic count)
    seed: int = 0  # the release was unseeded
    huber_px: float = 1.0  # scipy's default f_scale, as in the release
    lambda_z: float = 0.1  # the release's 0.1 * z
    bounds_lo: tuple[float, float, float] = (-2.0, -2.0, 1e-4)  # first camera frame, metres
    bounds_hi: tuple[float, float, float] = (2.0, 2.0, 10.0)
    min_views: int = 5
    min_angle_deg: float = 1.0  # largest triangulation angle below this: degenerate (too little motion)
    depth_bias: float = 0.0  # metres added along the first camera's ray (sensitivity studies; 0 = none)


@dataclass
class TrackResult:
    point_cam0: np.ndarray  # (3,), NaN when not ok
    inliers: np.ndarray  # (T,) bool
    reproj_error_px: float
    max_angle_deg: float
    covariance: np.ndarray  # (3, 3)
    ok: bool
    reason: str = ""
    n_inliers: int = field(init=False)

    def __post_init__(self) -> None:
        self.n_inliers = int(self.inliers.sum())


def _fail(T: int, reason: str, inliers=None, angle: float = 0.0) -> TrackResult:
    return TrackResult(np.full(3, np.nan), np.zeros(T, bool) if inliers is None else inliers, float("nan"), angle,
                       np.full((3, 3), np.nan), False, reason)


def _rigid(T_cam_cam0: np.ndarray):
    import pycolmap

    return pycolmap.Rigid3d(np.ascontiguousarray(T_cam_cam0[:3]))


class _Views:
    """Views of one track: poses ``T_cam_cam0`` (V, 4, 4), pixels (V, 2), one camera."""

    def __init__(self, camera: Camera, T_cam_cam0: np.ndarray, uv: np.ndarray):
        self.camera, self.T, self.uv = camera, T_cam_cam0, uv

    def project(self, X: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """X (..., 3) first camera frame -> uv (..., V, 2), ok (..., V)."""
        Xc = np.einsum("vij,...j->...vi", self.T[:, :3, :3], X) + self.T[:, :3, 3]
        return self.camera.project(Xc)

    def residuals(self, X: np.ndarray) -> np.ndarray:
        uv, _ = self.project(X)
        return np.nan_to_num((uv - self.uv).reshape(-1), nan=1e3)

    def errors(self, X: np.ndarray) -> np.ndarray:
        uv, ok = self.project(X)
        e = np.linalg.norm(uv - self.uv, axis=-1)
        return np.where(ok, e, np.inf)

    def jacobian(self, X: np.ndarray, h: float = 1e-6) -> np.ndarray:
        """(2V, 3) by central differences, all 6 offsets in one projection call."""
        offs = np.concatenate([np.eye(3), -np.eye(3)]) * h
        uv, _ = self.project(X[None] + offs)
        J = (uv[:3] - uv[3:]) / (2 * h)  # (3, V, 2)
        return np.nan_to_num(J.reshape(3, -1).T)

    def centres(self) -> np.ndarray:
        return se3.inv(self.T)[:, :3, 3]


def max_triangulation_angle_deg(X: np.ndarray, centres: np.ndarray) -> float:
    """Largest angle (deg) between the rays from ``centres`` (V, 3) to the point ``X`` (3,)."""
    r = X[None] - centres
    r /= np.maximum(np.linalg.norm(r, axis=1, keepdims=True), 1e-12)
    c = np.clip(r @ r.T, -1.0, 1.0)
    return float(np.degrees(np.arccos(c.min()))) if len(r) > 1 else 0.0


def _refine(views: _Views, X0: np.ndarray, p: TriangulateParams) -> np.ndarray:
    lo, hi = np.array(p.bounds_lo), np.array(p.bounds_hi)
    X0 = np.clip(X0, lo + 1e-9, hi - 1e-9)
    lam = p.lambda_z

    def fun(X):
        return np.concatenate([views.residuals(X), [np.sqrt(lam * max(X[2], 0.0))]])

    def jac(X):
        J = views.jacobian(X)
        jz = np.zeros((1, 3))
        jz[0, 2] = 0.5 * np.sqrt(lam / max(X[2], 1e-12))
        return np.concatenate([J, jz])

    res = least_squares(fun, X0, jac=jac, bounds=(lo, hi), loss="huber", f_scale=p.huber_px, method="trf",
                        x_scale="jac", max_nfev=50, xtol=1e-10, ftol=1e-10)
    return res.x


def triangulate_track(uv: np.ndarray, T_world_cam: np.ndarray, camera: Camera,
                      params: TriangulateParams | None = None, valid: np.ndarray | None = None) -> TrackResult:
    """One track: ``uv`` (T, 2) pixels seen by ``camera`` at poses ``T_world_cam`` (T, 4, 4) -> the point in
    the first camera frame (the frame of ``T_world_cam[0]``). ``valid`` (T,) masks views out (NaN pixels
    are masked too)."""
    p = params or TriangulateParams()
    uv = np.asarray(uv, float)
    T = len(uv)
    if T_world_cam.shape != (T, 4, 4):
        raise ValueError(f"triangulate_track: uv {uv.shape} and T_world_cam {T_world_cam.shape} disagree")
    use = np.all(np.isfinite(uv), 1) if valid is None else (np.asarray(valid, bool) & np.all(np.isfinite(uv), 1))
    idx = np.nonzero(use)[0]
    if len(idx) < max(p.min_views, 2):
        return _fail(T, f"{len(idx)} valid views, need >= {p.min_views}")
    T_cam_cam0 = se3.inv(se3.inv(T_world_cam[0])[None] @ T_world_cam[idx])
    views = _Views(camera, T_cam_cam0, uv[idx])
    # 1. robust start: pycolmap LO-RANSAC on the reprojection error
    import pycolmap

    opt = pycolmap.EstimateTriangulationOptions()
    opt.residual_type = pycolmap.TriangulationResidualType.REPROJECTION_ERROR
    opt.ransac.max_error = p.ransac_max_error_px
    opt.ransac.max_num_trials = p.ransac_trials
    opt.ransac.random_seed = p.seed
    opt.min_tri_angle = 0.0  # degeneracy is judged below, with its reason
    cam = camera._colmap()
    est = pycolmap.estimate_triangulation(uv[idx] + 0.5, [_rigid(t) for t in T_cam_cam0], [cam] * len(idx), opt)
    if est is None:
        return _fail(T, "no RANSAC consensus (pycolmap.estimate_triangulation found no point)")
    X = np.asarray(est["xyz"], float)
    inl = np.asarray(est["inliers"], bool)
    # 2./3. refine on the inliers; re-select inliers at the refined point; refine again if they changed
    for _ in range(3):
        if inl.sum() < p.min_views:
            break
        sub = _Views(camera, T_cam_cam0[inl], uv[idx][inl])
        X = _refine(sub, X, p)
        new = views.errors(X) < p.ransac_max_error_px
        if np.array_equal(new, inl):
            break
        inl = new
    full = np.zeros(T, bool)
    full[idx[inl]] = True
    angle = max_triangulation_angle_deg(X, views.centres()[inl]) if inl.any() else 0.0
    if inl.sum() < p.min_views:
        return _fail(T, f"{int(inl.sum())} inlier views, need >= {p.min_views}", full, angle)
    if angle < p.min_angle_deg:
        return _fail(T, f"too little motion: largest triangulation angle {angle:.2f} deg < {p.min_angle_deg} deg",
                     full, angle)
    sub = _Views(camera, T_cam_cam0[inl], uv[idx][inl])
    r = sub.residuals(X)
    err = float(np.linalg.norm(r.reshape(-1, 2), axis=1).mean())
    J = sub.jacobian(X)
    dof = max(len(r) - 3, 1)
    cov = (r @ r / dof) * np.linalg.pinv(J.T @ J)
    if p.depth_bias:
        X = X + p.depth_bias * X / np.linalg.norm(X)
    return TrackResult(X, full, err, angle, cov, True)


def triangulate_linear(uv: np.ndarray, T_world_cam: np.ndarray, camera: Camera) -> np.ndarray:
    """Baseline: the linear least-squares intersection of every view's ray (the multi-view midpoint),
    no robustness. uv (N, T, 2) -> (N, 3) first camera frame; vectorised over points."""
    uv = np.asarray(uv, float)
    T_cam0_cam = se3.inv(T_world_cam[0])[None] @ T_world_cam
    rays = camera.unproject(uv)  # (N, T, 3) camera frames
    d = np.einsum("tij,ntj->nti", T_cam0_cam[:, :3, :3], rays)
    c = T_cam0_cam[:, :3, 3]
    # least squares point closest to all rays: sum (I - d d^T) (X - c) = 0
    P = np.eye(3)[None, None] - d[..., :, None] * d[..., None, :]
    A = P.sum(1)
    b = np.einsum("ntij,tj->ni", P, c)
    return np.linalg.solve(A, b[..., None])[..., 0]


def triangulate_tracks(uv: np.ndarray, vis: np.ndarray, T_world_cam: np.ndarray, camera: Camera,
                       params: TriangulateParams | None = None) -> list[TrackResult]:
    """Every track: uv (N, T, 2), vis (N, T) -> N results."""
    return [triangulate_track(uv[n], T_world_cam, camera, params, vis[n]) for n in range(len(uv))]


@stage("triangulate", upstream=("ingest", "epipolar_filter"), params=TriangulateParams)
def triangulate(inputs, params: TriangulateParams) -> Output:
    ing, ep = inputs["ingest"], inputs["epipolar_filter"]
    camera = Camera.from_dict(ing.attrs["camera"])
    uv, keep, frames = ep["uv"], ep["keep"], ep["frames"]
    T_world_cam = ing["T_world_cam"][frames]
    res = triangulate_tracks(uv, keep, T_world_cam, camera, params)
    names = ep.attrs["point_names"]
    bad = [f"{names[n]}: {r.reason}" for n, r in enumerate(res) if not r.ok]
    return Output(
        arrays={"object_points": np.stack([r.point_cam0 for r in res]), "ok": np.array([r.ok for r in res]),
                "inliers": np.stack([r.inliers for r in res]),
                "reproj_error_px": np.array([r.reproj_error_px for r in res]),
                "max_angle_deg": np.array([r.max_angle_deg for r in res]),
                "covariance": np.stack([r.covariance for r in res]),
                "n_inliers": np.array([r.n_inliers for r in res])},
        attrs={"point_names": names, "failed": bad, "width": camera.width})  # failed points: the shapes stage
        # completes them or drops the demonstration
