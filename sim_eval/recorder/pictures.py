"""Pictures of a recordings folder: a contact sheet of first frames, and the head trajectories in 3D."""
from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np


def first_frame(rec: Path) -> np.ndarray:
    cap = cv2.VideoCapture(str(rec / "rgb/frames.avi"))
    ok, img = cap.read()
    cap.release()
    if not ok:
        raise ValueError(f"{rec / 'rgb/frames.avi'}: cannot read the first frame")
    return img[..., ::-1]


def contact_sheet(folder: Path, episodes: list[str], out: Path, cols: int = 10, thumb: int = 128) -> None:
    eps = episodes[: cols * 10]
    rows = (len(eps) + cols - 1) // cols
    sheet = np.zeros((rows * thumb, cols * thumb, 3), np.uint8)
    for k, e in enumerate(eps):
        img = cv2.resize(first_frame(folder / e), (thumb, thumb), interpolation=cv2.INTER_AREA)
        r, c = divmod(k, cols)
        sheet[r * thumb:(r + 1) * thumb, c * thumb:(c + 1) * thumb] = img
    cv2.imwrite(str(out), sheet[..., ::-1])


def head_trajectories(folder: Path, episodes: list[str], out: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig = plt.figure(figsize=(8, 7))
    ax = fig.add_subplot(projection="3d")
    for e in episodes[:50]:
        gt = np.load(folder / e / "ground_truth/frames.npz")
        meta = json.loads((folder / e / "ground_truth/episode.json").read_text())
        p = gt["T_world_cam"][:, :3, 3]
        ax.plot(p[:, 0], p[:, 1], p[:, 2], lw=0.8)
        kp = np.array(list(meta["demos"][0]["keypoints_world_t0"].values()))
        ax.scatter(kp[:, 0], kp[:, 1], kp[:, 2], s=4, c="k")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_zlabel("z (m)")
    ax.set_title(f"{folder.name}: head (RGB camera) trajectories and object keypoints at t=0")
    fig.tight_layout()
    fig.savefig(out, dpi=110)
    plt.close(fig)
