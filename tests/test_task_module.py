"""A task is one unit: one module plus its datasets/<task>/ folder. A task defined in the test tree only
records, goes through the DAG and is solved by its oracle; keys of one task do not follow another's code."""
from __future__ import annotations

import ast
import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
EXTRA = Path(__file__).resolve().parent / "extra_tasks"
PACKAGES = ("pipeline", "geometry", "stages", "policies", "sim_eval")


def _env(**kw) -> dict:
    env = dict(os.environ, MUJOCO_GL="egl", EGOZERO_TASK_MODULES="cube_task",
               PYTHONPATH=os.pathsep.join([str(EXTRA), os.environ.get("PYTHONPATH", "")]))
    env.update(kw)
    return env


def _cli(root: Path, *args: str) -> subprocess.CompletedProcess:
    r = subprocess.run([sys.executable, "-m", "pipeline.cli", *args, "--root", str(root)], env=_env(),
                       capture_output=True, text=True, timeout=900)
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-3000:]
    return r


@pytest.mark.slow
def test_a_task_from_the_test_tree_records_builds_a_store_and_its_oracle_solves_it(tmp_path):
    folder = tmp_path / "datasets" / "cube"
    folder.mkdir(parents=True)
    (folder / "task.toml").write_text('description = "put the cube into the tray"\nsimulated = true\n')
    # the toy cube's classical correspondence is marginal (of its first 6 recordings, 2 kept with MuJoCo's 4x
    # multisampling, 1 with the default 0): this test is about a task module's plumbing, so it renders as
    # its task was designed, labels and recordings alike
    render = ("--set", "record.render_samples=4")
    r = subprocess.run([sys.executable, "-m", "sim_eval.recorder.labels", "--task", "cube", "--out", str(folder), *render],
                       env=_env(), capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr[-3000:]
    labels = json.loads((folder / "labels.json").read_text())
    assert sorted(labels["groups"]) == ["cube", "tray"] and len(labels["points"]) == 10
    _cli(tmp_path, "record", "--task", "cube", "--episodes", "3", "--workers", "2", *render)
    meta = [json.loads((tmp_path / f"recordings/cube/ep000{i}/ground_truth/episode.json").read_text()) for i in range(3)]
    assert all(d["success"] for m in meta for d in m["demos"])  # every scripted demonstration succeeds
    out = _cli(tmp_path, "dataset", "--task", "cube", "--episodes", "3", "--no-record", "--workers", "2", "--quiet")
    import zarr

    store = zarr.open_group(str(folder / "dataset.zarr"), mode="r")
    kept = [e for e in store["episodes"] if dict(store["episodes"][e].attrs).get("augmentation", "none") == "none"]
    assert len(kept) >= 2, out.stdout
    assert store["episodes"][kept[0]]["object_points"].shape == (10, 3)
    _cli(tmp_path, "eval", "--task", "cube", "--actor", "oracle", "--episodes", "2", "--scheduler", "sync", "--quiet",
         "--set", "eval.video_episodes=0")
    reports = list((tmp_path / "evals/cube").glob("*/report.json"))
    rep = json.loads(reports[0].read_text())
    assert rep["successes"] == 2, rep["per_episode"]


_FINGERPRINTS = """
import json, sys
from pipeline.hashing import code_fingerprint
from sim_eval.recorder.record import simulator_fingerprint
from sim_eval.tasks import task_module
from stages.dag import build
print(json.dumps({
    "record": {t: simulator_fingerprint(t) for t in ("bread", "fruit")},
    "stages": {s.name: s.fingerprint() for s in build().stages},
    "eval": code_fingerprint("sim_eval.robot.rollout"),
    "eval_task": {t: code_fingerprint(task_module(t)) for t in ("bread", "fruit")},
    "train": code_fingerprint("policies.trainer"),
}))
"""


def _fingerprints(tree: Path) -> dict:
    r = subprocess.run([sys.executable, "-c", _FINGERPRINTS], env=dict(os.environ, PYTHONPATH=str(tree)),
                       capture_output=True, text=True, timeout=300, cwd=tree)
    assert r.returncode == 0, r.stderr[-3000:]
    return json.loads(r.stdout)


def test_adding_or_editing_one_task_leaves_the_keys_of_the_others_valid(tmp_path):
    tree = tmp_path / "tree"
    for p in PACKAGES:
        shutil.copytree(ROOT / p, tree / p, ignore=shutil.ignore_patterns("__pycache__"))
    before = _fingerprints(tree)
    oven = tree / "sim_eval/tasks/oven.py"
    oven.write_text(oven.read_text().replace("horizon_steps = 70", "horizon_steps = 71  # edited"))
    shutil.copy(EXTRA / "cube_task.py", tree / "sim_eval/tasks/cube.py")  # a new task module
    after = _fingerprints(tree)
    assert after == before  # recordings, stores (every stage), runs and evaluations of bread and fruit
    bread = tree / "sim_eval/tasks/bread.py"
    bread.write_text(bread.read_text() + "\n# edited\n")
    edited = _fingerprints(tree)
    assert edited["record"]["bread"] != before["record"]["bread"]  # its own recordings follow its module
    assert edited["eval_task"]["bread"] != before["eval_task"]["bread"]
    assert edited["record"]["fruit"] == before["record"]["fruit"] and edited["stages"] == before["stages"]


def _py_files(*dirs: str):
    for d in dirs:
        yield from sorted((ROOT / d).rglob("*.py"))


def test_the_engine_imports_no_higher_layer():
    for f in _py_files("pipeline"):
        for node in ast.walk(ast.parse(f.read_text())):
            names = [a.name for a in node.names] if isinstance(node, ast.Import) else \
                [node.module or ""] if isinstance(node, ast.ImportFrom) and not node.level else []
            for n in names:
                assert n.split(".")[0] not in ("stages", "policies", "sim_eval"), f"{f.relative_to(ROOT)} imports {n}"


def test_no_task_name_literal_outside_the_task_modules():
    from sim_eval.tasks import get_task, task_names

    names = set()
    for t in (get_task(n) for n in task_names() if n != "cube"):
        names |= {t.name, *t.textures(), *(o.name for o in t.objects), *t.label_groups}
        names |= {f"{o.name}_{p.name}" for o in t.objects for p in o.parts}
    found = []
    for f in _py_files("pipeline", "geometry", "stages", "policies", "sim_eval", "benchmarks"):
        if f.is_relative_to(ROOT / "sim_eval/tasks"):
            continue
        for node in ast.walk(ast.parse(f.read_text())):
            if isinstance(node, ast.Constant) and isinstance(node.value, str) and node.value in names:
                found.append(f"{f.relative_to(ROOT)}:{node.lineno} {node.value!r}")
    assert not found, found
