"""Baselines and ablations: the simulated monocular depth and its tag calibration, the affordance model."""
from __future__ import annotations

from pathlib import Path

import numpy as np

from sim_eval.world.mono_depth import MonoDepthModel, simulate_mono_depth


def _scene(rng):
    uv = rng.uniform(0, 512, (11, 2))
    z = rng.uniform(0.4, 0.9, 11)
    uv_t = rng.uniform(0, 512, (4, 2))
    z_t = rng.uniform(0.4, 0.9, 4)
    return z, uv, z_t, uv_t


def test_mono_depth_calibration_removes_scale_and_shift_exactly_without_a_field():
    rng = np.random.default_rng(0)
    z, uv, z_t, uv_t = _scene(rng)
    est, info = simulate_mono_depth(z, uv, z_t, uv_t, 512, np.random.default_rng(1), MonoDepthModel(field_amplitude=0.0))
    assert abs(info["scale"] - 1) > 0.01 or abs(info["shift_m"]) > 0.01  # it was distorted ...
    assert np.allclose(est, z, atol=1e-9)  # ... and the affine fit to the tags undoes it


def test_mono_depth_field_leaves_a_smooth_calibrated_error_and_is_seeded():
    rng = np.random.default_rng(0)
    z, uv, z_t, uv_t = _scene(rng)
    p = MonoDepthModel()
    a, _ = simulate_mono_depth(z, uv, z_t, uv_t, 512, np.random.default_rng(5), p)
    b, _ = simulate_mono_depth(z, uv, z_t, uv_t, 512, np.random.default_rng(5), p)
    c, _ = simulate_mono_depth(z, uv, z_t, uv_t, 512, np.random.default_rng(6), p)
    assert np.array_equal(a, b) and not np.array_equal(a, c)
    rel = np.abs(a - z) / z
    assert 0.002 < np.median(rel) < 0.5  # wrong, but not wildly so once calibrated


def test_affordance_model_learns_grasp_and_release(tmp_path: Path):
    from pipeline.store import write_store
    from policies.affordance import AffordanceConfig, grasp_release, load_affordance, train_affordance
    import torch

    rng = np.random.default_rng(0)
    eps = {}
    for s in range(40):
        pts = rng.uniform(-0.2, 0.2, (3, 3)) + [0, 0, 0.6]
        T = 20
        w = np.linspace(0, 1, T)[:, None]
        mid = (1 - w) * pts[0] + w * pts[1]  # carry from point 0 to point 1
        a = np.c_[mid - [0.02, 0, 0], mid + [0.02, 0, 0], np.where((w[:, 0] > 0.1) & (w[:, 0] < 0.9), 1.0, -1.0)]
        eps[f"ep{s:03d}"] = ({"object_points": pts.astype(np.float32), "actions": a.astype(np.float32)},
                             {"source_episode": f"ep{s:03d}", "augmentation": "none"})
    store = tmp_path / "s.zarr"
    write_store(store, eps, {"task": "t", "content_key": "aff-v1", "point_names": ["a", "b", "c"]})
    gr = grasp_release(eps["ep000"][0]["actions"])
    assert gr.shape == (2, 6)
    run = train_affordance(store, tmp_path / "runs", AffordanceConfig(steps=1500))
    assert train_affordance(store, tmp_path / "runs", AffordanceConfig(steps=1500)) == run  # cached
    m = load_affordance(run)
    pts = np.array([[0.05, 0.05, 0.6], [-0.1, 0.1, 0.65], [0.0, 0.0, 0.6]], np.float32)
    with torch.no_grad():
        pred = m(torch.as_tensor(pts[None]))[0].numpy()
    grasp_mid = 0.5 * (pred[0, :3] + pred[0, 3:])
    release_mid = 0.5 * (pred[1, :3] + pred[1, 3:])
    assert np.linalg.norm(grasp_mid - pts[0]) < 0.05 and np.linalg.norm(release_mid - pts[1]) < 0.05
