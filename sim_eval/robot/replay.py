"""The replay check: a demonstration's processed action labels (from the store) executed by the robot in a
scene rebuilt with that demonstration's object poses. It measures the labels, not a policy: no perception,
no learning. The labels are in the demonstration's first camera frame (as MPS estimated it); the true
first-camera pose of the recording's ground truth takes them to the world, so label and camera-pose
errors both count, as they do for the policy trained on them."""
from __future__ import annotations

from pathlib import Path

import numpy as np

from geometry import se3

from sim_eval.tasks import get_task
from sim_eval.tasks.base import Layout

from .control import PacedPlayback, Pacer, Retargeter


def demo_scene(root: Path, task: str, episode_id: str, store_name: str = "dataset.zarr"):
    """(Layout of the demonstration, its actions (T, 7) in its first camera frame, T_world_cam0 (true))."""
    import zarr

    from pipeline.cache import CacheStore
    from stages.ground_truth import ground_truth

    store = root / "datasets" / task / store_name
    g = zarr.open_group(str(store), mode="r")
    if episode_id not in g["episodes"]:
        raise KeyError(f"{store}: no episode {episode_id!r}")
    ep = g["episodes"][episode_id]
    actions = np.asarray(ep["actions"][...], float)
    ep_attrs = dict(ep.attrs)
    if ep_attrs.get("augmentation", "none") != "none":
        raise ValueError(f"{store}: {episode_id} is an augmented copy; replay a source demonstration")
    keys = dict(g.attrs)["episode_keys"][ep_attrs["source_episode"]]
    ing = CacheStore(root / "cache").open("ingest", keys["ingest"])
    rec = Path(ing.attrs["recording_path"])
    found = ground_truth(rec, ing["t_s"], 0.002)
    if found is None:
        raise ValueError(f"{rec}: no ground truth, so no scene to rebuild (a simulated recording is needed)")
    gt, j, demo = found
    poses = {k: np.array(v) for k, v in demo["object_poses_t0"].items()}
    return Layout(float(demo["table_height"]), poses, target=demo.get("target")), actions, gt["T_world_cam"][j[0]]


class ReplayActor(PacedPlayback):
    """Plays a demonstration's actions open-loop, paced to the arm (``control.Pacer``): the next action once
    the TCP is within ``advance_tol_m`` of the last command, or after ``max_wait_steps`` control steps. Played
    at the recording's rate, the command ran up to 14 cm ahead of the arm while it pulled the oven door, the
    bar slipped from the gripper and the door stayed at 48-59 deg. The tolerance and the wait were chosen on
    the dev split (oven, human tips: 8/15 at the recording's rate, 12/15 with 15 mm and 5 steps, 14/15 with
    these)."""

    name = "replay"

    def __init__(self, actions_cam0: np.ndarray, T_world_cam0: np.ndarray, task: str, advance_tol_m: float = 0.008,
                 max_wait_steps: int = 10):
        self.actions, self.T_world_cam0, self.spec = actions_cam0, T_world_cam0, get_task(task).grasp
        self.pacer = Pacer(advance_tol_m, max_wait_steps)

    def reset(self, obs) -> None:
        self.obs = obs
        self.start()
        self.retarget = Retargeter.for_observation(self.spec, obs)
        T_base_cam0 = se3.inv(obs.T_world_base) @ self.T_world_cam0
        tips = se3.apply(T_base_cam0, np.stack([self.actions[:, :3], self.actions[:, 3:6]], 1))  # (T, 2, 3)
        self.actions_base = np.concatenate([tips[:, 0], tips[:, 1], self.actions[:, 6:7]], 1)

    def count(self) -> int:
        return len(self.actions_base)

    def command(self, i: int) -> tuple[np.ndarray, bool]:
        T, closed = self.retarget(self.actions_base[i])
        return self.obs.T_world_base @ T, closed


def replay_ids(root: Path, task: str, n: int, store_name: str = "dataset.zarr") -> list[str]:
    import zarr

    g = zarr.open_group(str(root / "datasets" / task / store_name), mode="r")
    ids = sorted(e for e in g["episodes"] if dict(g["episodes"][e].attrs).get("augmentation", "none") == "none")
    return ids[:n]


def human_tip_actions(task_name: str, layout: Layout, seed: int, fps: float = 15.0) -> np.ndarray:
    """(T, 7): the true tips and gripper label of a scripted demonstration on ``layout`` (``--actor human``)."""
    from sim_eval.recorder.demo import scripted_tips

    return scripted_tips(task_name, layout, np.random.default_rng(seed), fps)[1]
