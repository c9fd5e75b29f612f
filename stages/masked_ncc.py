"""Masked normalised cross-correlation of many templates against one image, by FFT.

The same two scores as OpenCV's ``cv2.matchTemplate(image, templ, method, mask=mask)`` with
``TM_CCOEFF_NORMED`` (mean-free, per channel) and ``TM_CCORR_NORMED`` (un-centred), both summed over the
colour channels, for a binary mask. OpenCV's masked path transforms the image again for each of its
correlations and each call; here the image's spectra are computed once (``MaskedNCC(image)``) and every
template costs four forward and five inverse real FFTs of the image's size, for both scores together.

In float64, the scores agree with OpenCV's within its own rounding (a few 1e-6; float32 transforms were
measured at up to 2e-4, enough to reorder near-equal placements). A window with no variance under the mask
(for images of integer grey levels, as uint8 frames are: a sum of squared deviations under 0.5) has no
mean-free score: NaN there, as OpenCV's division by zero gives.
"""
from __future__ import annotations

import numpy as np


class MaskedNCC:
    """``MaskedNCC(image)(templ, mask) -> (ccoeff, ccorr)``, each (H - h + 1, W - w + 1) float64.

    ``image`` (H, W, C) or (H, W); ``templ`` (h, w, C) or (h, w), h <= H, w <= W; ``mask`` (h, w), nonzero
    where the template counts."""

    def __init__(self, image: np.ndarray):
        import scipy.fft as fft

        self._fft = fft
        img = np.asarray(image, np.float64)
        img = img[..., None] if img.ndim == 2 else img  # (H, W, C)
        self.H, self.W, self.C = img.shape
        # circular correlation of size >= the image's leaves every valid position free of wrap-around
        self.shape = (fft.next_fast_len(self.H, real=True), fft.next_fast_len(self.W, real=True))
        planes = np.concatenate([np.moveaxis(img, -1, 0), (img ** 2).sum(-1)[None]])  # (C + 1, H, W)
        self.F_image = fft.rfft2(planes, s=self.shape, workers=1)  # (C + 1, Hf, Wf): each channel, then sum_c I_c^2

    def __call__(self, templ: np.ndarray, mask: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        t = np.asarray(templ, np.float64)
        t = t[..., None] if t.ndim == 2 else t
        h, w, C = t.shape
        if C != self.C:
            raise ValueError(f"template has {C} channels, the image {self.C}")
        if h > self.H or w > self.W:
            raise ValueError(f"template {h}x{w} larger than the image {self.H}x{self.W}")
        m = (np.asarray(mask) > 0).astype(np.float64)
        n = float(m.sum())
        if n == 0:
            raise ValueError("the mask selects no pixel")
        tm = np.moveaxis(t, -1, 0) * m  # (C, h, w)
        mu = tm.sum((1, 2)) / n  # (C,) the template's masked mean per channel
        F_t = np.conj(self._fft.rfft2(np.concatenate([tm, m[None]]), s=self.shape, workers=1))  # (C + 1, Hf, Wf)
        F_i = self.F_image
        prods = np.empty((C + 2,) + F_i.shape[1:], F_i.dtype)
        np.multiply(F_i[0], F_t[0], out=prods[0])
        for c in range(1, C):
            prods[0] += F_i[c] * F_t[c]  # sum_c corr(I_c, T_c M)
        np.multiply(F_i, F_t[C], out=prods[1:])  # masked sums of each I_c, and of sum_c I_c^2
        corr = self._fft.irfft2(prods, s=self.shape, workers=1)[:, :self.H - h + 1, :self.W - w + 1]
        A, B, S = corr[0], corr[1:C + 1], corr[C + 1]
        t_var = float((((tm - mu[:, None, None] * m) ** 2)).sum())  # sum over the mask of (T - mean)^2
        i_var = S - np.einsum("chw,chw->hw", B, B) / n
        with np.errstate(invalid="ignore", divide="ignore"):
            ccoeff = (A - np.einsum("c,chw->hw", mu, B)) / np.sqrt(t_var * np.where(i_var > 0.5, i_var, np.nan))
            ccorr = A / np.sqrt(float((tm ** 2).sum()) * np.where(S > 0, S, np.nan))
        return ccoeff, ccorr
