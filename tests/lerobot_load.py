"""Load an export with LeRobot's own ``LeRobotDataset`` (run in a subprocess with the pinned LeRobot of
``requirements-lerobot.txt`` on PYTHONPATH; see tests/test_export.py). Offline: a missing file must read as a
format error, not as a silent download from the Hub.

    python tests/lerobot_load.py ROOT REPO_ID OUT.npz
"""
import os
import sys
import tempfile

os.environ["HF_HUB_OFFLINE"] = "1"
os.environ["HF_HOME"] = tempfile.mkdtemp(prefix="hf-home-")

import numpy as np  # noqa: E402
import torch  # noqa: E402

# torchvision's PyPI build for torch 2.13 is a CUDA build whose _C does not load on the CPU torch; its
# fake-op registrations then need the two schemas to exist (LeRobot imports torchvision for its transforms)
for _op in ("nms", "qnms"):
    try:
        torch.library.define(f"torchvision::{_op}", "(Tensor dets, Tensor scores, float iou_threshold) -> Tensor")
    except RuntimeError:
        pass

from lerobot.datasets.lerobot_dataset import LeRobotDataset  # noqa: E402

root, repo_id, out = sys.argv[1:4]
ds = LeRobotDataset(repo_id, root=root)
win = LeRobotDataset(repo_id, root=root, delta_timestamps={
    "observation.state": [-0.2, -0.1, 0.0], "action": [0.0, 0.1, 0.2]})
res = {"len": np.array(len(ds)), "episodes": np.array(ds.num_episodes), "fps": np.array(ds.fps),
       "action_mean": np.asarray(ds.meta.stats["action"]["mean"]),
       "action_count": np.asarray(ds.meta.stats["action"]["count"])}
for name, i in (("first", 0), ("mid", len(ds) // 2), ("last", len(ds) - 1)):
    s = ds[i]
    for k in ("observation.environment_state", "observation.state", "action", "episode_index", "frame_index"):
        res[f"{name}/{k}"] = s[k].numpy()
    res[f"{name}/task"] = np.array(s["task"])
    w = win[i]
    for k in ("observation.state", "action"):
        res[f"{name}/win/{k}"] = w[k].numpy()
        res[f"{name}/win/{k}_is_pad"] = w[f"{k}_is_pad"].numpy()
if "observation.images.aria_first_frame" in ds.meta.features:
    res["first/image"] = ds[0]["observation.images.aria_first_frame"].numpy()  # (3, H, W) in [0, 1]
np.savez(out, **res)
print(f"loaded {root}: {len(ds)} frames, {ds.num_episodes} episodes")
