"""The one way the simulated world opens an offscreen MuJoCo renderer."""
from __future__ import annotations


def offscreen_renderer(model, height: int, width: int):
    """A ``mujoco.Renderer`` of ``model`` at (height, width) pixels, with the smallest font atlas: nothing here
    draws text, and ``mujoco.Renderer``'s default atlas (150 %) costs about 0.2 s of CPU per renderer under
    Mesa's software rasteriser, more than rendering 20 frames. The rendered images are the same."""
    import mujoco

    return mujoco.Renderer(model, height, width, font_scale=mujoco.mjtFontScale.mjFONTSCALE_50)
