"""The versions of Python and of the libraries that compute, render and hash, for run manifests and the
store's provenance. Keys do not include them (a library upgrade does not invalidate the cache): record them
so that a figure can be traced to the stack that produced it. ``constraints.txt`` pins them all."""
from __future__ import annotations

import platform
from importlib import metadata

LIBRARIES = ("numpy", "scipy", "opencv-python-headless", "torch", "pyarrow", "zarr", "numcodecs", "dask",
             "distributed", "pycolmap", "mujoco", "mink", "projectaria-tools", "imageio-ffmpeg")


def library_versions() -> dict[str, str]:
    """{"python": "3.11.7", "numpy": "2.4.6", ...}; a library that is not installed reads "absent"."""
    out = {"python": platform.python_version()}
    for name in LIBRARIES:
        try:
            out[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            out[name] = "absent"
    return out
