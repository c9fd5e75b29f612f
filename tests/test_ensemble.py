"""A policy ensemble: members are ordinary runs of consecutive seeds, reused; the mean chunk is axial."""
from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from policies.data import SWAP_TIPS
from policies.ensemble import EnsembleConfig, train_ensemble
from policies.inference import EnsemblePolicy, Policy, load_policy
from policies.model import PointPolicy, PolicyConfig
from policies.trainer import TrainConfig, train
from test_policy import _synthetic_store


def _policy(seed: int, **kw) -> Policy:
    torch.manual_seed(seed)
    return Policy(PointPolicy(PolicyConfig(points=4, width=32, layers=1, heads=2, dropout=0.0, **kw)))


class _Swapped:
    """A member whose every chunk is another policy's with thumb and index exchanged (the same grasp)."""

    def __init__(self, p: Policy):
        self.p, self.cfg = p, p.cfg

    def act(self, points, history):
        return self.p.act(points, history)[:, SWAP_TIPS]


def test_the_ensemble_chunk_is_the_members_mean_and_a_swapped_labelling_is_the_same_grasp():
    rng = np.random.default_rng(0)
    pts, hist = rng.normal(size=(4, 3)), rng.normal(size=(10, 7))
    a, b = _policy(0), _policy(1)
    ca, cb = a.act(pts, hist), b.act(pts, hist)
    assert np.allclose(EnsemblePolicy([a]).act(pts, hist), ca)
    assert np.allclose(EnsemblePolicy([a, _Swapped(a)]).act(pts, hist), ca)  # not collapsed to the midpoint
    # two different members: each step's mean of b aligned (swapped where it points against a) with a
    d = ((cb[:, 3:6] - cb[:, 0:3]) * (ca[:, 3:6] - ca[:, 0:3])).sum(1) < 0
    cb_aligned = np.where(d[:, None], cb[:, SWAP_TIPS], cb)
    mean = EnsemblePolicy([a, b]).act(pts, hist)
    assert np.allclose(mean, (ca + cb_aligned) / 2)
    assert np.allclose(EnsemblePolicy([a, _Swapped(b)]).act(pts, hist), mean)


def test_members_must_agree_on_what_they_read_and_predict():
    with pytest.raises(ValueError, match="chunk"):
        EnsemblePolicy([_policy(0), _policy(1, chunk=5)])
    with pytest.raises(ValueError, match="at least one"):
        EnsemblePolicy([])


def test_an_ensemble_trains_its_members_from_consecutive_seeds_and_reuses_the_single_runs(tmp_path):
    _synthetic_store(tmp_path / "s.zarr")
    pcfg = PolicyConfig(width=32, layers=1, heads=2, dropout=0.0)
    tcfg = TrainConfig(steps=40, batch=32, eval_every=20, checkpoint_every=20)
    runs = tmp_path / "runs"
    single = train(tmp_path / "s.zarr", runs, pcfg, tcfg, progress=False)  # seed 0, trained beforehand
    assert train_ensemble(tmp_path / "s.zarr", runs, pcfg, tcfg, EnsembleConfig(1), progress=False) == single
    done = (single / "DONE").stat().st_mtime_ns
    ens = train_ensemble(tmp_path / "s.zarr", runs, pcfg, tcfg, EnsembleConfig(3), progress=False)
    cfg = json.loads((ens / "config.json").read_text())
    assert cfg["seeds"] == [0, 1, 2] and cfg["members"][0] == single.name and len(set(cfg["members"])) == 3
    assert (single / "DONE").stat().st_mtime_ns == done  # seed 0 reused, not trained again
    assert len(json.loads((ens / "offline.json").read_text())) == 3
    assert train_ensemble(tmp_path / "s.zarr", runs, pcfg, tcfg, EnsembleConfig(3), progress=False) == ens
    pol = load_policy(ens)
    assert isinstance(pol, EnsemblePolicy) and len(pol.members) == 3
    assert isinstance(load_policy(single), Policy)
    rng = np.random.default_rng(1)
    pts, hist = rng.normal(size=(4, 3)), rng.normal(size=(10, 7))
    chunks = [m.act(pts, hist) for m in pol.members]
    assert not np.allclose(chunks[0], chunks[1])  # different seeds, different members
    with pytest.raises(ValueError, match="members must be >= 1"):
        train_ensemble(tmp_path / "s.zarr", runs, pcfg, tcfg, EnsembleConfig(0), progress=False)


def test_the_ensemble_scope_is_read_apart_from_the_trainers(tmp_path):
    from policies.train_cli import ensemble_config, task_configs

    sets = ["ensemble.members=3", "train.steps=7"]
    assert ensemble_config(sets) == EnsembleConfig(members=3)
    pcfg, tcfg = task_configs(tmp_path, "no_such_task", sets)  # no task.toml there: the sets alone
    assert tcfg.steps == 7
    with pytest.raises(ValueError, match="members"):
        ensemble_config(["ensemble.member=3"])
