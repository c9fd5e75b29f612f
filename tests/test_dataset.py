"""The whole DAG on a few simulated bread demonstrations: the store contract, the figures against ground
truth, and an incremental re-run of one stage."""
from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest

from pipeline.cli import main as cli_main
from pipeline.runner import manifests
from pipeline.store import read_store
from sim_eval.record import RecordParams, record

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
                   "--quiet", "--set", "outliers.enabled=false", *args])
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
    assert computed == {"triangulate", "episode", "outliers", "augment", "quality"}, computed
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
