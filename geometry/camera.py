"""Camera models with vectorised ``project`` and ``unproject``, OpenCV pixel convention (the centre of the
first pixel is (0, 0), as in Aria's calibration; COLMAP puts it at (0.5, 0.5)).

- ``pinhole(fx, fy, cx, cy, width, height)``
- ``fisheye624(params, width, height)``: Aria's FisheyeRadTanThinPrism, params
  ``[f, cu, cv, k0..k5, p0, p1, s0..s3]`` (15); evaluated by pycolmap's RAD_TAN_THIN_PRISM_FISHEYE
  with fx = fy = f (checked against projectaria-tools' own projection in the tests).

Points are in the camera frame (x right, y down, z forward), metres.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

FISHEYE624 = "fisheye624"
_COLMAP_CACHE: dict = {}
PINHOLE = "pinhole"


def scale_pixels(uv: np.ndarray, s) -> np.ndarray:
    """Pixels ``uv`` (..., 2) of an image resized by ``s`` (a factor, or (sx, sy)) in the resized image's pixels
    (pixel centres at integers, as ``Camera.scaled``)."""
    return (np.asarray(uv, float) + 0.5) * s - 0.5


@dataclass(frozen=True)
class Camera:
    model: str
    width: int
    height: int
    params: tuple[float, ...]
    max_theta: float = np.radians(89.0)  # fisheye: rays beyond this angle from the axis are not imaged

    # ------------------------------------------------------------ projection
    def _colmap(self):
        cam = _COLMAP_CACHE.get(self)
        if cam is None:
            cam = _COLMAP_CACHE[self] = self.to_pycolmap()
        return cam

    def project(self, points_cam: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(..., 3) -> pixels (..., 2) and a mask (...,) of points in front, within ``max_theta`` (fisheye)
        and inside the image."""
        p = np.asarray(points_cam, float)
        shape = p.shape[:-1]
        flat = p.reshape(-1, 3)
        x, y, z = flat[:, 0], flat[:, 1], flat[:, 2]
        if self.model == PINHOLE:
            fx, fy, cx, cy = self.params
            with np.errstate(divide="ignore", invalid="ignore"):
                uv = np.stack([fx * x / z + cx, fy * y / z + cy], -1)
            ok = z > 1e-9
        elif self.model == FISHEYE624:
            ok = np.arctan2(np.hypot(x, y), z) < self.max_theta
            uv = np.full((len(flat), 2), np.nan)
            if ok.any():
                uv[ok] = np.asarray(self._colmap().img_from_cam(flat[ok])) - 0.5
        else:
            raise ValueError(f"unknown camera model {self.model!r}")
        ok = ok & np.all(np.isfinite(uv), -1)
        with np.errstate(invalid="ignore"):
            ok &= (uv[:, 0] >= -0.5) & (uv[:, 0] < self.width - 0.5) & (uv[:, 1] >= -0.5) & (uv[:, 1] < self.height - 0.5)
        return uv.reshape(shape + (2,)), ok.reshape(shape)

    def unproject(self, uv: np.ndarray) -> np.ndarray:
        """Pixels (..., 2) -> unit rays (..., 3) in the camera frame."""
        uv = np.asarray(uv, float)
        shape = uv.shape[:-1]
        flat = uv.reshape(-1, 2)
        if self.model == PINHOLE:
            fx, fy, cx, cy = self.params
            xy = np.stack([(flat[:, 0] - cx) / fx, (flat[:, 1] - cy) / fy], -1)
        elif self.model == FISHEYE624:
            xy = np.asarray(self._colmap().cam_from_img(flat + 0.5))
        else:
            raise ValueError(f"unknown camera model {self.model!r}")
        rays = np.concatenate([xy, np.ones((len(flat), 1))], -1)
        rays /= np.linalg.norm(rays, axis=-1, keepdims=True)
        return rays.reshape(shape + (3,))

    # ------------------------------------------------------------ conversions
    def scaled(self, width: int, height: int) -> "Camera":
        """The same camera at another resolution (focal and centre scaled)."""
        sx, sy = width / self.width, height / self.height
        if self.model == PINHOLE:
            fx, fy, cx, cy = self.params
            p = (fx * sx, fy * sy, (cx + 0.5) * sx - 0.5, (cy + 0.5) * sy - 0.5)
        else:
            if abs(sx - sy) > 1e-9:
                raise ValueError("fisheye624 has one focal length: scale both axes alike")
            f, cu, cv = self.params[:3]
            p = (f * sx, (cu + 0.5) * sx - 0.5, (cv + 0.5) * sy - 0.5) + tuple(self.params[3:])
        return Camera(self.model, width, height, tuple(float(v) for v in p), self.max_theta)

    def to_pycolmap(self):
        """The same camera as a ``pycolmap.Camera`` (COLMAP's half-pixel convention applied)."""
        import pycolmap

        if self.model == PINHOLE:
            fx, fy, cx, cy = self.params
            return pycolmap.Camera(model="PINHOLE", width=self.width, height=self.height,
                                   params=[fx, fy, cx + 0.5, cy + 0.5])
        f, cu, cv = self.params[:3]
        return pycolmap.Camera(model="RAD_TAN_THIN_PRISM_FISHEYE", width=self.width, height=self.height,
                               params=[f, f, cu + 0.5, cv + 0.5, *self.params[3:]])

    def to_dict(self) -> dict:
        return {"model": self.model, "width": self.width, "height": self.height, "params": list(self.params),
                "max_theta": float(self.max_theta)}

    @classmethod
    def from_dict(cls, d: dict) -> "Camera":
        return cls(d["model"], int(d["width"]), int(d["height"]), tuple(float(v) for v in d["params"]),
                   float(d.get("max_theta", np.radians(89.0))))


def pinhole(fx: float, fy: float, cx: float, cy: float, width: int, height: int) -> Camera:
    return Camera(PINHOLE, int(width), int(height), (float(fx), float(fy), float(cx), float(cy)))


def fisheye624(params, width: int, height: int, max_theta_deg: float = 89.0) -> Camera:
    params = tuple(float(v) for v in params)
    if len(params) != 15:
        raise ValueError(f"Fisheye624 takes 15 parameters [f, cu, cv, k0..k5, p0, p1, s0..s3], got {len(params)}")
    return Camera(FISHEYE624, int(width), int(height), params, float(np.radians(max_theta_deg)))
