"""What a sketch's ``draw()`` emits each frame: a :class:`DrawList` of particles, meshes and lines.

A draw list holds *references* (a swarm, numpy or Taichi arrays), not copies:
building one per frame costs a few microseconds. The renderer reads particle
data straight from the swarm's device arrays; meshes and lines are uploaded once
and re-uploaded only when their arrays change (compared on the host, cheap for
the container/collider sized meshes sketches draw).

Example (inside a sketch)::

    def draw(self, dl):
        dl.background = (0, 0, 0)
        dl.particles(self.fluid, shader="density", params={"palette": "ocean"})
        dl.mesh(self.container.vertices, self.container.faces, mode="wireframe")
        dl.lines([[0, 0, 0], [1, 0, 0]], color=(1, 0, 0), width=2)
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np

from ..errors import RenderError

if TYPE_CHECKING:
    from ..swarm import Swarm

MESH_MODES = ("solid", "wireframe", "transparent")


def _color(c, what: str) -> tuple[float, float, float]:
    try:
        t = tuple(float(x) for x in c)
    except TypeError:
        raise RenderError(f"{what} = {c!r}: expected 3 numbers in [0, 1]") from None
    if len(t) != 3 or not all(np.isfinite(t)):
        raise RenderError(f"{what} = {c!r}: expected 3 finite numbers in [0, 1]")
    return t


@dataclass
class Particles:
    """A swarm's alive agents drawn as lit spheres.

    Attributes:
        swarm: the :class:`~isoflow.swarm.Swarm` (its ``f3``/``f1``/``i1`` arrays and ``n``).
        shader: a :class:`~isoflow.render.shading.Shader` (what ``Sketch.particles`` puts here,
            resolved by the render settings) or the name of one in ``shaders/`` (None:
            ``render.shader``; see ``RenderSettings.shader_for``).
        params: shader uniform values by name (``{"palette": "magma"}``); missing ones take
            the shader's defaults. Changing them never recompiles anything.
        radius_scale: multiplies the agents' radius (after ``render.point_scale``).
        color: if given, every agent gets this color and the shader is skipped.
        style: ``spheres``, ``liquid`` or ``surface`` (None: ``render.style``).
        blend: for spheres: ``opaque``, ``alpha`` or ``additive`` (None: ``render.blend``).
    """
    swarm: "Swarm"
    shader: Any = None
    params: dict[str, Any] = field(default_factory=dict)
    radius_scale: float = 1.0
    color: tuple[float, float, float] | None = None
    style: str | None = None
    blend: str | None = None

    def __post_init__(self):
        from .settings import BLENDS, STYLES
        for nm, valid in (("style", STYLES), ("blend", BLENDS)):
            v = getattr(self, nm)
            if v is not None and v not in valid:
                raise RenderError(f"particles({self.swarm.name}).{nm} = {v!r} is not known; expected one of "
                                  f"{', '.join(valid)}")
        if self.color is not None:
            self.color = _color(self.color, f"particles({self.swarm.name}).color")
        self.radius_scale = float(self.radius_scale)
        if not (self.radius_scale >= 0 and np.isfinite(self.radius_scale)):
            raise RenderError(f"particles({self.swarm.name}).radius_scale = {self.radius_scale}: must be >= 0")


@dataclass
class Mesh:
    """A triangle mesh: ``vertices`` (V, 3) floats, ``faces`` (F, 3) vertex indices.

    ``mode``: ``solid`` (flat-lit, depth tested), ``wireframe`` (edges as ``line_width``
    pixel lines), ``transparent`` (lit, blended with weight ``alpha`` over what is behind
    it, order independent). Arrays may be numpy or Taichi ndarrays.
    """
    vertices: Any
    faces: Any
    color: tuple[float, float, float] = (0.8, 0.8, 0.82)
    mode: str = "solid"
    alpha: float = 0.3
    line_width: float = 1.0

    def __post_init__(self):
        if self.mode not in MESH_MODES:
            raise RenderError(f"mesh mode = {self.mode!r} is not known; expected one of {', '.join(MESH_MODES)}")
        self.color = _color(self.color, "mesh color")
        self.alpha = float(self.alpha)
        if not 0.0 <= self.alpha <= 1.0:
            raise RenderError(f"mesh alpha = {self.alpha:g} must be in [0, 1]")
        for nm in ("vertices", "faces"):
            a = getattr(self, nm)
            if isinstance(a, np.ndarray) or not hasattr(a, "to_numpy"):
                a = np.asarray(a)
                if a.ndim != 2 or a.shape[1] != 3:
                    raise RenderError(f"mesh {nm} must have shape (N, 3), not {a.shape}")
                setattr(self, nm, a)

    @classmethod
    def from_trimesh(cls, tm, **kw) -> "Mesh":
        """A :class:`Mesh` from a ``trimesh.Trimesh``."""
        return cls(np.asarray(tm.vertices, np.float32), np.asarray(tm.faces, np.int32), **kw)


@dataclass
class Lines:
    """Line segments with depth: ``points`` (N, 3); pairs ``(0,1), (2,3), ...`` or, with
    ``strip=True``, a polyline through all points. ``width`` in pixels.
    """
    points: Any
    color: tuple[float, float, float] = (1.0, 1.0, 1.0)
    width: float = 1.0
    strip: bool = False

    def __post_init__(self):
        self.color = _color(self.color, "lines color")
        self.points = np.asarray(self.points, np.float32).reshape(-1, 3)
        self.width = float(self.width)
        if not self.width > 0:
            raise RenderError(f"lines width = {self.width:g} must be > 0 pixels")

    def segments(self) -> np.ndarray:
        """(S, 2, 3) float32 segment end points."""
        p = self.points
        if self.strip:
            if len(p) < 2:
                return np.zeros((0, 2, 3), np.float32)
            return np.stack([p[:-1], p[1:]], axis=1)
        if len(p) % 2:
            raise RenderError(f"lines: {len(p)} points cannot be paired into segments; give an even "
                              f"number or strip=True")
        return p.reshape(-1, 2, 3)


def box_lines(lo, hi) -> np.ndarray:
    """The 12 edges of the axis-aligned box ``lo``..``hi`` as 24 points (for :class:`Lines`)."""
    lo, hi = np.asarray(lo, np.float32), np.asarray(hi, np.float32)
    c = np.array([[(hi if (k >> d) & 1 else lo)[d] for d in range(3)] for k in range(8)], np.float32)
    edges = [(a, b) for a in range(8) for b in range(a + 1, 8) if bin(a ^ b).count("1") == 1]
    return np.array([c[i] for e in edges for i in e], np.float32)


class DrawList:
    """Everything to draw in one frame, in the order given (order matters only for ties).

    ``background``: None uses ``render.background``. ``time``: the simulation time,
    available to shaders as ``p.time``.
    """

    def __init__(self, background=None, time: float = 0.0):
        self.background = None if background is None else _color(background, "background")
        self.time = float(time)
        self.items: list[Particles | Mesh | Lines] = []

    def particles(self, swarm: "Swarm", shader: Any = None, params: dict | None = None,
                  radius_scale: float = 1.0, color=None, style: str | None = None,
                  blend: str | None = None) -> Particles:
        """Draw ``swarm``'s alive agents with ``shader`` (see :class:`Particles`)."""
        item = Particles(swarm, shader, dict(params or {}), radius_scale, color, style, blend)
        self.items.append(item)
        return item

    def mesh(self, vertices, faces, color=(0.8, 0.8, 0.82), mode: str = "solid", alpha: float = 0.3,
             line_width: float = 1.0) -> Mesh:
        """Draw a triangle mesh (see :class:`Mesh`)."""
        item = Mesh(vertices, faces, color, mode, alpha, line_width)
        self.items.append(item)
        return item

    def lines(self, points, color=(1.0, 1.0, 1.0), width: float = 1.0, strip: bool = False) -> Lines:
        """Draw line segments (see :class:`Lines`)."""
        item = Lines(points, color, width, strip)
        self.items.append(item)
        return item

    def box(self, lo, hi, color=(0.6, 0.6, 0.6), width: float = 1.0) -> Lines:
        """Draw the edges of an axis-aligned box."""
        return self.lines(box_lines(lo, hi), color, width)

    def add(self, item: "Particles | Mesh | Lines"):
        if not isinstance(item, (Particles, Mesh, Lines)):
            raise RenderError(f"a draw list holds Particles, Mesh or Lines, not {type(item).__name__}")
        self.items.append(item)
        return item

    def clear(self) -> None:
        self.items.clear()

    def __iter__(self):
        return iter(self.items)

    def __len__(self) -> int:
        return len(self.items)
