"""GGUI (Taichi's Vulkan UI): availability check, off-screen canvas presenter, and the ggui-scene backend.

GGUI needs a Vulkan loader and driver. On a machine without a GPU, Mesa's
software Vulkan (lavapipe) works: ``apt-get install -y mesa-vulkan-drivers
libvulkan1``. A broken Vulkan set-up can abort the whole process inside the
driver, so :func:`vulkan_status` first checks for the loader library and a
driver manifest, then opens a tiny off-screen window in a *subprocess*; the
answer is cached for the process.

Off-screen rules learnt on this machine: never call ``window.show()`` on a
window made with ``show_window=False`` (segfault), and read every frame back
with ``get_image_buffer_as_numpy()`` (otherwise memory grows).

:class:`CanvasPresenter` (backend ``ggui``) puts the raster image on the canvas
with ``canvas.set_image`` and reads it back; memory stays flat (~0.01 MB a frame
measured) and the bytes equal the raster image's. :class:`ScenePresenter`
(backend ``ggui-scene``) uses GGUI's own ``scene.particles`` / ``scene.mesh``:
its spheres look like GGUI's, but on software Vulkan each frame grows the process
by ~0.28 MB (particles) / ~0.17 MB (mesh) and 100k particles take ~0.4 s a frame;
transparent meshes are drawn solid there.
"""
from __future__ import annotations

import ctypes
import ctypes.util
import glob
import os
import subprocess
import sys
import tempfile
import textwrap
from dataclasses import dataclass

import numpy as np

from ..errors import RenderError

INSTALL = "apt-get install -y mesa-vulkan-drivers libvulkan1"
_ICD_DIRS = ("/usr/share/vulkan/icd.d", "/etc/vulkan/icd.d", "/usr/local/share/vulkan/icd.d")

_PROBE = textwrap.dedent("""
    import sys
    import taichi as ti
    ti.init(arch=ti.cpu, log_level=ti.ERROR, offline_cache=False)
    img = ti.Vector.field(3, ti.f32, (8, 8))
    img.fill(0.5)
    w = ti.ui.Window("isoflow-probe", (8, 8), show_window=False)
    w.get_canvas().set_image(img)
    b = w.get_image_buffer_as_numpy()
    assert b.shape[:2] == (8, 8), b.shape
    print("VULKAN-OK")
""")


@dataclass(frozen=True)
class VulkanStatus:
    ok: bool
    message: str

    def __bool__(self) -> bool:
        return self.ok


_status: VulkanStatus | None = None


def _loader_present() -> bool:
    for name in ("libvulkan.so.1", "libvulkan.so"):
        try:
            ctypes.CDLL(name)
            return True
        except OSError:
            pass
    return ctypes.util.find_library("vulkan") is not None


def _driver_present() -> bool:
    for var in ("VK_ICD_FILENAMES", "VK_DRIVER_FILES"):
        if os.environ.get(var):
            return True
    return any(glob.glob(os.path.join(d, "*.json")) for d in _ICD_DIRS)


def vulkan_status(refresh: bool = False, timeout: float = 120.0) -> VulkanStatus:
    """Can GGUI render here? Never crashes the process; cached after the first call."""
    global _status
    if _status is not None and not refresh:
        return _status
    if os.environ.get("ISOFLOW_NO_VULKAN"):
        _status = VulkanStatus(False, "Vulkan is disabled by the environment variable ISOFLOW_NO_VULKAN; "
                                      "use render.backend=raster")
        return _status
    if sys.platform.startswith("linux"):
        if not _loader_present():
            _status = VulkanStatus(False, f"GGUI needs Vulkan but the Vulkan loader (libvulkan.so.1) is not "
                                          f"installed; install it with: {INSTALL} (or use render.backend=raster)")
            return _status
        if not _driver_present():
            _status = VulkanStatus(False, f"GGUI needs Vulkan but no Vulkan driver is installed (no manifest in "
                                          f"{', '.join(_ICD_DIRS)}); install Mesa's software driver with: "
                                          f"{INSTALL} (or use render.backend=raster)")
            return _status
    env = dict(os.environ)
    env.setdefault("TI_LOG_LEVEL", "error")
    try:
        with tempfile.TemporaryDirectory(prefix="isoflow-vkprobe-") as cwd:  # its imgui.ini lands there
            r = subprocess.run([sys.executable, "-c", _PROBE], capture_output=True, text=True, timeout=timeout,
                               env=env, cwd=cwd)
        ok = r.returncode == 0 and "VULKAN-OK" in r.stdout
        why = (r.stderr.strip().splitlines() or [f"exit status {r.returncode}"])[-1]
    except subprocess.TimeoutExpired:
        ok, why = False, f"the test window did not answer within {timeout:.0f} s"
    except OSError as e:
        ok, why = False, str(e)
    if ok:
        _status = VulkanStatus(True, "Vulkan works (GGUI off-screen test window rendered)")
    else:
        _status = VulkanStatus(False, f"GGUI cannot open a Vulkan window here ({why}); install or repair "
                                      f"Vulkan with: {INSTALL} (or use render.backend=raster)")
    return _status


def vulkan_problem() -> str | None:
    """None when GGUI works here, else the one-line message (with the install command)."""
    st = vulkan_status()
    return None if st.ok else st.message


class _ImguiIniGuard:
    """GGUI's ImGui writes ``imgui.ini`` into the working directory when a window goes away;
    remove it again if it was not there before (off-screen renders have no layout to keep)."""

    def __init__(self):
        self.path = os.path.join(os.getcwd(), "imgui.ini")
        self.existed = os.path.exists(self.path)

    def cleanup(self) -> None:
        if not self.existed:
            try:
                os.remove(self.path)
            except OSError:
                pass

    def close(self, window) -> None:
        """Destroy ``window`` (ignoring a window already gone), then :meth:`cleanup`."""
        try:
            window.destroy()
        except Exception:
            pass
        self.cleanup()


def require_vulkan() -> None:
    """Raise :class:`RenderError` with the install command if GGUI cannot work."""
    st = vulkan_status()
    if not st.ok:
        raise RenderError(st.message)


def buffer_to_u8(buf: np.ndarray, out: np.ndarray | None = None) -> np.ndarray:
    """GGUI's float RGBA (W, H, 4) y-up image buffer -> uint8 (H, W, 3) rows top-first.

    The buffer holds bytes / 255 (GGUI renders to RGBA8), so rounding recovers them: one Taichi
    pass in 16x16 tiles (numpy's rotate, scale, round and cast took ~13 ms at 1280x720, single
    threaded). ``out``: a uint8 (H, W, 3) array to write into (else a new one).
    """
    W, H = buf.shape[0], buf.shape[1]
    if out is None or out.shape != (H, W, 3):
        out = np.empty((H, W, 3), np.uint8)
    from .framing import unpack_buffer
    unpack_buffer(np.ascontiguousarray(buf, np.float32), out)
    return out


class CanvasPresenter:
    """An off-screen GGUI window showing an image field (backend ``ggui``)."""

    def __init__(self, width: int, height: int, title: str = "isoflow"):
        require_vulkan()
        import taichi as ti
        self.width, self.height = int(width), int(height)
        self._ini = _ImguiIniGuard()
        self.window = ti.ui.Window(title, (self.width, self.height), show_window=False, vsync=False)
        self.canvas = self.window.get_canvas()

    def present(self, image) -> np.ndarray:
        """Show ``image`` (a (W, H) vec3 field, :attr:`Renderer.image`) and read it back: uint8 (H, W, 3)
        rows top-first."""
        self.canvas.set_image(image)
        return buffer_to_u8(self.window.get_image_buffer_as_numpy())

    def close(self) -> None:
        self._ini.close(self.window)


class ScenePresenter:
    """GGUI's own 3D scene (backend ``ggui-scene``): for comparison; leaks on software Vulkan."""

    def __init__(self, width: int, height: int, *, sketch_dir=None, title: str = "isoflow"):
        require_vulkan()
        import taichi as ti
        self.ti = ti
        self.width, self.height = int(width), int(height)
        self.sketch_dir = sketch_dir
        self._ini = _ImguiIniGuard()
        self.window = ti.ui.Window(title, (self.width, self.height), show_window=False, vsync=False)
        self.canvas = self.window.get_canvas()
        self.scene = self.window.get_scene()
        self.camera = ti.ui.Camera()
        self._fields: dict = {}
        self._host: dict = {}
        self._renderer = None

    def _particle_fields(self, key, capacity: int):
        ti = self.ti
        f = self._fields.get(key)
        if f is None or f[0].shape[0] < capacity:
            f = (ti.Vector.field(3, ti.f32, capacity), ti.Vector.field(3, ti.f32, capacity),
                 ti.field(ti.f32, capacity))
            self._fields[key] = f
        return f

    def _geometry(self, key, verts: np.ndarray, idx: np.ndarray | None):
        ti = self.ti
        old = self._host.get(key)
        if old is not None and old[0].shape == verts.shape and np.array_equal(old[0], verts) and \
                (idx is None or (old[1].shape == idx.shape and np.array_equal(old[1], idx))):
            return self._fields[key]
        vf = ti.Vector.field(3, ti.f32, max(1, len(verts)))
        vf.from_numpy(np.ascontiguousarray(verts, np.float32))
        fi = None
        if idx is not None:
            fi = ti.field(ti.i32, max(1, idx.size))
            fi.from_numpy(np.ascontiguousarray(idx.reshape(-1), np.int32))
        self._fields[key] = (vf, fi)
        self._host[key] = (verts.copy(), None if idx is None else idx.copy())
        return vf, fi

    def render(self, drawlist, camera, settings) -> np.ndarray:
        """Draw with GGUI's scene; returns uint8 (H, W, 3) rows top-first."""
        from .drawlist import Lines, Mesh, Particles
        from .raster import colorize_kernel, Renderer
        ti = self.ti
        if self._renderer is None:  # only for its frame and draw uniforms (and shaders named in the draw list)
            self._renderer = Renderer(8, 8, sketch_dir=self.sketch_dir)
        rr = self._renderer
        rr.frame_uniforms(camera, settings, drawlist.background)
        eye, _, _, _ = camera.basis()
        cam = self.camera
        cam.position(*camera.position)
        cam.lookat(*camera.target)
        cam.up(*camera.up)
        cam.fov(float(camera.fov))
        cam.z_near(float(camera.near))
        cam.z_far(float(camera.far))
        if camera.projection == "orthographic":
            cam.projection_mode(ti.ui.ProjectionMode.Orthogonal)
            h = 0.5 * float(camera.ortho_size)
            a = self.width / self.height
            cam.left(-h * a), cam.right(h * a), cam.bottom(-h), cam.top(h)
        else:
            cam.projection_mode(ti.ui.ProjectionMode.Perspective)
        sc = self.scene
        sc.set_camera(cam)
        amb = float(settings.ambient)
        sc.ambient_light((amb, amb, amb))
        ld = np.asarray(settings.light_dir, np.float64)
        ld = ld / (np.linalg.norm(ld) or 1.0)
        sc.point_light(pos=tuple(float(x) for x in eye + ld * 1000.0 * max(1.0, camera.distance)),
                       color=(1.0 - amb,) * 3)
        bg = settings.background if drawlist.background is None else drawlist.background
        self.canvas.set_background_color(tuple(float(c) for c in bg))
        for k, item in enumerate(drawlist.items):
            if isinstance(item, Particles):
                sw = item.swarm
                if sw.n == 0:
                    continue
                sh, slot = rr.particle_uniforms(k, item, settings, drawlist.time)
                pos, col, rad = self._particle_fields(("p", k), sw.capacity)
                colorize_kernel(sh)(sw.f3, sw.f1, sw.i1, sw.n, rr.frame_uniform_array, slot.uni.sync(), pos, col, rad)
                sc.particles(pos, radius=float(settings.point_size), per_vertex_color=col,
                             per_vertex_radius=rad, index_count=sw.n)
            elif isinstance(item, Mesh):
                v = item.vertices if isinstance(item.vertices, np.ndarray) else item.vertices.to_numpy()
                f = item.faces if isinstance(item.faces, np.ndarray) else item.faces.to_numpy()
                vf, fi = self._geometry(("m", k), np.asarray(v, np.float32), np.asarray(f, np.int32))
                sc.mesh(vf, fi, color=tuple(item.color), two_sided=True,
                        show_wireframe=item.mode == "wireframe")
            elif isinstance(item, Lines):
                seg = item.segments().reshape(-1, 3)
                if len(seg):
                    vf, _ = self._geometry(("l", k), seg, None)
                    sc.lines(vf, width=float(item.width), color=tuple(item.color))
        self.canvas.scene(sc)
        return buffer_to_u8(self.window.get_image_buffer_as_numpy())

    def close(self) -> None:
        self._ini.close(self.window)
