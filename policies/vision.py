"""The image baseline (the paper's Table 1, "from vision", BAKU-like): the point policy's trunk and head with
the object-point tokens replaced by the tokens of a small CNN over the first frame.

Training pairs each demonstration's first Aria frame (read from the ``ingest`` cache entry the store's
provenance names, resized to ``image`` pixels) with its action histories and chunks, in the first camera
frame, exactly as the point policy's samples. At evaluation the first phone frame takes the Aria frame's
place: the gap between the two cameras (fisheye head-mounted vs pinhole static, a human hand vs a robot) is
what this row measures. Unaugmented copies only: a 3D augmentation has no image to go with it.
"""
from __future__ import annotations

import dataclasses
import json
import os
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import torch
from torch import nn

from pipeline.hashing import code_fingerprint, hash_parts

from .data import Samples, load_store, split_by_source
from .model import PointPolicy, PolicyConfig


@dataclass(frozen=True)
class VisionConfig:
    image: int = 64  # sized for a 2-core CPU: ~0.1 s per step
    steps: int = 600
    batch: int = 32
    lr: float = 5e-4
    seed: int = 0
    threads: int = 2


class ImagePolicy(PointPolicy):
    """A CNN (4 stride-2 convolutions) -> (image / 16)^2 feature tokens + a learned position embedding, then the point
    policy's history tokens, readout, trunk and head."""

    def __init__(self, cfg: PolicyConfig, image: int):
        super().__init__(dataclasses.replace(cfg, points=1, head="mlp", orient="camera"))  # no points to point at
        d = cfg.width
        self.image = image
        self.cnn = nn.Sequential(nn.Conv2d(3, 16, 5, 2, 2), nn.GELU(), nn.Conv2d(16, 32, 3, 2, 1), nn.GELU(),
                                 nn.Conv2d(32, 32, 3, 2, 1), nn.GELU(), nn.Conv2d(32, d, 3, 2, 1))
        n = (image // 16) ** 2
        self.pix_id = nn.Parameter(torch.randn(n, d) * 0.02)

    def forward(self, images: torch.Tensor, history: torch.Tensor) -> torch.Tensor:  # type: ignore[override]
        """images (B, 3, H, W) in [0, 1], history (B, h, 7) -> chunk (B, l, 7)."""
        B = images.shape[0]
        f = self.cnn(images).flatten(2).transpose(1, 2)  # (B, n, d)
        tok = torch.cat([self.readout.expand(B, -1, -1), f + self.pix_id, self.action_in(history) + self.step_id], 1)
        z = self.norm(self.trunk(tok))[:, 0]
        return self.head(z).view(B, self.cfg.chunk, 7)


def prepare_image(rgb: np.ndarray, size: int) -> np.ndarray:
    """(H, W, 3) uint8 -> (3, size, size) float32 in [0, 1] (the centre square, resized)."""
    import cv2

    h, w = rgb.shape[:2]
    s = min(h, w)
    y0, x0 = (h - s) // 2, (w - s) // 2
    img = cv2.resize(np.ascontiguousarray(rgb[y0:y0 + s, x0:x0 + s]), (size, size), interpolation=cv2.INTER_AREA)
    return (img.astype(np.float32) / 255.0).transpose(2, 0, 1)


def first_frames(store_path: Path, cache_root: Path, size: int) -> dict[str, np.ndarray]:
    """Source episode -> its first Aria frame (3, size, size), through the store's provenance."""
    import zarr

    from pipeline.cache import CacheStore

    attrs = dict(zarr.open_group(str(store_path), mode="r").attrs)
    cache = CacheStore(cache_root)
    out = {}
    for eid, keys in attrs.get("episode_keys", {}).items():
        entry = cache.open("ingest", keys["ingest"])
        out[eid] = prepare_image(np.asarray(entry["first_rgb"]), size)
    if not out:
        raise ValueError(f"{store_path}: no episode_keys in the store's attributes (not built by the DAG?)")
    return out


def train_vision(store_path: Path, cache_root: Path, runs_dir: Path, pcfg: PolicyConfig = PolicyConfig(),
                 cfg: VisionConfig = VisionConfig(), progress: bool = True) -> Path:
    from tqdm import tqdm

    store = load_store(store_path)
    key = hash_parts("vision", store.content_key, asdict(pcfg), {k: v for k, v in asdict(cfg).items() if k != "threads"},
                     code_fingerprint("policies.vision"))
    run = runs_dir / f"vision-{key[:16]}"
    if (run / "DONE").exists():
        return run
    torch.manual_seed(cfg.seed)
    torch.set_num_threads(cfg.threads)
    rng = np.random.default_rng(cfg.seed)
    frames = first_frames(store_path, cache_root, cfg.image)
    eps = [e for e in store.episodes if not e.augmented and e.source in frames]
    tr_eps, _ = split_by_source(eps, 0.0, cfg.seed)
    samples = Samples(tr_eps, pcfg.history, pcfg.chunk)
    images = torch.as_tensor(np.stack([frames[e.source] for e in tr_eps]))
    model = ImagePolicy(pcfg, cfg.image)
    opt = torch.optim.AdamW(model.parameters(), lr=cfg.lr, weight_decay=1e-4)
    model.train()
    for step in tqdm(range(cfg.steps), desc=f"train vision {store.task}", disable=not progress):
        idx = rng.integers(0, len(samples), cfg.batch)
        _, h, y = samples.batch(idx)
        loss, _ = model.loss(model(images[samples.ep[idx]], torch.as_tensor(h)), torch.as_tensor(y))
        opt.zero_grad(set_to_none=True)
        loss.backward()
        torch.nn.utils.clip_grad_norm_(model.parameters(), 1.0)
        opt.step()
    run.mkdir(parents=True, exist_ok=True)
    torch.save(model.state_dict(), run / "weights.pt")
    (run / "config.json").write_text(json.dumps({"kind": "vision", "key": key, "policy": pcfg.to_dict(),
                                                 "vision": asdict(cfg), "dataset": str(store_path),
                                                 "dataset_key": store.content_key,
                                                 "final_loss": float(loss.detach())}, indent=1))
    tmp = run / "DONE.tmp"
    tmp.write_text(key + "\n")
    os.replace(tmp, run / "DONE")
    return run


def load_vision(run: Path) -> ImagePolicy:
    c = json.loads((Path(run) / "config.json").read_text())
    m = ImagePolicy(PolicyConfig(**c["policy"]), c["vision"]["image"])
    m.load_state_dict(torch.load(Path(run) / "weights.pt", map_location="cpu", weights_only=True))
    return m.eval()
