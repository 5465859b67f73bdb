"""Containers and colliders composed into the free-space field ``phi`` (:class:`Boundaries`).

``phi = min(min_containers d, min_colliders -d)``, positive where fluid may be (the
conventions are in :mod:`.shapes`); its grid is :meth:`Boundaries.sdf_grid`.
"""
import math
import time

import numpy as np

from ..errors import GeometryError
from .mesh import Mesh
from .sdf_grid import MAX_GRID_NODES, SDFGrid, _grid_box
from .shapes import COLLIDER, CONTAINER, Shape, _gradient, _layers, _points, _positive, _vec3

__all__ = ["Boundaries", "leaked"]


# -- composition ------------------------------------------------------------------------------------
class Boundaries:
    """Containers and colliders, and their free-space field
    ``phi = min(min_containers d, min_colliders -d)`` (positive where fluid may be).

    ``containers`` / ``colliders``: a shape or a sequence of shapes.
    """

    def __init__(self, containers=(), colliders=()):
        def seq(v):
            if v is None:
                return ()
            if isinstance(v, Shape):
                return (v,)
            v = tuple(v)
            for s in v:
                if not isinstance(s, Shape):
                    raise GeometryError(f"boundaries must be shapes (Box, Jar, Mesh, ...), got {s!r}")
            return v
        self.containers = seq(containers)
        self.colliders = seq(colliders)

    def items(self) -> list:
        """[(role, shape)], containers first."""
        return [(CONTAINER, s) for s in self.containers] + [(COLLIDER, s) for s in self.colliders]

    def __len__(self) -> int:
        return len(self.containers) + len(self.colliders)

    def _need(self):
        if not len(self):
            raise GeometryError("no boundaries: give at least one container or collider")

    def distance(self, points) -> np.ndarray:
        """phi at the points (exact; for meshes this is slow -- use the grid for many points)."""
        self._need()
        p = _points(points)
        phi = np.full(len(p), np.inf)
        for role, s in self.items():
            d = s.distance(p)
            phi = np.minimum(phi, d if role == CONTAINER else -d)
        return phi

    def normal(self, points, eps: float | None = None) -> np.ndarray:
        """Unit grad phi (central differences), pointing into the free space (section 6.1.1)."""
        p = _points(points)
        lo, hi = self.bounds()
        return _gradient(self.distance, p, eps if eps else 1e-6 * float(max(np.linalg.norm(hi - lo), 1e-9)))

    def inside(self, points, tolerance: float = 0.0) -> np.ndarray:
        """Mask of points where fluid may be: phi >= -tolerance."""
        return self.distance(points) >= -tolerance

    def leaked(self, points, tolerance: float = 0.0) -> int:
        """How many points are in solid by more than ``tolerance`` (phi < -tolerance)."""
        return int(np.count_nonzero(self.distance(points) < -tolerance))

    def bounds(self):
        """(lo, hi): the union of the shapes' bounds."""
        self._need()
        b = [s.bounds() for _, s in self.items()]
        return np.min([x[0] for x in b], axis=0), np.max([x[1] for x in b], axis=0)

    def render_meshes(self) -> list:
        """[(vertices, faces)] per shape, in the order of :meth:`items`."""
        return [s.render_mesh() for _, s in self.items()]

    def planes(self) -> list:
        """All planar walls, normals pointing into the free space (colliders' flipped)."""
        out = []
        for role, s in self.items():
            out += s.planes() if role == CONTAINER else [w.flipped() for w in s.planes()]
        return out

    def sample_surface(self, spacing: float, layers: int = 1, prune: bool = True, offset: float = 0.0):
        """Virtual particles of type I (section 2.1.3) for all shapes: ``(points, normals)``,
        normals into the free space, ``layers`` layers into the solid (see
        :meth:`Shape.sample_surface`). With ``prune``, points buried deeper inside another
        shape's solid than the layers reach are dropped (a floor under a collider box).
        ``offset``: the first layer's depth into the solid (0: on the surface)."""
        spacing = _positive(spacing, "spacing")
        layers = _layers(layers)
        items = self.items()
        got = [s.sample_surface(spacing, layers, role, offset) for role, s in items]
        if prune and len(items) > 1:
            bury = ((layers - 1) * math.sqrt(3.0) + 0.5) * spacing + float(offset)
            for i, (p, n) in enumerate(got):
                if len(p) == 0:
                    continue
                phi = np.full(len(p), np.inf)
                for j, (role, s) in enumerate(items):
                    if j != i:
                        d = s.distance(p)
                        phi = np.minimum(phi, d if role == CONTAINER else -d)
                keep = phi >= -bury
                got[i] = (p[keep], n[keep])
        if not got:
            return np.zeros((0, 3)), np.zeros((0, 3))
        return np.concatenate([g[0] for g in got]), np.concatenate([g[1] for g in got])

    def sdf_grid(self, cell: float, margin: float | None = None, bounds=None, cache=True,
                 band: float | None = None) -> SDFGrid:
        """phi on a grid of ``cell`` covering ``bounds`` (default: :meth:`bounds`) plus ``margin``
        (default 2 cells) on every side, centred on that box.

        Meshes' contributions are cached on disk (``cache``: True -> :func:`cache_dir`, a folder,
        or False); ``band`` is the distance from a mesh within which its values are exact
        (default 3 cells). ``grid.info["meshes"]`` tells, per mesh, whether the cache was hit.
        """
        self._need()
        cell = _positive(cell, "cell")
        margin = 2.0 * cell if margin is None else float(margin)
        if not (math.isfinite(margin) and margin >= 0.0):
            raise GeometryError(f"margin must be >= 0, got {margin!r}")
        lo, hi = self.bounds() if bounds is None else (_vec3(bounds[0], "bounds lo"), _vec3(bounds[1], "bounds hi"))
        origin, dims = _grid_box(lo - margin, hi + margin, cell)
        if int(np.prod(dims)) > MAX_GRID_NODES:
            raise GeometryError(f"an SDF grid of cell {cell} over this box needs {dims} nodes, more than "
                                f"{MAX_GRID_NODES}; use a larger cell or a smaller box")
        t0 = time.perf_counter()
        meshes: list = []
        phi = None
        for role, s in self.items():
            if isinstance(s, Mesh):
                d = s.grid_distance(origin, cell, dims, cache=cache, band=band, info=meshes)
            else:
                d = s.grid_distance(origin, cell, dims)
            if role == COLLIDER:
                d = -d
            phi = d if phi is None else np.minimum(phi, d)
        return SDFGrid(phi, origin, cell, info={"meshes": meshes, "seconds": time.perf_counter() - t0})

    def __repr__(self) -> str:
        return f"Boundaries(containers={list(self.containers)!r}, colliders={list(self.colliders)!r})"


def leaked(field, points, tolerance: float = 0.0) -> int:
    """How many points are in solid (phi < -tolerance) for ``field`` a :class:`Boundaries`
    (exact phi), an :class:`SDFGrid` (the interpolated phi the kernels see) or a single shape
    taken as a container."""
    if isinstance(field, (Boundaries, SDFGrid)):
        return field.leaked(points, tolerance)
    if isinstance(field, Shape):
        return int(np.count_nonzero(field.distance(points) < -tolerance))
    raise GeometryError(f"leaked() needs Boundaries, an SDFGrid or a shape, got {type(field).__name__}")
