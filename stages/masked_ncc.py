"""Masked normalised cross-correlation of many templates against one image, by FFT.

The same two scores as OpenCV's ``cv2.matchTemplate(image, templ, method, mask=mask)`` with
``TM_CCOEFF_NORMED`` (mean-free, per channel) and ``TM_CCORR_NORMED`` (un-centred), both summed over the
colour channels, for a binary mask. OpenCV's masked path transforms the image again for each of its
correlations and each call; here the image's spectra are computed once (``MaskedNCC(image)``) and every
template costs four forward and five inverse real transforms of the image's size, for both scores together.
The transforms are OpenCV's (``cv2.dft`` / ``cv2.idft`` in float64, packed real spectra, with
``nonzeroRows`` telling them where the template and the wanted output lie): 2.5x cheaper than SciPy's
``rfft2``/``irfft2`` on the grounding's 256 px frames, the scores equal to theirs to the last bit there
(``benchmarks.stages``, ``docs/benchmarks.md``).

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
        import cv2

        self._cv2 = cv2
        img = np.asarray(image, np.float64)
        img = img[..., None] if img.ndim == 2 else img  # (H, W, C)
        self.H, self.W, self.C = img.shape
        # circular correlation of size >= the image's leaves every valid position free of wrap-around
        self.shape = (cv2.getOptimalDFTSize(self.H), cv2.getOptimalDFTSize(self.W))
        planes = [img[..., c] for c in range(self.C)] + [(img ** 2).sum(-1)]
        # (C + 1) spectra (Hf, Wf), OpenCV's packed real layout: each channel, then sum_c I_c^2
        self.F_image = [self._forward(p) for p in planes]

    def _forward(self, a: np.ndarray) -> np.ndarray:
        """The packed spectrum (Hf, Wf) of ``a`` (h, w) zero-padded to the transform's size."""
        buf = np.zeros(self.shape, np.float64)
        buf[:a.shape[0], :a.shape[1]] = a
        return self._cv2.dft(buf, nonzeroRows=a.shape[0])

    def _correlate(self, F: np.ndarray, rows: int, cols: int) -> np.ndarray:
        """The circular correlation whose spectrum is ``F``, at its valid (rows, cols) lags."""
        cv2 = self._cv2
        return cv2.idft(F, flags=cv2.DFT_REAL_OUTPUT | cv2.DFT_SCALE, nonzeroRows=rows)[:rows, :cols]

    def __call__(self, templ: np.ndarray, mask: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        cv2 = self._cv2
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
        rows, cols = self.H - h + 1, self.W - w + 1
        F_i = self.F_image
        F_m = self._forward(m)
        spectrum = cv2.mulSpectrums(F_i[0], self._forward(tm[0]), 0, conjB=True)
        for c in range(1, C):
            spectrum += cv2.mulSpectrums(F_i[c], self._forward(tm[c]), 0, conjB=True)
        A = self._correlate(spectrum, rows, cols)  # sum_c corr(I_c, T_c M)
        B = [self._correlate(cv2.mulSpectrums(F_i[c], F_m, 0, conjB=True), rows, cols) for c in range(C)]
        S = self._correlate(cv2.mulSpectrums(F_i[C], F_m, 0, conjB=True), rows, cols)  # masked sum of sum_c I_c^2
        t_var = float((((tm - mu[:, None, None] * m) ** 2)).sum())  # sum over the mask of (T - mean)^2
        i_var = S - sum(b * b for b in B) / n
        num = A - sum(mu_c * b for mu_c, b in zip(mu, B))
        with np.errstate(invalid="ignore", divide="ignore"):
            ccoeff = num / np.sqrt(t_var * np.where(i_var > 0.5, i_var, np.nan))
            ccorr = A / np.sqrt(float((tm ** 2).sum()) * np.where(S > 0, S, np.nan))
        return ccoeff, ccorr
