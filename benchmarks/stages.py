"""Processing stages.

1. Triangulation per point at 50 views with 30 % gross outliers: ours (pycolmap LO-RANSAC start + Huber
   refinement through the fisheye model), a plain linear triangulation, and pycolmap's RANSAC alone, in one
   run; RMS 3D error against the Cramer-Rao bound of the same tracks (sigma^2 (sum J^T J)^-1 over the true
   inlier views at the true point).
2. The masked NCC of grounding (``stages.masked_ncc``): a template's two scores over a 256 px frame (the
   grounding's size for 512 px frames), at the search's 6 scales x 24 rotations, by OpenCV's transforms (the
   default) and by SciPy's (the implementation before), in one run: ms per template, the ratio, and the
   largest score difference.
3. The whole DAG over recorded bread episodes (reusing bench_out/record's recordings when present):
   episodes/s on 1 worker and on 2.
"""
from __future__ import annotations

import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

from sim_eval.tasks import DEFAULT_TASK

REPO = Path(__file__).resolve().parent.parent


def _crb_trace(camera, T_cam_cam0, X, sigma):
    """trace of sigma^2 (sum_i J_i^T J_i)^-1 (m^2) for views T_cam_cam0 (V, 4, 4) of X (3,)."""
    h = 1e-6
    JtJ = np.zeros((3, 3))
    for T in T_cam_cam0:
        f = lambda x: camera.project((T[:3, :3] @ x + T[:3, 3])[None])[0][0]  # noqa: E731
        J = np.stack([(f(X + h * e) - f(X - h * e)) / (2 * h) for e in np.eye(3)], 1)
        JtJ += J.T @ J
    return float(sigma ** 2 * np.trace(np.linalg.inv(JtJ)))


def triangulation(points: int = 200, views: int = 50, outliers: float = 0.3, sigma: float = 1.0) -> dict:
    import pycolmap

    from geometry import se3
    from sim_eval.recorder.record import RecordParams, rgb_camera
    from stages.triangulate import TriangulateParams, _rigid, triangulate_linear, triangulate_track

    cam = rgb_camera(RecordParams(width=1408))  # Aria's full resolution, f = 610 px
    rng = np.random.default_rng(0)
    tracks = []
    for _ in range(points):
        X = np.array([rng.uniform(-0.15, 0.15), rng.uniform(-0.1, 0.15), rng.uniform(0.4, 0.8)])
        eye = lambda i: np.array([-0.1 + 0.2 * i / (views - 1), rng.normal(0, 0.01), rng.normal(0, 0.01)])  # noqa: E731
        T = np.stack([se3.look_at(eye(i), X + rng.normal(0, 0.03, 3), up=np.array([0, -1.0, 0])) for i in range(views)])
        T = se3.inv(T[0])[None] @ T
        uv, ok = cam.project(se3.apply(se3.inv(T), np.repeat(X[None, None], views, 0))[:, 0])
        obs = uv + rng.normal(0, sigma, uv.shape)
        bad = rng.random(views) < outliers
        obs[bad] += rng.choice([-1, 1], (bad.sum(), 2)) * rng.uniform(20, 150, (bad.sum(), 2))
        tracks.append((X, T, obs, bad))
    # ours
    t0 = time.perf_counter()
    ours = [triangulate_track(obs, T, cam) for X, T, obs, bad in tracks]
    t_ours = (time.perf_counter() - t0) / points
    # linear, all views (vectorised per point)
    t0 = time.perf_counter()
    lin = [triangulate_linear(obs[None], T, cam)[0] for X, T, obs, bad in tracks]
    t_lin = (time.perf_counter() - t0) / points
    # pycolmap RANSAC alone
    p = TriangulateParams()
    opt = pycolmap.EstimateTriangulationOptions()
    opt.residual_type = pycolmap.TriangulationResidualType.REPROJECTION_ERROR
    opt.ransac.max_error = p.ransac_max_error_px
    opt.ransac.random_seed = 0
    ccam = cam._colmap()
    t0 = time.perf_counter()
    rans = []
    for X, T, obs, bad in tracks:
        Tcc = se3.inv(T)
        e = pycolmap.estimate_triangulation(obs + 0.5, [_rigid(t) for t in Tcc], [ccam] * views, opt)
        rans.append(np.asarray(e["xyz"]) if e is not None else np.full(3, np.nan))
    t_rans = (time.perf_counter() - t0) / points
    crb = np.sqrt(np.mean([_crb_trace(cam, se3.inv(T)[~bad], X, sigma) for X, T, obs, bad in tracks]))

    def rms(est):
        E = np.array([e - t[0] for e, t in zip(est, tracks)])
        return float(np.sqrt(np.nanmean(np.sum(E ** 2, 1))))

    r_ours = rms([r.point_cam0 for r in ours])
    res = {"points": points, "views": views, "outliers": outliers, "sigma_px": sigma, "crb_rms_mm": round(1e3 * crb, 3),
           "ours_ms": round(1e3 * t_ours, 2), "ours_rms_mm": round(1e3 * r_ours, 3), "ours_over_crb": round(r_ours / crb, 3),
           "ours_ok": int(sum(r.ok for r in ours)),
           "linear_ms": round(1e3 * t_lin, 3), "linear_rms_mm": round(1e3 * rms(lin), 2),
           "ransac_ms": round(1e3 * t_rans, 3), "ransac_rms_mm": round(1e3 * rms(rans), 3),
           "ransac_over_crb": round(rms(rans) / crb, 3)}
    print(f"triangulation, {points} points x {views} views at 1408 px, sigma {sigma} px, {int(100 * outliers)} % gross outliers:")
    print(f"  Cramer-Rao bound (RMS)      {1e3 * crb:8.2f} mm")
    print(f"  ours (LO-RANSAC + Huber)    {res['ours_rms_mm']:8.2f} mm = {res['ours_over_crb']:.2f}x bound, "
          f"{res['ours_ms']:.2f} ms/point (target <= 5 ms, <= 1.2x)")
    print(f"  pycolmap RANSAC alone       {res['ransac_rms_mm']:8.2f} mm = {res['ransac_over_crb']:.2f}x bound, "
          f"{res['ransac_ms']:.3f} ms/point")
    print(f"  linear, every view          {res['linear_rms_mm']:8.1f} mm, {res['linear_ms']:.3f} ms/point")
    return res


def masked_ncc(repeats: int = 5) -> dict:
    import cv2

    from stages.masked_ncc import MaskedNCC
    from stages.matching import ClassicalParams, warped_templates

    rng = np.random.default_rng(0)
    img = cv2.GaussianBlur((rng.random((256, 256, 3)) * 255).astype(np.uint8), (7, 7), 0)
    tmpl = img[100:140, 90:150].copy()  # a 40 x 60 px region, as a labelled object at half resolution
    mask = np.full(tmpl.shape[:2], 255, np.uint8)
    warped = [(t, m) for _, _, t, m in warped_templates(tmpl, mask, ClassicalParams())]
    ms, scores = {}, {}
    for _ in range(repeats):  # alternating, the best of each
        for name in ("scipy", "opencv"):
            t0 = time.process_time()
            ncc = MaskedNCC(img, transforms=name)
            scores[name] = [ncc(t, m) for t, m in warped]
            ms[name] = min(ms.get(name, np.inf), (time.process_time() - t0) / len(warped) * 1e3)
    diff = max(float(np.nanmax(np.abs(a - b))) for sa, sb in zip(scores["opencv"], scores["scipy"])
               for a, b in zip(sa, sb))
    res = {"templates": len(warped), "scipy_ms": round(ms["scipy"], 3), "opencv_ms": round(ms["opencv"], 3),
           "ratio": round(ms["scipy"] / ms["opencv"], 2), "max_score_difference": diff}
    print(f"masked NCC, {len(warped)} templates on a 256 px frame (CPU ms a template): SciPy {ms['scipy']:.2f}, "
          f"OpenCV {ms['opencv']:.2f} ({res['ratio']:.2f}x); largest score difference {diff:.1e}")
    return res


def _cli(root: Path, *args: str) -> float:
    t0 = time.perf_counter()
    r = subprocess.run([sys.executable, "-m", "pipeline.cli", *args, "--root", str(root)], capture_output=True,
                       text=True, env={**os.environ, "MUJOCO_GL": "egl"})
    if r.returncode not in (0,):
        raise RuntimeError(r.stdout[-2000:] + r.stderr[-2000:])
    return time.perf_counter() - t0


def dag_throughput(out: Path, episodes: int) -> dict:
    rec = REPO / "recordings" / DEFAULT_TASK  # `make dataset` made them; else bench_out/record's
    if len(list(rec.glob("ep*"))) < episodes:
        rec = REPO / "bench_out" / "record" / "recordings" / DEFAULT_TASK
    shutil.rmtree(out, ignore_errors=True)
    shutil.copytree(REPO / "datasets/bread", out / "datasets/bread", ignore=shutil.ignore_patterns("dataset.zarr", "runs", "report"))
    if len(list(rec.glob("ep*"))) >= episodes:
        (out / "recordings").mkdir(parents=True)
        os.symlink(rec, out / "recordings" / DEFAULT_TASK)
    else:
        _cli(out, "record", "--task", DEFAULT_TASK, "--episodes", str(episodes))
    _cli(out, "dataset", "--task", DEFAULT_TASK, "--episodes", str(episodes), "--no-record", "--quiet", "--only", "ingest")
    rows = {}
    for w in (1, 2):  # ingest cached: the processing stages only
        for st in (p for p in (out / "cache").iterdir() if p.is_dir() and p.name != "ingest"):
            shutil.rmtree(st)
        # --full: plan every key (else the up-to-date check of the run before sees nothing changed and skips them all)
        rows[w] = _cli(out, "dataset", "--task", DEFAULT_TASK, "--episodes", str(episodes), "--no-record", "--quiet",
                       "--workers", str(w), "--full")
    print(f"whole DAG after ingest on {episodes} bread episodes: 1 worker {rows[1]:.1f} s "
          f"({episodes / rows[1]:.2f} episodes/s), 2 workers {rows[2]:.1f} s ({episodes / rows[2]:.2f} episodes/s): "
          f"{rows[1] / rows[2]:.2f}x")
    return {"episodes": episodes, "dag_1w_s": round(rows[1], 1), "dag_2w_s": round(rows[2], 1),
            "eps_per_s_1w": round(episodes / rows[1], 3), "eps_per_s_2w": round(episodes / rows[2], 3),
            "speedup": round(rows[1] / rows[2], 2)}


def run(out: Path, episodes: int = 40) -> dict:
    return {"triangulation": triangulation(), "masked_ncc": masked_ncc(), "dag": dag_throughput(out, episodes)}


if __name__ == "__main__":
    import sys

    if sys.argv[1:] == ["dag"]:
        dag_throughput(REPO / "bench_out" / "stages", 40)
    elif sys.argv[1:] == ["ncc"]:
        masked_ncc()
    else:
        triangulation()
