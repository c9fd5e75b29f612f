"""The whole DAG on a few simulated bread demonstrations: the store contract, the figures against ground
truth, and an incremental re-run of one stage."""
from __future__ import annotations

import json
import os
import shutil
from pathlib import Path

import numpy as np
import pytest

from pipeline.cli import main as cli_main
from pipeline.runner import manifests
from pipeline.store import read_store
from sim_eval.recorder.record import RecordParams, record

REPO = Path(__file__).resolve().parents[1]
N = 4


@pytest.fixture(scope="module")
def project(tmp_path_factory):
    root = tmp_path_factory.mktemp("proj")
    shutil.copytree(REPO / "datasets" / "bread", root / "datasets" / "bread",
                    ignore=shutil.ignore_patterns("dataset.zarr", "runs", "report"))
    record(root / "recordings", "bread", N, params=RecordParams(), scheduler="sync", progress=False)
    return root


def _run(root: Path, *args: str) -> dict:
    rc = cli_main(["dataset", "--task", "bread", "--root", str(root), "--no-record", "--scheduler", "sync",
                   "--quiet", *args])
    assert rc == 0
    return json.loads(manifests(root / "datasets" / "bread")[-1].read_text())


def test_dataset_store_contract_and_figures(project):
    m = _run(project)
    attrs, arrays, ep_attrs = read_store(project / "datasets" / "bread" / "dataset.zarr")
    names = attrs["point_names"]
    assert len(names) == 11 and attrs["action_keys"][-1] == "gripper" and "first camera frame" in attrs["frame"]
    assert set(attrs["provenance"]) >= {"ingest", "triangulate", "augment"}
    sources = {a["source_episode"] for a in ep_attrs.values()}
    kept = len(sources)
    assert kept >= N - 1, attrs["dropped"]
    copies = 1 + m["stages"]["augment"]["params"]["copies"]
    assert len(arrays) == kept * copies
    for eid, arr in arrays.items():
        assert arr["object_points"].shape == (11, 3) and arr["object_points"].dtype == np.float32
        assert arr["actions"].ndim == 2 and arr["actions"].shape[1] == 7 and arr["actions"].dtype == np.float32
        assert set(np.unique(arr["actions"][:, 6])) <= {-1.0, 1.0}
        aug = ep_attrs[eid]["augmentation"]
        assert (aug == "none") == ("-a" not in eid)
        # gravity in the episode frame: the simulated world's -z seen from the first camera, rotated with the copy
        src = ep_attrs[eid]["source_episode"]
        R_aug = np.eye(3) if aug == "none" else np.array(aug["rotation"])
        assert np.allclose(arr["gravity"], R_aug @ arrays[src]["gravity"], atol=1e-6)
        assert np.isclose(np.linalg.norm(arr["gravity"]), 1.0, atol=1e-6)
        assert aug != "none" or arr["gravity"][1] > 0.3  # the head camera looks forward and down: gravity points image-down (+y)
    # 4 demonstrations (fewer reach it when one fails to triangulate): the MAD rule needs 10
    # (outliers.min_demonstrations) and says it kept them all
    assert any(n.startswith("MAD rule not applied: ") and n.endswith("< outliers.min_demonstrations = 10; every "
                            "demonstration kept") for n in attrs["report"]["notes"]), attrs["report"].get("notes")
    assert not attrs["outliers"]["rejected"]
    assert "Rules not applied" in (project / "datasets" / "bread" / "report" / "summary.md").read_text()
    fig = attrs["report"]["figures"]
    # loose bounds that still fail on a broken stage (the acceptance figures come from `make bench`)
    assert fig["triangulation_error_mm"]["median"] < 30.0
    assert fig["action_error_cm"]["median"] < 3.0
    assert fig["reproj_error_px"]["median"] < 2.0
    assert (project / "datasets" / "bread" / "report" / "object_points.png").exists()


def test_depth_bias_recomputes_triangulate_and_what_follows_only(project):
    _run(project)
    m = _run(project, "--set", "triangulate.depth_bias=0.05")
    computed = {n for n, s in m["stages"].items() if s["computed"]}
    assert computed == {"triangulate", "shapes", "pinch", "episode", "outliers", "augment", "quality"}, computed
    for n in ("ingest", "hand_fusion", "actions", "correspondence", "tracking", "epipolar_filter"):
        assert len(m["stages"][n]["cached"]) >= N - 1 and not m["stages"][n]["computed"]


def test_editing_the_labels_invalidates_correspondence_and_nothing_before_it(tmp_path):
    from pipeline.runner import RunConfig, Runner

    task_dir = tmp_path / "datasets" / "bread"
    shutil.copytree(REPO / "datasets" / "bread", task_dir, ignore=shutil.ignore_patterns("dataset.zarr", "runs", "report"))

    def fingerprints():
        cfg = RunConfig(task="bread", dag_ref="stages.dag:build", recordings=str(tmp_path / "recordings"),
                        cache_root=str(tmp_path / "cache"), dataset_dir=str(task_dir))
        return {n: i.fingerprint for n, i in Runner(cfg).info.items()}

    before = fingerprints()
    labels = json.loads((task_dir / "labels.json").read_text())
    labels["points"]["plate/centre"][0] += 1.0
    (task_dir / "labels.json").write_text(json.dumps(labels))
    after = fingerprints()
    assert after["correspondence"] != before["correspondence"]
    assert after["ingest"] == before["ingest"] and after["hand_fusion"] == before["hand_fusion"]


def test_variant_dags_publish_their_own_store_reusing_the_cache(project):
    """The ablations' point sources: a variant DAG replaces triangulate, reuses every upstream cache entry
    and publishes into its own store; the main store is untouched."""
    main = project / "datasets" / "bread" / "dataset.zarr"
    _run(project)
    before = read_store(main)[0]["content_key"]
    m = _run(project, "--dag", "stages.dag:build_privileged", "--store", "dataset_privileged.zarr")
    assert not m["stages"]["ingest"]["computed"] and not m["stages"]["correspondence"]["computed"]
    assert len(m["stages"]["triangulate"]["computed"]) == N
    attrs, arrays, _ = read_store(project / "datasets" / "bread" / "dataset_privileged.zarr")
    assert attrs["report"]["figures"]["triangulation_error_mm"]["max"] < 1e-3  # the true keypoints
    assert (project / "datasets" / "bread" / "report-dataset_privileged" / "summary.md").exists()
    assert read_store(main)[0]["content_key"] == before
    m = _run(project, "--dag", "stages.dag:build_mono", "--store", "dataset_mono.zarr")
    fig = read_store(project / "datasets" / "bread" / "dataset_mono.zarr")[0]["report"]["figures"]
    assert 2.0 < fig["triangulation_error_mm"]["median"] < 150.0  # a depth estimate: wrong, but calibrated


def test_vision_baseline_reads_first_frames_through_the_provenance(project, tmp_path):
    from policies.model import PolicyConfig
    from policies.vision import VisionConfig, first_frames, load_vision, train_vision

    store = project / "datasets" / "bread" / "dataset.zarr"
    frames = first_frames(store, project / "cache", 32)
    assert len(frames) >= N - 1 and all(f.shape == (3, 32, 32) and 0 <= f.min() and f.max() <= 1 for f in frames.values())
    run = train_vision(store, project / "cache", tmp_path, PolicyConfig(width=32, layers=1), VisionConfig(image=32, steps=5, batch=8),
                       progress=False)
    m = load_vision(run)
    import torch

    out = m(torch.as_tensor(np.stack(list(frames.values()))[:2]), torch.zeros(2, 10, 7))
    assert out.shape == (2, 10, 7)


LEROBOT = REPO / ".lerobot"


def test_lerobot_export_is_read_by_lerobot_itself(project, tmp_path):
    """`egozero export --format lerobot` loads with LeRobot 0.4.4's LeRobotDataset, offline, with the store's
    values; delta_timestamps windows pad at the episode's ends; `--format zarr` is the native store."""
    import subprocess
    import sys

    _run(project)
    attrs, arrays, ep_attrs = read_store(project / "datasets" / "bread" / "dataset.zarr")
    out = tmp_path / "bread_lerobot"
    assert cli_main(["export", "--task", "bread", "--root", str(project), "--out", str(out)]) == 0
    assert (LEROBOT / "lerobot").is_dir(), f"{LEROBOT} missing: `make test` installs requirements-lerobot.txt there"
    npz = tmp_path / "loaded.npz"
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(LEROBOT), os.environ.get("PYTHONPATH", "")])}
    proc = subprocess.run([sys.executable, str(REPO / "tests" / "lerobot_load.py"), str(out), "egozero/bread", str(npz)],
                          env=env, capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr[-3000:]
    got = np.load(npz)
    ids = sorted(arrays)
    lengths = [len(arrays[e]["actions"]) for e in ids]
    assert int(got["len"]) == sum(lengths) and int(got["episodes"]) == len(ids) and int(got["fps"]) == 10
    starts = np.cumsum([0] + lengths)
    for name, i in (("first", 0), ("mid", sum(lengths) // 2), ("last", sum(lengths) - 1)):
        ep = int(np.searchsorted(starts, i, side="right") - 1)
        t = i - starts[ep]
        a = arrays[ids[ep]]
        assert int(got[f"{name}/episode_index"]) == ep and int(got[f"{name}/frame_index"]) == t
        assert np.array_equal(got[f"{name}/observation.environment_state"], a["object_points"].reshape(-1))
        assert np.array_equal(got[f"{name}/observation.state"], a["actions"][t])
        assert np.array_equal(got[f"{name}/action"], a["actions"][min(t + 1, lengths[ep] - 1)])
        assert str(got[f"{name}/task"]) == "put a slice of bread on a plate"
        # windows: the history [t-2, t-1, t] and the chunk [t, t+1, t+2] of next actions, clamped and flagged
        hist = [max(0, t + d) for d in (-2, -1, 0)]
        assert np.array_equal(got[f"{name}/win/observation.state"], a["actions"][hist])
        assert got[f"{name}/win/observation.state_is_pad"].tolist() == [t + d < 0 for d in (-2, -1, 0)]
        assert got[f"{name}/win/action_is_pad"].tolist() == [t + d >= lengths[ep] for d in (0, 1, 2)]
    nxt = np.concatenate([np.concatenate([arrays[e]["actions"][1:], arrays[e]["actions"][-1:]]) for e in ids])
    assert np.allclose(got["action_mean"], nxt.astype(np.float64).mean(0), atol=1e-6)
    assert int(got["action_count"][0]) == len(nxt)  # the statistics cover every step

    # --frames --unaugmented: the source demonstrations, each step with its first Aria frame
    framed = tmp_path / "bread_frames"
    assert cli_main(["export", "--task", "bread", "--root", str(project), "--out", str(framed), "--frames",
                     "--unaugmented"]) == 0
    npz2 = tmp_path / "loaded_frames.npz"
    proc = subprocess.run([sys.executable, str(REPO / "tests" / "lerobot_load.py"), str(framed), "egozero/bread",
                           str(npz2)], env=env, capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr[-3000:]
    got2 = np.load(npz2)
    sources = sorted(e for e in ids if ep_attrs[e]["augmentation"] == "none")
    assert int(got2["episodes"]) == len(sources)
    from pipeline.cache import CacheStore

    first = CacheStore(project / "cache").open("ingest", attrs["episode_keys"][sources[0]]["ingest"])["first_rgb"]
    img = np.round(got2["first/image"].transpose(1, 2, 0) * 255.0)
    assert img.shape == first.shape and np.abs(img - first).mean() < 3.0  # JPEG, quality 90

    native = tmp_path / "bread.zarr"
    assert cli_main(["export", "--task", "bread", "--root", str(project), "--format", "zarr", "--out", str(native)]) == 0
    attrs2, arrays2, _ = read_store(native)
    assert attrs2["content_key"] == attrs["content_key"] and sorted(arrays2) == ids
    assert all(np.array_equal(arrays2[e]["actions"], arrays[e]["actions"]) for e in ids)


def test_view_writes_a_demonstration_that_rerun_reads_back(project, tmp_path):
    """`egozero view`: the demonstration's frames, camera, hand, actions, tracks and object points as a .rrd,
    read back with rerun's own reader: one row per frame, the store's points."""
    from rrd_read import rrd_contents
    from pipeline.cache import CacheStore

    _run(project)
    attrs, arrays, _ = read_store(project / "datasets" / "bread" / "dataset.zarr")
    eid = sorted(attrs["episode_keys"])[0]
    out = tmp_path / "demo.rrd"
    assert cli_main(["view", "--task", "bread", "--episode", eid, "--root", str(project), "--out", str(out)]) == 0
    rows, static = rrd_contents(out)
    keys = attrs["episode_keys"][eid]
    cache = CacheStore(project / "cache")
    ing, trk, tri = (cache.open(s, keys[s]) for s in ("ingest", "tracking", "triangulate"))
    n = len(ing["t_s"])
    assert rows["/image"] == rows["/world/camera"] == n
    assert rows["/image/tracks"] == len(trk["frames"])
    assert 0 < rows["/world/hand"] <= n and 0 < rows["/world/actions/thumb"] <= n
    assert rows["/world/ground_truth/hand"] > 0
    ok = tri["ok"]
    assert np.allclose(static["/world/object_points"]["Points3D:positions"], tri["object_points"][ok])
    assert static["/world/object_points/covariance"]["Ellipsoids3D:half_sizes"].shape == (int(ok.sum()), 3)
    assert static["/world/ground_truth/object_points"]["Points3D:positions"].shape == (11, 3)
    assert cli_main(["view", "--task", "bread", "--episode", "ep9999", "--root", str(project), "--out", str(out)]) == 2


def test_native_chatter_is_silenced_unless_verbose(project, capfd, monkeypatch):
    """projectaria-tools' C++ readers print "Loaded #... records" on the process's stdout; the executors run
    every task through `Quietly`, which keeps it off the terminal unless EGOZERO_VERBOSE=1 (`egozero -v`)."""
    from pipeline.executors import Quietly
    from stages.aria_reader import read_trajectory

    folder = project / "recordings" / "bread" / "ep0000"
    monkeypatch.delenv("EGOZERO_VERBOSE", raising=False)
    traj = Quietly(read_trajectory)(folder)
    assert len(traj.t_s) > 100
    assert "Loaded #closed loop trajectory" not in capfd.readouterr().out
    monkeypatch.setenv("EGOZERO_VERBOSE", "1")
    Quietly(read_trajectory)(folder)
    assert "Loaded #closed loop trajectory" in capfd.readouterr().out
