"""Masked normalised cross-correlation of many templates against one image, by FFT.

The same two scores as OpenCV's ``cv2.matchTemplate(image, templ, method, mask=mask)`` with
``TM_CCOEFF_NORMED`` (mean-free, per channel) and ``TM_CCORR_NORMED`` (un-centred), both summed over the
colour channels, for a binary mask. OpenCV's masked path transforms the image again for each of its
correlations and each call; here the image's spectra are computed once (``MaskedNCC(image)``) and every
template costs four forward and five inverse real transforms of the image's size, for both scores together.
The transforms are OpenCV's by default (``cv2.dft`` / ``cv2.idft`` in float64, packed real spectra, with
``nonzeroRows`` telling them where the template and the wanted output lie); ``transforms="scipy"`` uses
SciPy's ``rfft2`` / ``irfft2`` instead (the implementation before; ``make bench`` times both, and the tests
hold them to the same scores within 1e-12; on the recordings they differ in the last bits, a few 1e-15).

In float64, the scores agree with OpenCV's within its own rounding (a few 1e-6; float32 transforms were
measured at up to 2e-4, enough to reorder near-equal placements). A window with no variance under the mask
(for images of integer grey levels, as uint8 frames are: a sum of squared deviations under 0.5) has no
mean-free score: NaN there, as OpenCV's division by zero gives.
"""
from __future__ import annotations

import numpy as np


class _OpenCVTransforms:
    """Real 2D transforms of a fixed size (Hf, Wf) by OpenCV, spectra in its packed (CCS) layout."""

    def __init__(self, H: int, W: int):
        import cv2

        self.cv2 = cv2
        self.shape = (cv2.getOptimalDFTSize(H), cv2.getOptimalDFTSize(W))

    def forward(self, a: np.ndarray) -> np.ndarray:
        """The spectrum of ``a`` (h, w) zero-padded to the transform's size."""
        buf = np.zeros(self.shape, np.float64)
        buf[:a.shape[0], :a.shape[1]] = a
        return self.cv2.dft(buf, nonzeroRows=a.shape[0])

    def correlate(self, F_a: np.ndarray | None, F_b: np.ndarray, rows: int, cols: int) -> np.ndarray:
        """The circular correlation sum_x a(p + x) b(x) of the signals of spectra ``F_a``, ``F_b``, at the lags
        p in (rows, cols); with ``F_a`` None, the correlation whose spectrum ``F_b`` already is (a sum of
        ``product``s)."""
        cv2 = self.cv2
        F = F_b if F_a is None else cv2.mulSpectrums(F_a, F_b, 0, conjB=True)
        return cv2.idft(F, flags=cv2.DFT_REAL_OUTPUT | cv2.DFT_SCALE, nonzeroRows=rows)[:rows, :cols]

    def product(self, F_a: np.ndarray, F_b: np.ndarray) -> np.ndarray:
        """The spectrum of the correlation of ``a`` with ``b``."""
        return self.cv2.mulSpectrums(F_a, F_b, 0, conjB=True)


class _SciPyTransforms:
    """The same by SciPy's real FFTs (complex half spectra)."""

    def __init__(self, H: int, W: int):
        import scipy.fft as fft

        self.fft = fft
        self.shape = (fft.next_fast_len(H, real=True), fft.next_fast_len(W, real=True))

    def forward(self, a: np.ndarray) -> np.ndarray:
        return self.fft.rfft2(a, s=self.shape, workers=1)

    def correlate(self, F_a: np.ndarray | None, F_b: np.ndarray, rows: int, cols: int) -> np.ndarray:
        F = F_b if F_a is None else self.product(F_a, F_b)
        return self.fft.irfft2(F, s=self.shape, workers=1)[:rows, :cols]

    def product(self, F_a: np.ndarray, F_b: np.ndarray) -> np.ndarray:
        return F_a * np.conj(F_b)


TRANSFORMS = {"opencv": _OpenCVTransforms, "scipy": _SciPyTransforms}


class MaskedNCC:
    """``MaskedNCC(image)(templ, mask) -> (ccoeff, ccorr)``, each (H - h + 1, W - w + 1) float64.

    ``image`` (H, W, C) or (H, W); ``templ`` (h, w, C) or (h, w), h <= H, w <= W; ``mask`` (h, w), nonzero
    where the template counts. ``transforms``: ``"opencv"`` (default) or ``"scipy"``."""

    def __init__(self, image: np.ndarray, transforms: str = "opencv"):
        if transforms not in TRANSFORMS:
            raise ValueError(f"transforms must be one of {sorted(TRANSFORMS)}, got {transforms!r}")
        img = np.asarray(image, np.float64)
        img = img[..., None] if img.ndim == 2 else img  # (H, W, C)
        self.H, self.W, self.C = img.shape
        # circular correlation of size >= the image's leaves every valid position free of wrap-around
        self.tf = TRANSFORMS[transforms](self.H, self.W)
        planes = [img[..., c] for c in range(self.C)] + [(img ** 2).sum(-1)]
        self.F_image = [self.tf.forward(p) for p in planes]  # (C + 1) spectra: each channel, then sum_c I_c^2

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
        rows, cols = self.H - h + 1, self.W - w + 1
        tf, F_i = self.tf, self.F_image
        F_m = tf.forward(m)
        spectrum = tf.product(F_i[0], tf.forward(tm[0]))
        for c in range(1, C):
            spectrum += tf.product(F_i[c], tf.forward(tm[c]))
        A = tf.correlate(None, spectrum, rows, cols)  # sum_c corr(I_c, T_c M)
        B = [tf.correlate(F_i[c], F_m, rows, cols) for c in range(C)]  # masked sums of each I_c
        S = tf.correlate(F_i[C], F_m, rows, cols)  # masked sum of sum_c I_c^2
        t_var = float((((tm - mu[:, None, None] * m) ** 2)).sum())  # sum over the mask of (T - mean)^2
        i_var = S - sum(b * b for b in B) / n
        num = A - sum(mu_c * b for mu_c, b in zip(mu, B))
        with np.errstate(invalid="ignore", divide="ignore"):
            ccoeff = num / np.sqrt(t_var * np.where(i_var > 0.5, i_var, np.nan))
            ccorr = A / np.sqrt(float((tm ** 2).sum()) * np.where(S > 0, S, np.nan))
        return ccoeff, ccorr
