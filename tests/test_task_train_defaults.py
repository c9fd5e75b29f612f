"""A task's training and evaluation defaults (``[train]``, ``[eval]`` in datasets/<task>/task.toml) enter before
the user's --set."""
from __future__ import annotations

from pathlib import Path

import pytest

from pipeline.tasks import Layout, load_task, task_train_sets
from policies.trainer import parse_sets

ROOT = Path(__file__).resolve().parents[1]


def _spec(tmp_path: Path, body: str) -> Path:
    d = tmp_path / "datasets" / "toy"
    d.mkdir(parents=True)
    (d / "task.toml").write_text('dag = "stages.dag:build"\n' + body)
    return tmp_path


def test_train_table_sets_the_policy_and_the_users_set_wins(tmp_path):
    root = _spec(tmp_path, '[train]\n"policy.mid_spread" = false\n"train.steps" = 1234\n')
    sets = task_train_sets(root, "toy")
    assert sets == ["policy.mid_spread=false", "train.steps=1234"]
    pcfg, tcfg = parse_sets(sets)
    assert pcfg.mid_spread is False and tcfg.steps == 1234
    pcfg, tcfg = parse_sets(sets + ["policy.mid_spread=true"])  # as `egozero train --set` appends
    assert pcfg.mid_spread is True and tcfg.steps == 1234


def test_a_train_key_outside_policy_and_train_is_refused_naming_the_file(tmp_path):
    root = _spec(tmp_path, '[train]\n"tracking.patch_px" = 9\n')
    with pytest.raises(ValueError, match=r"task\.toml.*tracking\.patch_px"):
        load_task(Layout(root), "toy")


def test_the_shipped_specs_train_fruit_without_the_spread_term_and_bread_with_it():
    assert parse_sets(task_train_sets(ROOT, "fruit"))[0].mid_spread is False
    assert parse_sets(task_train_sets(ROOT, "bread"))[0].mid_spread is True
    assert task_train_sets(ROOT / "no-such-root", "fruit") == []


def test_eval_table_sets_the_robot_and_the_users_set_wins(tmp_path):
    from sim_eval.robot.evaluate import task_params

    root = _spec(tmp_path, '[eval]\n"scene.arm" = "impedance"\n"control.max_wait_steps" = 7\n')
    p = task_params(root, "toy", [])
    assert p.scene.arm == "impedance" and p.control.max_wait_steps == 7
    assert task_params(root, "toy", ["scene.arm=stiff"]).scene.arm == "stiff"  # as `egozero eval --set` appends
    assert task_params(tmp_path / "elsewhere", "toy", []).scene.arm == "stiff"  # no spec: the defaults


def test_an_eval_key_outside_the_eval_scopes_is_refused_naming_the_file(tmp_path):
    root = _spec(tmp_path, '[eval]\n"train.steps" = 9\n')
    with pytest.raises(ValueError, match=r"task\.toml.*train\.steps"):
        load_task(Layout(root), "toy")
