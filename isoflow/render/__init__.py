"""Rendering: draw lists -> images -> MP4 / PNG / live window.

Pieces (each module's docstring says more):

* :class:`RenderSettings` (``[render]``) and :class:`Camera` (``[camera]``): Params.
* :class:`DrawList`: what a sketch's ``draw()`` emits (particles, meshes, lines).
* :class:`Renderer`: the Taichi software renderer (sphere impostors, triangles,
  lines, one depth buffer); :mod:`~isoflow.render.shading` holds the shader loader
  and palettes, ``shaders/*.py`` the shaders.
* :class:`FrameSource`: one frame from a draw list through the chosen backend
  (``raster``, ``ggui`` canvas, ``ggui-scene``).
* :func:`open_output`: MP4 (:class:`VideoWriter`) or PNG sequence;
  :class:`ParticleExporter`: PLY point clouds per frame.
* :func:`render_frames`: the whole off-screen loop with Ctrl-C handling.
* :class:`LiveWindow`: ``isoflow run``.
* :func:`benchmark`: frames per second and memory growth per backend.
"""
from __future__ import annotations

import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

import numpy as np

from ..errors import RenderError
from .camera import Camera
from .drawlist import DrawList, Lines, Mesh, Particles, box_lines
from .export import ParticleExporter, read_particles, write_particles
from .settings import BACKENDS, RenderSettings
from .shading import PALETTE_NAMES, ShaderInfo, list_shaders, load_shader, shader_descriptions, shader_dirs
from .video import PngSequenceWriter, VideoWriter, open_output, output_kind

__all__ = ["Camera", "DrawList", "Lines", "Mesh", "Particles", "RenderSettings", "Renderer", "FrameSource",
           "VideoWriter", "PngSequenceWriter", "open_output", "output_kind", "ParticleExporter",
           "write_particles", "read_particles", "list_shaders", "shader_descriptions", "load_shader", "shader_dirs", "ShaderInfo",
           "PALETTE_NAMES", "BACKENDS", "render_frames", "RenderResult", "LiveWindow", "benchmark", "rss_mb",
           "box_lines", "vulkan_status"]


def __getattr__(name):  # heavy or Vulkan-touching pieces load on first use
    if name == "Renderer":
        from .raster import Renderer
        return Renderer
    if name == "LiveWindow":
        from .window import LiveWindow
        return LiveWindow
    if name == "vulkan_status":
        from .ggui import vulkan_status
        return vulkan_status
    raise AttributeError(f"module 'isoflow.render' has no attribute {name!r}")


class FrameSource:
    """Draw lists to ``uint8 (H, W, 3)`` frames (rows top-first) through ``settings.backend``.

    ``raster``: the Taichi image read back directly. ``ggui``: the same image through an
    off-screen GGUI canvas (raises :class:`RenderError` with the install command when
    Vulkan is missing). ``ggui-scene``: GGUI's own scene (leaks on software Vulkan).
    The size is fixed at creation (``settings.width`` x ``settings.height``).

    ``fallback=True``: where Vulkan is missing, the ``ggui`` backend quietly becomes
    ``raster`` (the images are the same bytes) and :attr:`note` says why; without it a
    missing Vulkan raises :class:`RenderError` naming the packages to install.
    """

    def __init__(self, settings: RenderSettings, *, sketch_dir=None, backend: str | None = None,
                 fallback: bool = False):
        from .raster import Renderer
        self.settings = settings
        self.backend = backend or settings.backend
        if self.backend not in BACKENDS:
            raise RenderError(f"render.backend = {self.backend!r} is not known; expected one of {', '.join(BACKENDS)}")
        self.width, self.height = settings.size
        from ..memory import check_frame
        check_frame(self.width, self.height, self.backend)
        self.renderer = None
        self.presenter = None
        self.note = ""
        if fallback and self.backend == "ggui":
            from .ggui import vulkan_status
            st = vulkan_status()
            if not st.ok:
                self.backend = "raster"
                self.note = f"render.backend=ggui unavailable, using raster (same image): {st.message}"
        if self.backend == "ggui-scene":
            from .ggui import ScenePresenter
            self.presenter = ScenePresenter(self.width, self.height, sketch_dir=sketch_dir)
        else:
            self.renderer = Renderer(self.width, self.height, sketch_dir=sketch_dir)
            if self.backend == "ggui":
                from .ggui import CanvasPresenter
                self.presenter = CanvasPresenter(self.width, self.height)

    def frame(self, drawlist: DrawList, camera: Camera) -> np.ndarray:
        if self.backend == "ggui-scene":
            return self.presenter.render(drawlist, camera, self.settings)
        self.renderer.render(drawlist, camera, self.settings)
        if self.presenter is not None:
            return self.presenter.present(self.renderer.image)
        return self.renderer.to_numpy()

    def close(self) -> None:
        if self.presenter is not None:
            self.presenter.close()
            self.presenter = None


@dataclass
class RenderResult:
    """What :func:`render_frames` did."""
    path: Path | None
    frames: int
    seconds: float
    interrupted: bool = False
    exported: list = field(default_factory=list)
    note: str = ""            # e.g. the ggui -> raster fallback
    signum: int = 0           # interrupted: the signal (2 Ctrl-C, 15 SIGTERM, 1 SIGHUP)

    @property
    def fps(self) -> float:
        return self.frames / self.seconds if self.seconds > 0 else 0.0


def render_frames(output, draw: Callable[[int], DrawList], camera: Camera, settings: RenderSettings, *,
                  frames: int | None = None, sketch_dir=None, export_dir=None, stage=None,
                  progress: bool = True, source: FrameSource | None = None,
                  fallback: bool = False, surface_dir=None,
                  subframe: Callable[[int, int, int], DrawList] | None = None,
                  on_frame: Callable[[int, np.ndarray], None] | None = None) -> RenderResult:
    """Render ``frames`` (default ``settings.frame_count()``) frames to ``output``.

    ``draw(i)`` advances the simulation to frame ``i`` and returns its :class:`DrawList`
    (the camera may be moved inside it). ``export_dir``: also write each frame's particles
    as PLY (all swarms of ``stage`` if given, else the swarms drawn). Ctrl-C stops
    cleanly: the video written so far is finished and kept (``interrupted=True``).
    Any other error removes the partial output and propagates. ``fallback``: see
    :class:`FrameSource`. ``surface_dir``: also write each frame's surface meshes
    (``<swarm>_<frame>.ply``, :mod:`~isoflow.render.surface`) of the swarms drawn in the
    ``liquid`` or ``surface`` style (all drawn swarms when none is); removed again if the
    render fails. ``subframe(i, j, n)``: motion blur (``render.motion_blur = n`` > 1): advances
    the simulation 1/n of a frame towards frame ``i`` and returns sub-frame ``j``'s draw list
    (j = 1 .. n - 1; ``draw(i)`` then steps the rest); frame ``i`` > 0 is the average of the n
    images (see :func:`average_frames`), frame 0 is drawn once. Trails then fade by
    ``render.trails ** (1 / n)`` a sub-frame, the same per frame. ``on_frame(i, image)`` sees
    each frame's image as written (a sweep keeps its contact frame).
    """
    n = int(frames if frames is not None else settings.frame_count())
    kind = output_kind(output)
    if kind == "video" and not str(output).lower().endswith(".gif"):   # GIF: any size
        settings.check_video_size()
    own = source is None
    src = source or FrameSource(settings, sketch_dir=sketch_dir, fallback=fallback)
    writer = open_output(output, src.width, src.height, settings.fps, crf=settings.crf, preset=settings.preset)
    exporter = surfaces = None
    try:
        exporter = ParticleExporter(export_dir, staged=True) if export_dir else None
        if surface_dir:
            from .surface import SurfaceExporter
            surfaces = SurfaceExporter(surface_dir, settings)
    except BaseException:
        writer.abort()
        if exporter is not None:
            exporter.abort()
        raise
    bar = None
    if progress:
        try:
            from tqdm import tqdm
            bar = tqdm(total=n, unit="frame", desc=Path(str(output)).name, leave=True)
        except ImportError:
            bar = None
    t0 = time.perf_counter()
    interrupted = False
    blur = int(settings.motion_blur) if subframe is not None else 1
    trails = settings.trails
    try:
        for i in range(n):
            if blur > 1 and i > 0:
                settings.trails = min(float(trails) ** (1.0 / blur), 0.999) if trails > 0 else trails
            dl, img = frame_image(i, draw, src, camera, blur, subframe)
            writer.write(img)
            if on_frame is not None:
                on_frame(i, img)
            if exporter is not None:
                exporter.export(stage if stage is not None else
                                list({id(it.swarm): it.swarm for it in dl.items
                                      if isinstance(it, Particles)}.values()), i)
            if surfaces is not None:
                drawn = [it for it in dl.items if isinstance(it, Particles)]
                fluid = [it for it in drawn if (it.style or settings.style) in ("liquid", "surface")]
                surfaces.export(list({id(it.swarm): it.swarm for it in (fluid or drawn)}.values()), i)
            if bar is not None:
                bar.update(1)
    except KeyboardInterrupt as e:
        interrupted = True
        signum = getattr(e, "signum", 2)
    except BaseException:
        writer.abort()
        if exporter is not None:
            exporter.abort()
        if surfaces is not None:
            surfaces.remove()
        raise
    finally:
        settings.trails = trails
        if bar is not None:
            bar.close()
        if own:
            src.close()
    path = None
    try:
        if writer.frames:
            path = Path(writer.close())
        else:
            writer.abort()
        exported = exporter.commit() if exporter is not None and path is not None else []
    except BaseException:
        writer.abort()
        if exporter is not None:
            exporter.abort()
        if surfaces is not None:
            surfaces.remove()
        raise
    if exporter is not None and path is None:
        exporter.abort()
    if surfaces is not None and path is None:
        surfaces.remove()
    res = RenderResult(path, writer.frames, time.perf_counter() - t0, interrupted,
                       list(exported) + (surfaces.files if surfaces else []), src.note)
    if interrupted:
        res.signum = signum
    return res


def frame_image(i: int, draw: Callable[[int], DrawList], src, camera: Camera, blur: int = 1,
                subframe: Callable[[int, int, int], DrawList] | None = None):
    """Frame ``i``: (its draw list, its image from the frame source ``src``). With motion blur
    (``blur`` > 1 sub-frames, ``i`` > 0) the image is the average of the sub-frames
    ``subframe(i, j, blur)``, j = 1 .. blur - 1, and of ``draw(i)`` (:func:`average_frames`)."""
    subs = [src.frame(subframe(i, j, blur), camera).copy() for j in range(1, blur)] \
        if blur > 1 and i > 0 and subframe is not None else []
    dl = draw(i)
    img = src.frame(dl, camera)
    return dl, (average_frames(subs + [img]) if subs else img)


def average_frames(images) -> np.ndarray:
    """The motion-blurred frame: the mean of ``uint8 (H, W, 3)`` images, rounded half up. The
    renderer's colours are linear light (no gamma encoding), so this is the average in linear light."""
    acc = np.zeros(images[0].shape, np.uint32)
    for im in images:
        acc += im
    n = len(images)
    return ((acc + n // 2) // n).astype(np.uint8)


# -- benchmark ----------------------------------------------------------------------
def rss_mb() -> float:
    """This process's resident memory (VmRSS) in MB, from /proc/self/status (0 where unavailable)."""
    try:
        with open("/proc/self/status") as f:
            for line in f:
                if line.startswith("VmRSS:"):
                    return int(line.split()[1]) / 1024.0
    except OSError:
        pass
    return 0.0


def benchmark(width: int = 1280, height: int = 720, counts=(10_000, 100_000),
              backends=("raster", "ggui", "ggui-scene"), frames: int = 30, warmup: int = 3,
              shader: str = "velocity", log: Callable[[str], None] | None = print,
              style: str = "spheres", order: str = "random") -> list[dict]:
    """Frames per second (render + read back to uint8) and RSS growth per backend and count.

    The scene: ``count`` agents at random in a unit-radius cube, radius half their mean
    spacing, colored by the ``shader``, camera 3.5 units away. No simulation runs, so the
    numbers are the renderer's alone. Backends that cannot run (no Vulkan) are reported
    with ``error``. ``style``: ``render.style`` of the draw (spheres, liquid). ``order``: the
    agents' order in memory, ``random`` or ``cell`` (sorted by cells of twice their spacing,
    z then y then x, as a :class:`~isoflow.space.GridSpace` leaves a simulated swarm). Returns
    one dict per (backend, count): ``backend, style, order, count, fps, ms, rss_growth_mb,
    mb_per_frame, frames``.
    """
    if order not in ("random", "cell"):
        raise ValueError(f"order = {order!r}: expected 'random' or 'cell'")
    from ..stage import Stage
    results = []
    rng = np.random.default_rng(1)
    stage = Stage()
    cam = Camera(position=(0.0, 1.2, 3.5), target=(0.0, 0.0, 0.0))
    swarms = {}
    for c in counts:
        s = stage.swarm(f"bench{c}", int(c), space=None)
        pts = rng.uniform(-1.0, 1.0, (int(c), 3)).astype(np.float32)
        vel = rng.normal(0.0, 1.0, (int(c), 3)).astype(np.float32)
        sp = 2.0 / int(c) ** (1.0 / 3.0)
        if order == "cell":
            cell = np.floor((pts + 1.0) / (2.0 * sp)).astype(np.int64)
            by_cell = np.lexsort((cell[:, 0], cell[:, 1], cell[:, 2]))
            pts, vel = pts[by_cell], vel[by_cell]
        s.add_points(pts, vel, size=0.5 * sp, spacing=sp)
        swarms[c] = s
    for be in backends:
        settings = RenderSettings(width=width, height=height, backend=be, shader=shader, style=style)
        try:
            src = FrameSource(settings)
        except RenderError as e:
            for c in counts:
                results.append({"backend": be, "style": style, "order": order, "count": int(c), "error": str(e)})
                if log:
                    log(f"{be:10s} {int(c):>7d} particles: skipped ({e})")
            continue
        try:
            for c in counts:
                dl = DrawList()
                dl.particles(swarms[c])
                for _ in range(warmup):
                    src.frame(dl, cam)
                r0 = rss_mb()
                t0 = time.perf_counter()
                for _ in range(frames):
                    src.frame(dl, cam)
                dt = time.perf_counter() - t0
                grow = rss_mb() - r0
                res = {"backend": be, "style": style, "order": order, "count": int(c), "frames": frames,
                       "fps": frames / dt,
                       "ms": 1000.0 * dt / frames, "rss_growth_mb": grow, "mb_per_frame": grow / frames,
                       "width": width, "height": height}
                results.append(res)
                if log:
                    log(f"{be:10s} {int(c):>7d} particles {width}x{height}: {res['fps']:6.1f} fps "
                        f"({res['ms']:.1f} ms/frame), RSS +{grow:.1f} MB over {frames} frames")
        finally:
            src.close()
    return results
