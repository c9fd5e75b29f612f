"""Rigid fits between point sets."""
from __future__ import annotations

import numpy as np

from . import se3

def kabsch(src: np.ndarray, dst: np.ndarray) -> np.ndarray:
    """Per frame, the rigid T (..., 4, 4) minimising sum |T src - dst|^2 for (..., N, 3) point sets."""
    cs, cd = src.mean(-2, keepdims=True), dst.mean(-2, keepdims=True)
    H = np.swapaxes(src - cs, -1, -2) @ (dst - cd)
    U, _, Vt = np.linalg.svd(H)
    d = np.sign(np.linalg.det(np.swapaxes(Vt, -1, -2) @ np.swapaxes(U, -1, -2)))
    D = np.zeros(H.shape)
    D[..., 0, 0] = 1.0
    D[..., 1, 1] = 1.0
    D[..., 2, 2] = d
    R = np.swapaxes(Vt, -1, -2) @ D @ np.swapaxes(U, -1, -2)
    t = cd[..., 0, :] - np.einsum("...ij,...j->...i", R, cs[..., 0, :])
    return se3.make_T(R, t)
