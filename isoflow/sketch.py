"""Sketches: ``setup()`` once, ``draw(frame)`` every frame, in the manner of Processing and vsketch.

A sketch is a Python file under ``sketches/`` with a :class:`Sketch` subclass::

    from isoflow import Sketch, Param, behaviors as b

    class TwoDrops(Sketch):
        \"\"\"Two cubic drops collide (ISO report figure 3).\"\"\"
        stiffness = Param(0.1013, min=1e-5, max=10.0, doc="pressure stiffness k of eq. 9")

        def setup(self):
            self.fluid = self.swarm("fluid", capacity=1000)
            self.fluid.add_block(origin=(0.3, 0.0, 3.5), size=2, spacing=1/3)
            self.fluid.behave(b.Fluid(smoothing=1/3 - 0.01, stiffness=self.stiffness))

        def draw(self, frame):
            self.particles(self.fluid, shader="velocity")

Parameters declared with :class:`~isoflow.params.Param` are addressable from presets
and ``--set`` by their name (``stiffness``); behaviors' parameters as
``swarm.behavior.param`` (``fluid.fluid.viscosity``); settings as ``render.*``,
``camera.*``, ``sim.*`` and the current shader's uniforms as ``shader.*``.
A sketch parameter passed unchanged to a behavior (``b.Fluid(stiffness=self.stiffness)``, or
``isoflow.link(self.stiffness)`` to say so) stays linked to it: when the sketch parameter changes
(a slider in the live window), the behavior follows; ``float(self.stiffness)`` or any value computed
from it is a copy (the rule: :class:`isoflow.params.Bound`). A behavior's parameter is also
addressable as ``swarm.param`` when only one behavior of the swarm has it (``fluid.viscosity``).

Each frame: ``draw(frame)`` runs (it may move things, change parameters and says
what to draw; if not overridden every swarm is drawn with ``render.shader``),
the frame is rendered, then the stage advances ``1 / render.fps`` seconds of
video time (times ``sim.speed``). Frame 0 shows the state ``setup()`` made.

Interaction (``isoflow run``): ``self.mouse`` (screen and world position, buttons),
``self.keys`` and the callbacks ``mouse_pressed``, ``mouse_released``, ``mouse_dragged``,
``mouse_moved``, ``key_pressed(key)``, ``key_released(key)``; see :mod:`isoflow.interact`.

Module-function sketches are accepted too: ``def setup(s)`` and
``def draw(s, frame)`` taking the sketch object, with ``params = {name: Param}``.
"""
from __future__ import annotations

from typing import Any

import numpy as np

from .errors import ParamError
from .params import Param, Parametrized, bind_value, did_you_mean
from .stage import Stage


class Sketch(Parametrized):
    """Base class of sketches. Subclass it, declare Params, override setup() and draw()."""

    #: settings a sketch chooses for itself, as key paths (below presets and --set)
    defaults: dict[str, Any] = {}

    def __init__(self, *, seed: int = 0, **values: Any):
        self._links: dict[str, list] = {}
        super().__init__(**values)
        self.seed = int(seed)
        self.rng = np.random.default_rng(self.seed)
        self.stage = Stage()
        self.stage.sketch = self
        from .render.camera import Camera
        from .render.drawlist import DrawList
        from .render.settings import RenderSettings
        self.render = RenderSettings()
        self.camera = Camera()
        self.drawlist = DrawList()
        self.frame = 0
        self._shader_values: dict = {}
        self.directory = None   # the sketch file's folder (its own shaders/ are found there)
        from .io import SketchOsc
        self.osc = SketchOsc()  # self.osc.send(address, *values): into this frame's OSC bundle (isoflow.io)
        from .interact import Keys, Mouse
        self.mouse = Mouse()    # the live window's mouse and keys (isoflow.interact)
        self.keys = Keys()

    @property
    def directory(self):
        """The sketch file's folder (its own ``shaders/`` are found there), or None."""
        return self.render.shaders.sketch_dir

    @directory.setter
    def directory(self, folder) -> None:
        self.render.shaders.sketch_dir = folder

    # -- parameters --------------------------------------------------------
    def _get_param(self, name: str) -> Any:
        return bind_value(self._values[name], self, name)

    def set_param(self, name: str, value: Any) -> None:
        super().set_param(name, value)
        for beh, pname in self._links.get(name, []):
            beh.set_param(pname, self._values[name])

    def linked(self, name: str) -> list:
        """The (behavior, parameter) pairs following sketch parameter ``name``."""
        return list(self._links.get(name, []))

    @classmethod
    def title(cls) -> str:
        doc = (cls.__doc__ or "").strip()
        return doc.splitlines()[0] if doc else cls.__name__

    # -- time --------------------------------------------------------------
    @property
    def time(self) -> float:
        """Simulated time in seconds."""
        return self.stage.time

    @property
    def fps(self) -> int:
        return self.render.fps

    @property
    def dt(self) -> float:
        """Video time of one frame (1 / fps)."""
        return 1.0 / self.render.fps

    @property
    def width(self) -> int:
        return self.render.width

    @property
    def height(self) -> int:
        return self.render.height

    # -- building the world (setup) -----------------------------------------
    def swarm(self, name: str, capacity: int, *, space: str | None = "space", **kw):
        """A new swarm of up to ``capacity`` agents, binned in ``space`` (None: no neighbours)."""
        return self.stage.swarm(name, capacity, space=space, **kw)

    def space(self, name: str = "space", **kw):
        """The grid space ``name`` (``bounds=(lo, hi)`` fixes its box, ``cell_size=``)."""
        return self.stage.space(name, **kw)

    def container(self, shape):
        """Keep fluid inside ``shape`` (drawn with the particles unless ``draw=False`` later)."""
        self.stage.add_boundary("container", shape)
        return shape

    def collider(self, shape):
        """Keep fluid outside ``shape``."""
        self.stage.add_boundary("collider", shape)
        return shape

    def boundaries(self):
        """The containers and colliders as one :class:`Boundaries` (signed distance field; empty
        without any). They are registered on the stage (:meth:`Stage.boundaries`)."""
        b = self.stage.boundaries()
        if b is None:
            from .geometry import Boundaries
            b = Boundaries()
        return b

    # -- drawing (draw) -------------------------------------------------------
    def background(self, *color) -> None:
        """Background color as (r, g, b) in 0..1 (or one gray value)."""
        c = color[0] if len(color) == 1 else color
        c = (float(c),) * 3 if np.ndim(c) == 0 else tuple(float(v) for v in c)
        self.render.background = c

    def shader_values(self, name: str | None = None):
        """The uniform values of shader ``name`` (default ``render.shader``) for this sketch:
        what presets and ``--set shader.<param>=...`` change."""
        sh = self.render.shader_for(name)
        if sh.name not in self._shader_values:
            self._shader_values[sh.name] = sh.make_values()
        return self._shader_values[sh.name]

    def particles(self, swarm, shader: str | None = None, *, radius_scale: float = 1.0, color=None,
                  style: str | None = None, blend: str | None = None, **shader_values):
        """Draw ``swarm`` this frame with ``shader`` (default ``render.shader``); keyword
        arguments set the shader's uniforms for this call (over the preset's ``[shader]``).
        ``style`` (spheres, liquid, surface) and ``blend`` (opaque, alpha, additive) default
        to ``render.style`` and ``render.blend``."""
        sh = self.render.shader_for(shader)      # resolved once; the draw holds the Shader
        values = {**self.shader_values(sh.name).param_values(), **shader_values}
        self.drawlist.particles(swarm, sh, values, radius_scale, color, style, blend)

    def mesh(self, vertices, faces, color=(0.8, 0.8, 0.8), mode: str = "solid", alpha: float = 0.35):
        """Draw a triangle mesh this frame (mode: solid, wireframe or transparent)."""
        self.drawlist.mesh(np.asarray(vertices, np.float32), np.asarray(faces, np.int32), color, mode, alpha)

    def lines(self, points, color=(1.0, 1.0, 1.0), width: float = 1.0, strip: bool = True):
        """Draw a polyline (``strip``) or segments (pairs of points) this frame."""
        self.drawlist.lines(np.asarray(points, np.float32), color, width, strip)

    def draw_boundaries(self, color=(0.75, 0.8, 0.9), mode: str = "transparent", alpha: float = 0.25):
        """Draw every container and collider as a mesh."""
        for _, shape in self.stage.boundary_shapes():
            v, f = shape.render_mesh()
            self.mesh(v, f, color, mode, alpha)

    # -- to override -----------------------------------------------------------
    def setup(self) -> None:
        """Build swarms, spaces, behaviors and containers. Runs once (and on reset)."""

    def draw(self, frame: int) -> None:
        """Called every frame before rendering. The default draws every swarm and boundary."""
        for s in self.stage.swarms.values():
            if not s.static:
                self.particles(s)
        self.draw_boundaries()


class FunctionSketch(Sketch):
    """A sketch made of module functions ``setup(s)`` and ``draw(s, frame)``."""

    _module: Any = None

    def setup(self) -> None:
        fn = getattr(self._module, "setup", None)
        if fn is not None:
            fn(self)

    def draw(self, frame: int) -> None:
        fn = getattr(self._module, "draw", None)
        if fn is None:
            return super().draw(frame)
        fn(self, frame)


def function_sketch_class(module, name: str) -> type:
    """Build a Sketch subclass from a module with setup/draw functions and a params dict."""
    params = getattr(module, "params", {}) or {}
    attrs: dict[str, Any] = {"_module": module, "__doc__": module.__doc__,
                             "defaults": getattr(module, "defaults", {}) or {}}
    for pname, p in params.items():
        if not isinstance(p, Param):
            raise ParamError(f"{module.__file__}: params[{pname!r}] is not a Param")
        attrs[pname] = p
    return type(name, (FunctionSketch,), attrs)


__all__ = ["Sketch", "FunctionSketch", "function_sketch_class", "did_you_mean"]
