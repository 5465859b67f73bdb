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
#: how a swarm is drawn (``render.style``, or ``style=`` of a draw): lit spheres, a screen-space liquid surface,
#: or a reconstructed surface mesh (pysplashsurf)
STYLES = ("spheres", "liquid", "surface")
#: how sphere-style particles combine with what is behind them (``render.blend``, or ``blend=`` of a draw)
BLENDS = ("opaque", "alpha", "additive")
#: ``liquid_resolution = 0``: images at least this wide draw the liquid at 2, 3, 4 image pixels a liquid pixel
LIQUID_AUTO_WIDTHS = (960, 1280, 1920)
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
    style = Param("spheres", choices=STYLES,
                  doc="how swarms are drawn (a draw's style= wins): spheres, liquid (screen-space surface with "
                      "refraction and reflection), surface (pysplashsurf mesh)")
    blend = Param("opaque", choices=BLENDS,
                  doc="sphere-style blending (a draw's blend= wins): opaque lit spheres, alpha (soft sprites, "
                      "order-independent), additive (soft glowing sprites)")
    softness = Param(1.0, min=0.0, max=1.0, doc="alpha/additive sprites: 0 hard discs, 1 soft edges (1 - q^2)^2")
    bloom = Param(0.0, min=0.0, max=20.0, doc="glow of additive sprites: strength of their blurred copy added")
    bloom_radius = Param(8, min=1, max=64, doc="bloom blur radius in pixels (Gaussian, sigma = radius / 2)")
    trails = Param(0.0, min=0.0, max=0.999,
                   doc="trail decay per frame: what was drawn fades to the background by this factor each "
                       "frame (0 = no trails)")
    motion_blur = Param(1, min=1, max=64,
                        doc="sub-frames averaged into each rendered frame (isoflow render and sweep): the simulation steps "
                            "1/N of a frame between them, the shutter open over the whole frame (1 = off)")
    ao = Param(0.0, min=0.0, max=1.0,
               doc="ambient occlusion strength: surfaces next to others (a floor under spheres) darken (0 = off)")
    ao_radius = Param(0.15, min=1e-6, max=1e6, doc="ambient occlusion reach in world units")
    liquid_color = Param((0.3, 0.62, 0.85), min=0.0, max=1.0,
                         doc="liquid: color light keeps after crossing liquid_depth of liquid (Beer-Lambert)")
    liquid_depth = Param(6.0, min=1e-3, max=1e6,
                         doc="liquid: thickness, in agent radii, that tints light to liquid_color (Beer-Lambert)")
    liquid_scatter = Param(0.6, min=0.0, max=1.0,
                           doc="liquid: light scattered back by thick liquid, as a fraction of liquid_color")
    liquid_refraction = Param(0.6, min=0.0, max=10.0,
                              doc="liquid: how far the background seen through it shifts (x thickness)")
    liquid_fresnel = Param(0.02, min=0.0, max=1.0, doc="liquid: reflectance facing the camera (water 0.02)")
    liquid_radius = Param(1.5, min=0.1, max=10.0,
                          doc="liquid: splat radius as a multiple of the agent's radius (closes gaps)")
    liquid_smoothing = Param(2.5, min=0.0, max=20.0,
                             doc="liquid: depth filter radius as a multiple of the agent's radius (0 = off)")
    liquid_range = Param(5.0, min=0.01, max=50.0,
                         doc="liquid: narrow-range filter: liquid this many radii in front of the surface "
                             "(beyond where the surface slopes to) is another layer, not blurred into it")
    liquid_resolution = Param(0, min=0, max=4,
                              doc="liquid: image pixels per liquid pixel (1 = full resolution; 2 = half, about "
                                  "2x faster; upsampled bilinearly, the silhouette antialiased; 0 = auto: 1 below "
                                  "960 pixels wide, 2 below 1280, 3 below 1920, else 4)")
    liquid_iterations = Param(1, min=0, max=8, doc="liquid: passes (y then x) of the depth filter")
    liquid_edge = Param(2, min=0, max=6,
                        doc="liquid: silhouette smoothing, the radius in liquid pixels of two box passes a side "
                            "(0 = the splats' own scalloped edge)")
    liquid_max_filter = Param(24, min=1, max=128, doc="liquid: largest filter radius in liquid pixels")
    spray_speed = Param(2.5, min=0.0, max=1e6,
                        doc="liquid: agents faster than this (units/s) whose density is low are spray")
    spray_density = Param(0.2, min=0.0, max=10.0,
                          doc="liquid: agents below this fraction of the rest density (and fast) are spray, "
                              "drawn as soft white sprites (0 = no spray)")
    sky_zenith = Param((0.32, 0.5, 0.78), min=0.0, max=1.0, doc="liquid: reflected sky color overhead")
    sky_horizon = Param((0.85, 0.9, 0.95), min=0.0, max=1.0, doc="liquid: reflected sky color at the horizon")
    sky_ground = Param((0.22, 0.2, 0.18), min=0.0, max=1.0, doc="liquid: reflected color below the horizon")
    sky_image = Param("", doc="liquid: an equirectangular PNG/JPG/HDR reflected instead of the gradient sky "
                              "('' = gradient)")
    surface_smoothing_length = Param(2.0, min=0.5, max=10.0,
                                     doc="surface: SPH smoothing length of the reconstruction, x agent radius")
    surface_cube_size = Param(0.6, min=0.1, max=4.0,
                              doc="surface: marching-cubes cell size, x agent radius (smaller = finer, slower)")
    surface_iso = Param(0.6, min=0.01, max=2.0,
                        doc="surface: iso value of the color field where the surface is drawn")
    surface_smoothing_iters = Param(10, min=0, max=200, doc="surface: weighted Laplacian smoothing passes of the mesh")
    surface_color = Param((0.3, 0.55, 0.8), min=0.0, max=1.0, doc="surface: color of the reconstructed mesh")
    crf = Param(18, min=0, max=51, doc="H.264 constant rate factor: 0 lossless, 18 visually lossless, 51 worst")
    preset = Param("medium", choices=X264_PRESETS, doc="x264 speed preset: slower = smaller file, same quality")

    def __init__(self, **values):
        from .shading import ShaderLibrary
        super().__init__(**values)
        #: where ``shader`` names become shaders (the sketch sets its folder: ``Sketch.directory``)
        self.shaders = ShaderLibrary()

    def shader_for(self, shader=None, library=None):
        """The :class:`~isoflow.render.shading.Shader` a draw uses: its own (a Shader, or a name
        resolved by ``library``, default :attr:`shaders`), else ``render.shader``. The one place a
        draw's shader falls back to the setting."""
        from .shading import Shader
        if isinstance(shader, Shader):
            return shader
        return (library or self.shaders).get(shader or self.shader)

    # -- derived ----------------------------------------------------------------
    def liquid_scale(self, width: int) -> int:
        """The liquid's pixels per image pixel for an image ``width`` wide (``liquid_resolution``, 0 = auto)."""
        r = int(self.liquid_resolution)
        if r > 0:
            return r
        # the liquid about 430-640 pixels wide: its surface is smoothed over several agent radii,
        # so finer pixels add little but the silhouette's steps, which the upsample antialiases
        return 1 + sum(int(width) >= w for w in LIQUID_AUTO_WIDTHS)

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
