"""Render settings (preset table ``[render]``): image size, timing, shader, backend, lighting, video.

One :class:`~isoflow.params.Param` per value gives its default, valid range,
parsing of ``--set render.<name>=...`` and the one-line doc shown by
``isoflow params``. Nothing here compiles anything: the values reach the
renderer's kernels through a small uniform array every frame.

Backends (``render.backend``):

``ggui``
    our Taichi raster image (:mod:`isoflow.render.raster`) shown on an
    off-screen GGUI canvas and read back (needs Vulkan; software Vulkan works).
``raster``
    the same raster image read back directly (no Vulkan needed; fastest).
``ggui-scene``
    GGUI's own 3D scene (``scene.particles`` / ``scene.mesh``), for comparison.
    On software Vulkan (Mesa lavapipe) it leaks ~0.2-0.3 MB of process memory per
    frame and is ~10x slower than the raster image, so long renders use the others.
"""
from __future__ import annotations

from ..errors import RenderError
from ..params import Param, Parametrized

BACKENDS = ("ggui", "raster", "ggui-scene")
X264_PRESETS = ("ultrafast", "superfast", "veryfast", "faster", "fast", "medium", "slow", "slower",
                "veryslow")


class RenderSettings(Parametrized):
    """How frames are drawn and encoded (preset table ``[render]``)."""

    param_prefix = "render"

    width = Param(1280, min=16, max=16384, doc="image width in pixels (even for MP4)")
    height = Param(720, min=16, max=16384, doc="image height in pixels (even for MP4)")
    fps = Param(30, min=1, max=240, doc="frames per second of the video (one simulation frame each)")
    seconds = Param(10.0, min=0.0, max=86400.0, doc="video length in seconds (used when frames = 0)")
    frames = Param(0, min=0, max=10_000_000, doc="number of frames to render; 0 = fps * seconds")
    shader = Param("velocity", doc="particle shader: a file shaders/<name>.py (list them: isoflow shaders)")
    background = Param((0.04, 0.045, 0.06), min=0.0, max=1.0, doc="background color (linear RGB in [0, 1])")
    point_scale = Param(1.0, min=0.0, max=1000.0, doc="multiplies every particle's radius when drawn")
    point_size = Param(0.02, min=1e-6, max=1e6,
                       doc="radius (world units) of particles whose size parameter is 0")
    backend = Param("ggui", choices=BACKENDS,
                    doc="ggui: raster image via off-screen GGUI canvas; raster: no Vulkan; "
                        "ggui-scene: GGUI scene.particles (leaks on software Vulkan)")
    light_dir = Param((0.35, 1.0, 0.55), min=-1.0, max=1.0,
                      doc="direction towards the light, world space (normalised when used)")
    ambient = Param(0.3, min=0.0, max=1.0, doc="light reaching surfaces facing away from the light")
    specular = Param(0.25, min=0.0, max=1.0, doc="strength of the Blinn-Phong highlight")
    shininess = Param(40.0, min=1.0, max=1000.0, doc="Blinn-Phong exponent: larger = smaller highlight")
    crf = Param(18, min=0, max=51, doc="H.264 constant rate factor: 0 lossless, 18 visually lossless, 51 worst")
    preset = Param("medium", choices=X264_PRESETS, doc="x264 speed preset: slower = smaller file, same quality")

    # -- derived ----------------------------------------------------------------
    def frame_count(self) -> int:
        """Frames to render: ``frames`` if set, else ``round(fps * seconds)`` (at least 1)."""
        if self.frames:
            return int(self.frames)
        return max(1, int(round(self.fps * self.seconds)))

    @property
    def size(self) -> tuple[int, int]:
        """(width, height) in pixels."""
        return int(self.width), int(self.height)

    @property
    def frame_dt(self) -> float:
        """Seconds of video per frame (1 / fps)."""
        return 1.0 / float(self.fps)

    def check_video_size(self) -> None:
        """H.264 in yuv420p needs even sizes: raise :class:`RenderError` naming the keys otherwise."""
        check_even(self.width, self.height)


def check_even(width: int, height: int) -> None:
    bad = [f"render.{k}={v}" for k, v in (("width", width), ("height", height)) if int(v) % 2]
    if bad:
        w2, h2 = int(width) + int(width) % 2, int(height) + int(height) % 2
        raise RenderError(f"{' and '.join(bad)}: MP4 and WebM video (yuv420p) need an even width and height; "
                          f"use {w2}x{h2}, or write PNG frames instead")
