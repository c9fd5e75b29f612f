"""Procedural textures (PNG bytes) so that trackers and feature matchers have something to hold.

Each texture is a pure function of (kind, seed): objects keep their look across episodes
(the expert labels on the reference frame must transfer), tables and distractors vary.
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


def texture(kind: str, seed: int, size: int = 256) -> np.ndarray:
    """(size, size, 3) uint8 RGB."""
    rng = np.random.default_rng([seed, sum(map(ord, kind))])
    n = _noise(rng, size)[..., None]
    if kind == "bread":
        base = np.array([222, 184, 120]) * (0.75 + 0.35 * n)
        img = base.clip(0, 255).astype(np.uint8)
        _blobs(rng, img, 40, size // 40, size // 14, [(150, 110, 60), (245, 225, 185), (110, 75, 35)])
        cv2.rectangle(img, (0, 0), (size - 1, size - 1), (115, 70, 30), size // 14)
        # the crust is thick on one side only, as on a real slice: the slice has no rotational symmetry
        cv2.rectangle(img, (0, 0), (size - 1, size // 6), (90, 50, 20), -1)
    elif kind == "plate":
        img = np.full((size, size, 3), 235, np.uint8)
        for r in range(size // 2, 8, -size // 12):
            cv2.circle(img, (size // 2, size // 2), r, (40, 70, 160), 2, lineType=cv2.LINE_AA)
        _blobs(rng, img, 40, 3, 9, [(40, 70, 160), (200, 60, 60), (60, 140, 80)])
        # a printed motif on one side (plates are decorated): it fixes the plate's rotation
        cv2.ellipse(img, (size // 2, size // 2), (size // 2 - 4, size // 2 - 4), 0, -35, 35, (200, 40, 40), size // 10)
        cv2.circle(img, (size // 2 + size // 5, size // 2), size // 14, (30, 30, 30), -1, lineType=cv2.LINE_AA)
    elif kind == "table":
        stripes = np.sin(np.linspace(0, rng.uniform(20, 40), size))[None, :, None]
        base = np.array(rng.uniform([120, 80, 50], [190, 140, 100])) * (0.8 + 0.12 * stripes + 0.15 * n)
        img = base.clip(0, 255).astype(np.uint8)
        _blobs(rng, img, 25, 1, 3, [(90, 60, 40), (200, 170, 130)])
    elif kind == "oven":
        base = np.array([150, 150, 155]) * (0.8 + 0.3 * n)
        img = base.clip(0, 255).astype(np.uint8)
        for k in range(6):
            y = int((k + 0.5) * size / 6)
            cv2.line(img, (0, y), (size, y), (90, 90, 95), 2)
        _blobs(rng, img, 60, 2, 5, [(60, 60, 65), (210, 210, 215), (180, 40, 40)])
    elif kind == "oven_door":
        img = (np.array([40, 40, 45]) * (0.6 + 0.8 * n)).clip(0, 255).astype(np.uint8)
        cv2.rectangle(img, (0, 0), (size - 1, size - 1), (190, 190, 195), size // 10)
        _blobs(rng, img, 50, 2, 5, [(230, 120, 40), (200, 200, 205), (90, 90, 95)])
    elif kind in ("lemon", "lime", "tangerine"):
        col = {"lemon": (240, 215, 50), "lime": (90, 170, 50), "tangerine": (245, 130, 30)}[kind]
        img = (np.array(col) * (0.75 + 0.35 * n)).clip(0, 255).astype(np.uint8)
        _blobs(rng, img, 160, 1, 4, [tuple(int(0.7 * c) for c in col), tuple(min(255, int(1.15 * c)) for c in col)])
    elif kind.startswith("bowl_wall"):  # bowl_wall<k>: each of the 12 walls its own colour, as on a printed bowl
        k = int(kind[len("bowl_wall"):])
        hue = np.array([[[int(180 * k / 12), 200, 220]]], np.uint8)
        col = cv2.cvtColor(hue, cv2.COLOR_HSV2RGB)[0, 0].astype(float)
        img = (np.array([70, 120, 190]) * (0.8 + 0.3 * n)).clip(0, 255).astype(np.uint8)
        img[: size // 2] = (col * (0.8 + 0.3 * n[: size // 2])).clip(0, 255).astype(np.uint8)
        _blobs(rng, img, 30, 3, 9, [(240, 240, 240), (30, 30, 40), tuple(int(c) for c in col)])
    elif kind == "bowl":
        img = (np.array([70, 120, 190]) * (0.8 + 0.3 * n)).clip(0, 255).astype(np.uint8)
        _blobs(rng, img, 60, 3, 8, [(240, 240, 240), (30, 60, 120), (240, 200, 60)])
        cv2.rectangle(img, (0, 0), (size // 3, size - 1), (240, 240, 240), -1)  # a white band: fixes the rotation
        _blobs(rng, img, 20, 4, 10, [(200, 40, 40), (30, 60, 120)])
    elif kind == "distractor":
        col = rng.uniform(40, 230, 3)
        img = (col * (0.6 + 0.6 * n)).clip(0, 255).astype(np.uint8)
        _blobs(rng, img, 50, 2, 8, [tuple(int(c) for c in rng.uniform(0, 255, 3)) for _ in range(3)])
    else:
        raise ValueError(f"unknown texture kind {kind!r}")
    return img


def png(img: np.ndarray) -> bytes:
    ok, buf = cv2.imencode(".png", img[..., ::-1])
    if not ok:
        raise RuntimeError("PNG encoding failed")
    return buf.tobytes()
