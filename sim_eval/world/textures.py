"""Procedural textures (PNG bytes) so that trackers and feature matchers have something to hold.

Each texture is a pure function of (kind, seed): objects keep their look across episodes
(the expert labels on the reference frame must transfer), tables and distractors vary. The world paints
its table and distractors; each task module paints its own objects (``Task.looks``).
"""
from __future__ import annotations

import cv2
import numpy as np


def _noise(rng: np.random.Generator, size: int, octaves=(4, 8, 16, 32), weights=(1.0, 0.6, 0.4, 0.25)) -> np.ndarray:
    out = np.zeros((size, size))
    for o, w in zip(octaves, weights):
        small = rng.standard_normal((o, o))
        out += w * cv2.resize(small, (size, size), interpolation=cv2.INTER_CUBIC)
    out -= out.min()
    return out / max(out.max(), 1e-9)


def _blobs(rng, img, n, rmin, rmax, colors):
    size = img.shape[0]
    for _ in range(n):
        c = colors[rng.integers(len(colors))]
        cv2.circle(img, (int(rng.integers(size)), int(rng.integers(size))), int(rng.integers(rmin, rmax)),
                   tuple(int(v) for v in c), -1, lineType=cv2.LINE_AA)


def blobs(rng: np.random.Generator, img: np.ndarray, n: int, rmin: int, rmax: int, colors) -> None:
    """Draw ``n`` random filled discs of the given colours on ``img`` (in place)."""
    _blobs(rng, img, n, rmin, rmax, colors)


def _table(rng, n, size):
    stripes = np.sin(np.linspace(0, rng.uniform(20, 40), size))[None, :, None]
    base = np.array(rng.uniform([120, 80, 50], [190, 140, 100])) * (0.8 + 0.12 * stripes + 0.15 * n)
    img = base.clip(0, 255).astype(np.uint8)
    _blobs(rng, img, 25, 1, 3, [(90, 60, 40), (200, 170, 130)])
    return img


def _distractor(rng, n, size):
    col = rng.uniform(40, 230, 3)
    img = (col * (0.6 + 0.6 * n)).clip(0, 255).astype(np.uint8)
    _blobs(rng, img, 50, 2, 8, [tuple(int(c) for c in rng.uniform(0, 255, 3)) for _ in range(3)])
    return img


WORLD_LOOKS = {"table": _table, "distractor": _distractor}  # the shared world's own looks


def texture(kind: str, seed: int, looks: dict | None = None, size: int = 256) -> np.ndarray:
    """(size, size, 3) uint8 RGB of ``kind``: the world's table and distractors, or a task's look
    (``looks``: kind -> painter(rng, noise (S, S, 1), S), sim_eval.tasks.base.Painter)."""
    painter = WORLD_LOOKS.get(kind) or (looks or {}).get(kind)
    if painter is None:
        raise ValueError(f"unknown texture kind {kind!r}")
    rng = np.random.default_rng([seed, sum(map(ord, kind))])
    n = _noise(rng, size)[..., None]
    return painter(rng, n, size)


def png(img: np.ndarray) -> bytes:
    ok, buf = cv2.imencode(".png", img[..., ::-1])
    if not ok:
        raise RuntimeError("PNG encoding failed")
    return buf.tobytes()
