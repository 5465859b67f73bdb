"""Boundary geometry: shapes, meshes, the free-space distance field and its grid.

This is the layer the three boundary methods of the seed stand on: virtual
particles of type I sampled on the walls (section 2.1.3), mirror particles of
type II reflected in planar walls (sections 2.1.3 and 4.1.3: up to 3 mirrors per
agent in a corner), and Harada's wall weight functions, which look up a
precomputed *distance function* and take the wall normals from its gradient
(section 6.1.1). The seed's jar (appendix 7.1.1: ``JarLength = 6``,
``JarHeight = 3``, ``GroundLeftCorner = (0, 0, 0)``) is ``Jar(6, 3)``.

Conventions
-----------
* y is up. All arrays are numpy, float64 unless said otherwise; points are
  ``(N, 3)`` arrays (a single ``(3,)`` point is taken as ``(1, 3)``).
* A **shape** has an interior. ``shape.distance(points)`` is the signed
  Euclidean distance to the shape's surface, **positive inside**, negative
  outside; exact for every primitive (see "Scale" for the one exception).
* A **container** keeps the fluid inside its interior, a **collider** keeps it
  outside. The free-space field of :class:`Boundaries` is::

      phi(x) = min( min_containers d(x), min_colliders -d(x) )

  ``phi > 0`` where fluid may be, ``< 0`` in solid, ``|grad phi| = 1`` almost
  everywhere, and ``n = grad phi / |grad phi|`` points into the free space
  (section 6.1.1: "the normal vectors ... by calculating the gradient vectors").
  ``phi`` is exact everywhere in the free space (the distance to a union of
  solids is the min of the distances to each); inside solid its magnitude is a
  lower bound of the depth (exact where the point is in one shape's solid only,
  or where one shape's solid dominates).

Placement
---------
Every primitive has an *anchor* (the centre; the jar's ground corner; the
plane's point) and is placed as::

    x_world = anchor + R @ (S * x_local)

``S`` is the scale (a number or per-axis ``(sx, sy, sz)``, in the shape's own
axes, about the anchor). ``R`` is given by ``rotate``: ``None``; three **Euler
angles in degrees** ``(rx, ry, rz)``, meaning rotate about the world x axis by
rx, then about world y by ry, then about world z by rz (``R = Rz @ Ry @ Rx``,
scipy's extrinsic ``"xyz"``); or a proper 3x3 rotation matrix. Rotation is about
the anchor. :class:`Mesh` uses the same order with an explicit ``translate``.

Example (the seed's jar with a ball in it, for the three boundary methods)::

    b = Boundaries(containers=[Jar(6, 3)], colliders=[Sphere(0.8, (3, 1, 3))])
    phi = b.distance(x)                       # exact free-space distance, > 0 in fluid
    walls = b.planes()                        # mirror particles (type II)
    p, n = b.sample_surface(0.1, layers=3)    # virtual particles (type I)
    grid = b.sdf_grid(cell=0.05, margin=0.3)  # wall weights: phi and normals in a kernel
    phi, normal = grid.sample(x)              # what that kernel interpolates

Scale
-----
Uniform scale keeps distances exact (it just multiplies the lengths). A
per-axis scale is folded into the primitive's own lengths wherever the result is
the same kind of primitive, so it stays exact: :class:`Box` (any), :class:`Jar`
(any: its floor may be a rectangle), :class:`Cylinder` (when ``sx == sz``).
Otherwise (ellipsoids, elliptic cylinders and bowls) no closed-form distance
exists; the shape then returns ``min(S) * d_local(x_local)``, which has the
exact sign and zero set (so the exact surface, and exact normal directions *on*
the surface) but under-estimates the distance elsewhere by at most the factor
``min(S) / max(S)``: ``min(S) d <= |true distance| <= max(S) d``. Such a shape
reports ``exact = False``. Meshes apply any scale to their vertices and stay
exact.
"""
import hashlib
import math
import os
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..errors import GeometryError

__all__ = [
    "Shape", "Box", "Jar", "Cylinder", "Sphere", "Bowl", "Plane", "Mesh", "Wall", "Boundaries", "SDFGrid",
    "rotation_matrix", "cache_dir", "leaked",
]

CONTAINER = "container"
COLLIDER = "collider"
_ROLES = (CONTAINER, COLLIDER)

#: hexagonal packing: area per point for nearest-neighbour distance s is (sqrt(3)/2) s^2
_HEX = math.sqrt(3.0) / 2.0
_GOLDEN = math.pi * (3.0 - math.sqrt(5.0))
#: largest SDF grid (nodes) sdf_grid() agrees to build (float32: 256 MiB)
MAX_GRID_NODES = 1 << 26
#: bump when the mesh SDF algorithm changes, so old cache files are not reused
_SDF_VERSION = "isoflow-mesh-sdf-1"


# -- small helpers ----------------------------------------------------------------------
def _points(points) -> np.ndarray:
    p = np.asarray(points, dtype=np.float64)
    if p.ndim == 1 and p.shape[0] == 3:
        p = p[None, :]
    if p.ndim != 2 or p.shape[1] != 3:
        raise GeometryError(f"points must be an (N, 3) array, got shape {np.shape(points)}")
    return p


def _vec3(v, what: str) -> np.ndarray:
    a = np.asarray(v, dtype=np.float64).reshape(-1)
    if a.shape != (3,) or not np.all(np.isfinite(a)):
        raise GeometryError(f"{what} must be 3 finite numbers, got {v!r}")
    return a


def _positive(v, what: str) -> float:
    try:
        f = float(v)
    except (TypeError, ValueError):
        raise GeometryError(f"{what} must be a number, got {v!r}") from None
    if not (math.isfinite(f) and f > 0.0):
        raise GeometryError(f"{what} must be positive and finite, got {v!r}")
    return f


def _scale3(scale) -> np.ndarray:
    s = np.asarray(scale, dtype=np.float64).reshape(-1)
    if s.shape == (1,):
        s = np.repeat(s, 3)
    if s.shape != (3,) or not np.all(np.isfinite(s)) or np.any(s <= 0.0):
        raise GeometryError(f"scale must be a positive number or 3 positive numbers, got {scale!r}")
    return s


def _unit(v, what: str) -> np.ndarray:
    a = _vec3(v, what)
    n = np.linalg.norm(a)
    if n < 1e-12:
        raise GeometryError(f"{what} must not be zero")
    return a / n


def rotation_matrix(rotate) -> np.ndarray:
    """The 3x3 rotation of a ``rotate`` argument (see the module docstring).

    ``None`` -> identity; ``(rx, ry, rz)`` Euler degrees, extrinsic x then y then z
    (``R = Rz @ Ry @ Rx``); a 3x3 proper rotation matrix (re-orthonormalised).
    """
    if rotate is None:
        return np.eye(3)
    a = np.asarray(rotate, dtype=np.float64)
    if a.shape == (3,):
        if not np.all(np.isfinite(a)):
            raise GeometryError(f"rotate angles must be finite, got {rotate!r}")
        cx, cy, cz = np.cos(np.radians(a))
        sx, sy, sz = np.sin(np.radians(a))
        rx = np.array([[1, 0, 0], [0, cx, -sx], [0, sx, cx]])
        ry = np.array([[cy, 0, sy], [0, 1, 0], [-sy, 0, cy]])
        rz = np.array([[cz, -sz, 0], [sz, cz, 0], [0, 0, 1]])
        return rz @ ry @ rx
    if a.shape == (3, 3):
        if not np.all(np.isfinite(a)) or np.abs(a.T @ a - np.eye(3)).max() > 1e-6 or np.linalg.det(a) <= 0:
            raise GeometryError("rotate as a matrix must be a proper rotation (orthonormal, det +1)")
        u, _, vt = np.linalg.svd(a)
        return u @ vt
    raise GeometryError(f"rotate must be None, 3 Euler angles in degrees or a 3x3 matrix, got {rotate!r}")


def _frame_from_normal(n: np.ndarray) -> np.ndarray:
    """A rotation whose columns are (u, n, u x n): local +y goes to ``n``."""
    helper = np.array([1.0, 0.0, 0.0]) if abs(n[0]) < 0.9 else np.array([0.0, 0.0, 1.0])
    u = np.cross(n, helper)
    u /= np.linalg.norm(u)
    return np.column_stack([u, n, np.cross(u, n)])


def _role(role: str) -> str:
    if role not in _ROLES:
        raise GeometryError(f"role must be 'container' or 'collider', got {role!r}")
    return role


def _normalize_rows(v: np.ndarray) -> np.ndarray:
    n = np.linalg.norm(v, axis=1, keepdims=True)
    return v / np.where(n > 0.0, n, 1.0)


def _axis_nodes(lo: float, hi: float, spacing: float) -> np.ndarray:
    """Lattice coordinates from lo to hi (both included) at the spacing nearest to ``spacing``
    that divides the length; a single node for a collapsed (zero-length) axis."""
    size = hi - lo
    if size <= 1e-12 * max(1.0, abs(lo), abs(hi)):
        return np.array([0.5 * (lo + hi)])
    n = max(1, int(round(size / spacing)))
    return np.linspace(lo, hi, n + 1)


def _box_lattice(lo, hi, spacing: float, top: bool = True):
    """Square lattice on the surface of the axis box [lo, hi] (faces, edges and corners once
    each); ``top=False`` leaves out the face y = hi (its rim stays, as the walls' top row).

    Returns points and unit normals pointing into the box (averaged at edges/corners)."""
    xs, ys, zs = (_axis_nodes(lo[i], hi[i], spacing) for i in range(3))
    inner = lambda a: a[1:-1]  # noqa: E731
    ends = lambda a: a[[0, -1]] if len(a) > 1 else a  # noqa: E731
    parts = [
        np.stack(np.meshgrid(ends(xs), ys, zs, indexing="ij"), -1).reshape(-1, 3),          # x faces
        np.stack(np.meshgrid(inner(xs), ys, ends(zs), indexing="ij"), -1).reshape(-1, 3),   # z faces
        np.stack(np.meshgrid(inner(xs), ys[:1], inner(zs), indexing="ij"), -1).reshape(-1, 3),  # floor
    ]
    if top and len(ys) > 1:
        parts.append(np.stack(np.meshgrid(inner(xs), ys[-1:], inner(zs), indexing="ij"), -1).reshape(-1, 3))
    p = np.concatenate(parts)
    n = np.zeros_like(p)
    for d, a in enumerate((xs, ys, zs)):
        if len(a) == 1:
            continue
        n[:, d] += (p[:, d] == a[0]).astype(float)
        if d != 1 or top:
            n[:, d] -= (p[:, d] == a[-1]).astype(float)
    flat = np.linalg.norm(n, axis=1) == 0.0  # a collapsed box: pick the collapsed axis
    if np.any(flat):
        d = int(np.argmin([len(xs), len(ys), len(zs)]))
        n[flat, d] = 1.0
    return p, _normalize_rows(n)


def _fibonacci(n: int, y_lo: float = -1.0, y_hi: float = 1.0) -> np.ndarray:
    """``n`` unit vectors evenly spread (Fibonacci lattice) over the zone y_lo <= y <= y_hi."""
    i = np.arange(n) + 0.5
    y = y_hi - (y_hi - y_lo) * i / n
    r = np.sqrt(np.clip(1.0 - y * y, 0.0, None))
    phi = _GOLDEN * np.arange(n)
    return np.column_stack([r * np.cos(phi), y, r * np.sin(phi)])


def _ring(radius: float, y: float, spacing: float, phase: float = 0.0) -> np.ndarray:
    m = max(3, int(round(2.0 * math.pi * radius / spacing)))
    a = phase * 2.0 * math.pi / m + np.arange(m) * 2.0 * math.pi / m
    return np.column_stack([radius * np.cos(a), np.full(m, y), radius * np.sin(a)])


# -- planar walls -------------------------------------------------------------------------
@dataclass(frozen=True, eq=False)
class Wall:
    """A planar wall: the plane through ``point`` with unit ``normal`` pointing to the fluid side
    (for :meth:`Shape.planes` the shape's interior; :meth:`Boundaries.planes` flips colliders').

    The wall's finite part is the rectangle ``point + a u + b v`` with ``lo <= (a, b) <= hi``
    (``u``, ``v`` unit, in the plane; bounds may be infinite). This is what the mirror
    particles of type II (sections 2.1.3, 4.1.3) need: an agent at signed distance
    ``0 < d < cutoff`` from a wall whose rectangle ``covers`` it gets the mirror
    ``x - 2 d n``; near a jar corner up to 3 walls apply.
    """
    point: np.ndarray
    normal: np.ndarray
    u: np.ndarray
    v: np.ndarray
    lo: tuple = (-math.inf, -math.inf)
    hi: tuple = (math.inf, math.inf)
    name: str = ""

    @property
    def finite(self) -> bool:
        return all(map(math.isfinite, (*self.lo, *self.hi)))

    def distance(self, points) -> np.ndarray:
        """Signed distance to the (infinite) plane, positive on the normal's (fluid) side."""
        return (_points(points) - self.point) @ self.normal

    def coords(self, points) -> np.ndarray:
        """(N, 2) coordinates of the points' projections along ``u`` and ``v``."""
        d = _points(points) - self.point
        return np.column_stack([d @ self.u, d @ self.v])

    def covers(self, points, pad: float = 0.0) -> np.ndarray:
        """Mask of points whose projection falls on the wall's rectangle (grown by ``pad``)."""
        c = self.coords(points)
        lo = np.asarray(self.lo) - pad
        hi = np.asarray(self.hi) + pad
        return np.all((c >= lo) & (c <= hi), axis=1)

    def mirror(self, points) -> np.ndarray:
        """Reflection of the points in the wall's plane (type II mirror particle positions)."""
        p = _points(points)
        return p - 2.0 * self.distance(p)[:, None] * self.normal

    def flipped(self) -> "Wall":
        return Wall(self.point, -self.normal, self.u, self.v, self.lo, self.hi, self.name)

    def transformed(self, R: np.ndarray, t: np.ndarray) -> "Wall":
        return Wall(R @ self.point + t, R @ self.normal, R @ self.u, R @ self.v, self.lo, self.hi, self.name)

    def __repr__(self) -> str:
        return (f"Wall({self.name!r}, point={np.round(self.point, 6).tolist()}, "
                f"normal={np.round(self.normal, 6).tolist()}, lo={self.lo}, hi={self.hi})")


def _wall(point, normal, u, v, lo=(-math.inf, -math.inf), hi=(math.inf, math.inf), name="") -> Wall:
    f = lambda a: np.asarray(a, dtype=np.float64)  # noqa: E731
    return Wall(f(point), f(normal), f(u), f(v), tuple(map(float, lo)), tuple(map(float, hi)), name)


# -- shapes ---------------------------------------------------------------------------------
class Shape:
    """Base of the primitives: a rigid placement (``R``, ``anchor``) of a canonical local shape,
    plus, for round shapes that cannot fold a per-axis scale, a residual ``aniso`` scale.

    Subclasses implement ``_local_distance``, ``_local_bounds``, ``_local_mesh`` and
    ``_local_samples``; everything else (world transforms, normals, sampling roles and
    layers) is shared.
    """
    exact = True

    def __init__(self, anchor, rotate=None, aniso=None):
        self.anchor = _vec3(anchor, "position")
        self.R = rotation_matrix(rotate)
        self.aniso = None if aniso is None else np.asarray(aniso, dtype=np.float64)
        self.exact = self.aniso is None

    # -- frames
    def to_local(self, points) -> np.ndarray:
        u = (_points(points) - self.anchor) @ self.R
        return u if self.aniso is None else u / self.aniso

    def to_world(self, local) -> np.ndarray:
        p = np.asarray(local, dtype=np.float64)
        if self.aniso is not None:
            p = p * self.aniso
        return p @ self.R.T + self.anchor

    def _normals_to_world(self, n_local) -> np.ndarray:
        n = np.asarray(n_local, dtype=np.float64)
        if self.aniso is not None:
            n = n / self.aniso  # normals transform by the inverse transpose
        return _normalize_rows(n @ self.R.T)

    # -- the field
    def distance(self, points) -> np.ndarray:
        """Signed distance to the surface, positive inside (exact; see ``exact``)."""
        d = self._local_distance(self.to_local(points))
        return d if self.aniso is None else d * float(self.aniso.min())

    def normal(self, points, eps: float | None = None) -> np.ndarray:
        """Unit gradient of :meth:`distance` (central differences), pointing into the interior."""
        return _gradient(self.distance, _points(points), eps if eps else 1e-6 * self._size())

    def grid_distance(self, origin, cell: float, dims, **_) -> np.ndarray:
        """:meth:`distance` at the nodes ``origin + cell * (i, j, k)`` as a float32 (nx, ny, nz) array."""
        return _eval_on_grid(self.distance, origin, cell, dims)

    def bounds(self):
        """(lo, hi): the axis box of the shape's drawn part (for unbounded shapes the relevant part)."""
        lo, hi = self._local_bounds()
        c = np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])])
        w = self.to_world(c)
        return w.min(axis=0), w.max(axis=0)

    def _size(self) -> float:
        lo, hi = self.bounds()
        return float(max(np.linalg.norm(hi - lo), 1e-9))

    def render_mesh(self):
        """(vertices (V, 3) float64, faces (F, 3) int64) for drawing, in world coordinates."""
        v, f = self._local_mesh()
        return self.to_world(v), np.asarray(f, dtype=np.int64)

    def planes(self) -> list:
        """Planar walls (:class:`Wall`, normals into the interior); empty for curved shapes."""
        return [w.transformed(self.R, self.anchor) for w in self._local_planes()] if self.aniso is None else []

    def _local_planes(self) -> list:
        return []

    def sample_surface(self, spacing: float, layers: int = 1, role: str = CONTAINER, offset: float = 0.0):
        """Points on the solid boundary surface at roughly ``spacing`` apart, for virtual
        particles of type I (section 2.1.3: "placed on the solid boundary"; "several layers
        ... have to be initialized").

        ``role`` says which side is solid: for a container the fluid is inside and the solid
        outside, for a collider the reverse. Layer 0 lies on the surface offset by ``offset``
        into the solid (0: on the surface); layer k (k < layers) on the surface offset by
        ``offset + k * spacing`` into the solid (re-sampled at its own size,
        so the spacing stays even). Returns ``(points, normals)``; the normals are the
        surface's unit normals pointing into the free space (the fluid side). Points are never
        on the fluid side (checked; anything beyond float rounding is dropped).
        """
        spacing = _positive(spacing, "spacing")
        role = _role(role)
        layers = _layers(layers)
        pts, nrm = [], []
        offset = float(offset)
        if not (math.isfinite(offset) and offset >= 0.0):
            raise GeometryError(f"offset must be >= 0, got {offset!r}")
        for k in range(layers):
            got = self._local_samples(spacing, offset + k * spacing, outward=(role == CONTAINER))
            if got is None:
                break
            p, n = got
            pts.append(self.to_world(p))
            nrm.append(self._normals_to_world(n))
        p = np.concatenate(pts) if pts else np.zeros((0, 3))
        n = np.concatenate(nrm) if nrm else np.zeros((0, 3))
        if role == COLLIDER:
            n = -n
        return _keep_solid_side(self.distance, p, n, role, spacing)

    def __repr__(self) -> str:
        return f"{type(self).__name__}({self._describe()})"

    def _describe(self) -> str:
        return f"anchor={self.anchor.tolist()}"


def _layers(layers) -> int:
    try:
        ok = not isinstance(layers, bool) and int(layers) == layers and int(layers) >= 1
    except (TypeError, ValueError):
        ok = False
    if not ok:
        raise GeometryError(f"layers must be a whole number >= 1, got {layers!r}")
    return int(layers)


def _keep_solid_side(distance, p, n, role, spacing):
    if len(p) == 0:
        return p, n
    d = distance(p)
    tol = 1e-6 * spacing + 1e-12 * float(np.abs(p).max())
    free = d if role == CONTAINER else -d  # > 0 on the fluid side
    keep = free <= tol
    return p[keep], n[keep]


def _gradient(fn, p: np.ndarray, eps: float) -> np.ndarray:
    """Unit central-difference gradient of ``fn`` ((0, 1, 0) where it vanishes)."""
    g = np.empty_like(p)
    for d in range(3):
        e = np.zeros(3)
        e[d] = eps
        g[:, d] = fn(p + e) - fn(p - e)
    n = np.linalg.norm(g, axis=1)
    out = np.tile([0.0, 1.0, 0.0], (len(p), 1))
    ok = n > 0.0
    out[ok] = g[ok] / n[ok, None]
    return out


def _grid_nodes_x(origin, cell, dims, i: int) -> np.ndarray:
    """Node positions of the x-slab i (ny * nz, 3), in C order of (j, k)."""
    _, ny, nz = dims
    y = origin[1] + cell * np.arange(ny)
    z = origin[2] + cell * np.arange(nz)
    yy, zz = np.meshgrid(y, z, indexing="ij")
    return np.column_stack([np.full(ny * nz, origin[0] + cell * i), yy.ravel(), zz.ravel()])


def _eval_on_grid(fn, origin, cell, dims) -> np.ndarray:
    nx, ny, nz = dims
    out = np.empty((nx, ny, nz), dtype=np.float32)
    step = max(1, (1 << 20) // max(1, ny * nz))
    for i0 in range(0, nx, step):
        i1 = min(nx, i0 + step)
        p = np.concatenate([_grid_nodes_x(origin, cell, dims, i) for i in range(i0, i1)])
        out[i0:i1] = fn(p).reshape(i1 - i0, ny, nz)
    return out


def _fold_scale(scale):
    """(per-axis scale, is it uniform)."""
    s = _scale3(scale)
    return s, bool(np.all(s == s[0]))


def _local_samples_sphere(radius, spacing, offset, outward, zone=(-1.0, 1.0)):
    """Fibonacci samples of the sphere (or zone of it) offset by ``offset`` outward or inward;
    an inner layer that has shrunk below half a spacing is the centre point, then nothing."""
    r = radius + offset if outward else radius - offset
    if not outward and offset > 0.0 and r < 0.5 * spacing:
        if r < -0.5 * spacing:
            return None
        return np.zeros((1, 3)), np.array([[0.0, 1.0, 0.0]])
    area = 2.0 * math.pi * r * r * (zone[1] - zone[0])
    n = max(1, int(round(area / (_HEX * spacing * spacing))))
    u = _fibonacci(n, *zone)
    return r * u, -u


class Box(Shape):
    """A closed box of ``size`` (a number or (sx, sy, sz)) centred at ``center``.

    Exact signed distance (the standard box SDF, sign flipped to be positive inside).
    Any per-axis ``scale`` folds into ``size`` exactly. ``planes()`` gives its 6 faces with
    inward normals and finite extents (the rectangles of the faces).
    """

    def __init__(self, size, center=(0.0, 0.0, 0.0), rotate=None, scale=1.0):
        s, _ = _fold_scale(scale)
        size = np.asarray(size, dtype=np.float64).reshape(-1)
        if size.shape == (1,):
            size = np.repeat(size, 3)
        if size.shape != (3,):
            raise GeometryError(f"Box size must be a number or 3 numbers, got {size!r}")
        for v in size:
            _positive(v, "Box size")
        super().__init__(center, rotate)
        self.size = size * s
        self.half = 0.5 * self.size

    @property
    def center(self) -> np.ndarray:
        return self.anchor

    def _local_distance(self, u):
        q = np.abs(u) - self.half
        out = np.linalg.norm(np.maximum(q, 0.0), axis=1)
        ins = np.minimum(q.max(axis=1), 0.0)
        return -(out + ins)

    def _local_bounds(self):
        return -self.half, self.half

    def _local_mesh(self):
        import trimesh
        m = trimesh.creation.box(extents=self.size)
        return m.vertices, m.faces

    def _local_planes(self):
        h = self.half
        walls = []
        for d, name in enumerate("xyz"):
            a, b = [e for e in range(3) if e != d]
            for sgn in (-1.0, 1.0):
                p = np.zeros(3)
                p[d] = sgn * h[d]
                n = np.zeros(3)
                n[d] = -sgn
                u = np.eye(3)[a]
                v = np.eye(3)[b]
                walls.append(_wall(p, n, u, v, (-h[a], -h[b]), (h[a], h[b]),
                                   f"{'-+'[sgn > 0]}{name}"))
        return walls

    def _local_samples(self, spacing, offset, outward):
        o = offset if outward else -offset
        lo, hi = -self.half - o, self.half + o
        if np.any(hi - lo < -1e-9 * spacing):
            return None
        return _box_lattice(lo, np.maximum(hi, lo), spacing)

    def _describe(self):
        return f"size={self.size.tolist()}, center={self.anchor.tolist()}"


class Jar(Shape):
    """The seed's open-top jar (appendix 7.1.1): a floor of side ``length`` (a number, or
    ``(length_x, length_z)`` for a rectangular floor) at ``y = corner.y``, spanning
    ``corner.x .. corner.x + length_x`` and ``corner.z .. corner.z + length_z``, with walls of
    ``height``. ``Jar(6, 3)`` is the seed's jar (``JarLength 6, JarHeight 3,
    GroundLeftCorner (0, 0, 0)``), rotations turn about the corner.

    Interior (where the fluid is): the prism above the floor inside the walls, **extended
    upward without limit** -- the fluid cannot spill over the rim; as far as the field is
    concerned the walls are infinitely tall. ``height`` only sets what is drawn, sampled and
    bounded. So a point above the rim, inside the walls' footprint, has a positive distance
    ``min(distance to the wall planes, height above the floor)``, and a point above the rim
    outside the footprint has minus its horizontal distance to the prism (not the distance to
    the rim). The distance is exact for that interior (a semi-infinite axis box).

    ``planes()``: the floor (normal +y, finite) and 4 walls (normals inward, extents from the
    floor upward to infinity, like the field). ``render_mesh()``: 5 thin quads (no thickness).
    ``sample_surface``: a square lattice on the floor and walls up to ``height``, no top.
    """

    def __init__(self, length, height, corner=(0.0, 0.0, 0.0), rotate=None, scale=1.0):
        s, _ = _fold_scale(scale)
        ln = np.asarray(length, dtype=np.float64).reshape(-1)
        if ln.shape == (1,):
            ln = np.repeat(ln, 2)
        if ln.shape != (2,):
            raise GeometryError(f"Jar length must be a number or (length_x, length_z), got {length!r}")
        lx, lz = (_positive(v, "Jar length") for v in ln)
        super().__init__(corner, rotate)
        self.length = (lx * s[0], lz * s[2])
        self.height = _positive(height, "Jar height") * s[1]

    @property
    def corner(self) -> np.ndarray:
        return self.anchor

    def _local_distance(self, u):
        lx, lz = self.length
        q = np.column_stack([np.abs(u[:, 0] - 0.5 * lx) - 0.5 * lx, -u[:, 1], np.abs(u[:, 2] - 0.5 * lz) - 0.5 * lz])
        out = np.linalg.norm(np.maximum(q, 0.0), axis=1)
        ins = np.minimum(q.max(axis=1), 0.0)
        return -(out + ins)

    def _local_bounds(self):
        return np.zeros(3), np.array([self.length[0], self.height, self.length[1]])

    def _local_mesh(self):
        lx, lz, h = self.length[0], self.length[1], self.height
        v = np.array([[0, 0, 0], [lx, 0, 0], [lx, 0, lz], [0, 0, lz],
                      [0, h, 0], [lx, h, 0], [lx, h, lz], [0, h, lz]], dtype=np.float64)
        # quads wound so their normals point into the jar
        quads = [(0, 3, 2, 1),   # floor, normal +y
                 (0, 4, 7, 3),   # x = 0, normal +x
                 (1, 2, 6, 5),   # x = lx, normal -x
                 (0, 1, 5, 4),   # z = 0, normal +z
                 (3, 7, 6, 2)]   # z = lz, normal -z
        f = [(a, b, c) for a, b, c, d in quads] + [(a, c, d) for a, b, c, d in quads]
        return v, np.array(f)

    def _local_planes(self):
        lx, lz = self.length
        inf = math.inf
        X, Y, Z = np.eye(3)
        return [
            _wall((0, 0, 0), Y, X, Z, (0, 0), (lx, lz), "floor"),
            _wall((0, 0, 0), X, Z, Y, (0, 0), (lz, inf), "-x"),
            _wall((lx, 0, 0), -X, Z, Y, (0, 0), (lz, inf), "+x"),
            _wall((0, 0, 0), Z, X, Y, (0, 0), (lx, inf), "-z"),
            _wall((0, 0, lz), -Z, X, Y, (0, 0), (lx, inf), "+z"),
        ]

    def _local_samples(self, spacing, offset, outward):
        o = offset if outward else -offset
        lx, lz = self.length
        lo = np.array([-o, -o, -o])
        hi = np.array([lx + o, self.height, lz + o])
        if np.any(hi - lo < -1e-9 * spacing):
            return None
        return _box_lattice(lo, np.maximum(hi, lo), spacing, top=False)

    def _describe(self):
        return f"length={self.length}, height={self.height}, corner={self.anchor.tolist()}"


class Cylinder(Shape):
    """A closed cylinder of ``radius`` and total ``height``, axis y, centred at ``center``.

    Exact distance. ``scale`` with ``sx == sz`` folds exactly; otherwise an elliptic
    cylinder with the conservative distance of the module docstring (``exact = False``).
    Samples: staggered rings on the side, concentric rings on the caps.
    """

    def __init__(self, radius, height, center=(0.0, 0.0, 0.0), rotate=None, scale=1.0):
        s, _ = _fold_scale(scale)
        r = _positive(radius, "Cylinder radius")
        h = _positive(height, "Cylinder height")
        if s[0] == s[2]:
            super().__init__(center, rotate)
            self.radius, self.height = r * s[0], h * s[1]
        else:
            super().__init__(center, rotate, aniso=s)
            self.radius, self.height = r, h

    @property
    def center(self) -> np.ndarray:
        return self.anchor

    def _local_distance(self, u):
        qx = np.hypot(u[:, 0], u[:, 2]) - self.radius
        qy = np.abs(u[:, 1]) - 0.5 * self.height
        out = np.hypot(np.maximum(qx, 0.0), np.maximum(qy, 0.0))
        return -(out + np.minimum(np.maximum(qx, qy), 0.0))

    def _local_bounds(self):
        r, h = self.radius, 0.5 * self.height
        return np.array([-r, -h, -r]), np.array([r, h, r])

    def _local_mesh(self):
        import trimesh
        m = trimesh.creation.cylinder(radius=self.radius, height=self.height, sections=48)
        v = m.vertices[:, [0, 2, 1]] * np.array([1.0, 1.0, -1.0])  # axis z -> y (a rotation)
        return v, m.faces

    def _local_samples(self, spacing, offset, outward):
        o = offset if outward else -offset
        r, hh = self.radius + o, 0.5 * self.height + o
        if r < -1e-9 * spacing or hh < -1e-9 * spacing:
            return None
        r, hh = max(r, 0.0), max(hh, 0.0)
        ys = _axis_nodes(-hh, hh, spacing)
        ends = (0, len(ys) - 1) if len(ys) > 1 else ()
        if r <= 1e-9 * spacing:  # an inner layer shrunk onto the axis
            p = np.column_stack([np.zeros(len(ys)), ys, np.zeros(len(ys))])
            return p, np.tile([0.0, 1.0, 0.0], (len(p), 1))
        pts, nrm = [], []
        for j, y in enumerate(ys):  # side: staggered rings, the end rings are the cap rims
            ring = _ring(r, y, spacing, phase=0.5 * (j % 2))
            n = -ring * np.array([1.0, 0.0, 1.0]) / r
            if j in ends:
                n[:, 1] += 1.0 if j == 0 else -1.0
            pts.append(ring)
            nrm.append(n)
        nj = int(round(r / spacing))
        for y, ny in ([(ys[0], 1.0), (ys[-1], -1.0)] if ends else [(ys[0], 1.0)]):
            disc = np.concatenate([np.array([[0.0, y, 0.0]])]
                                  + [_ring(r * j / nj, y, spacing, phase=0.5 * (j % 2)) for j in range(1, nj)])
            pts.append(disc)
            nrm.append(np.tile([0.0, ny, 0.0], (len(disc), 1)))
        return np.concatenate(pts), _normalize_rows(np.concatenate(nrm))

    def _describe(self):
        return f"radius={self.radius}, height={self.height}, center={self.anchor.tolist()}"


class _Round(Shape):
    """What a sphere and a bowl share: a ``radius`` about ``center``; a uniform ``scale``
    scales the radius, a non-uniform one makes the conservative distance of the module
    docstring (``exact = False``)."""

    def __init__(self, radius, center=(0.0, 0.0, 0.0), rotate=None, scale=1.0):
        s, uniform = _fold_scale(scale)
        r = _positive(radius, f"{type(self).__name__} radius")
        if uniform:
            super().__init__(center, rotate)
            self.radius = r * s[0]
        else:
            super().__init__(center, rotate, aniso=s)
            self.radius = r

    @property
    def center(self) -> np.ndarray:
        return self.anchor

    def _describe(self):
        return f"radius={self.radius}, center={self.anchor.tolist()}"


class Sphere(_Round):
    """A ball of ``radius`` centred at ``center``: ``d = radius - |x - center|`` (exact).

    A non-uniform ``scale`` makes an ellipsoid with the conservative distance of the module
    docstring (``exact = False``). Samples: a Fibonacci lattice (nearest neighbours ~spacing).
    """

    def _local_distance(self, u):
        return self.radius - np.linalg.norm(u, axis=1)

    def _local_bounds(self):
        return np.full(3, -self.radius), np.full(3, self.radius)

    def bounds(self):
        if self.aniso is None:
            return self.anchor - self.radius, self.anchor + self.radius
        return super().bounds()

    def _local_mesh(self):
        import trimesh
        m = trimesh.creation.icosphere(subdivisions=3, radius=self.radius)
        return m.vertices, m.faces

    def _local_samples(self, spacing, offset, outward):
        return _local_samples_sphere(self.radius, spacing, offset, outward)


class Bowl(_Round):
    """A hemispherical bowl, open at the top: the lower half of the sphere of ``radius`` about
    ``center`` (its rim is the circle of ``radius`` in the plane ``y = center.y``).

    Interior: the inside of the sphere below the centre plane, extended upward as a vertical
    cylinder of the same radius without limit (like :class:`Jar`, the fluid cannot spill over
    the rim). That set is every point within ``radius`` of the upward ray from the centre, so
    the distance is exact: ``d = radius - |(x, min(y, 0), z)|`` in the bowl's frame.

    Draws and samples the hemisphere only (no rim above the centre plane). A non-uniform
    ``scale`` gives the conservative distance of the module docstring (``exact = False``).
    """

    def _local_distance(self, u):
        q = u.copy()
        q[:, 1] = np.minimum(q[:, 1], 0.0)
        return self.radius - np.linalg.norm(q, axis=1)

    def _local_bounds(self):
        r = self.radius
        return np.array([-r, -r, -r]), np.array([r, 0.0, r])

    def _local_mesh(self):
        import trimesh
        th = np.linspace(0.0, 0.5 * math.pi, 17)
        prof = np.column_stack([self.radius * np.sin(th), -self.radius * np.cos(th)])  # pole to rim
        m = trimesh.creation.revolve(prof, sections=48)
        v = m.vertices[:, [0, 2, 1]] * np.array([1.0, 1.0, -1.0])  # axis z -> y
        return v, m.faces

    def _local_samples(self, spacing, offset, outward):
        return _local_samples_sphere(self.radius, spacing, offset, outward, zone=(-1.0, 0.0))


class Plane(Shape):
    """The half-space on the side ``normal`` points into (the fluid side, as a container):
    ``d = (x - point) . n``, exact.

    It is infinite; ``size`` is the side of the square (centred at ``point``) that is drawn,
    sampled and bounded. ``planes()`` returns the plane with infinite extent.
    """

    def __init__(self, point=(0.0, 0.0, 0.0), normal=(0.0, 1.0, 0.0), size=10.0):
        n = _unit(normal, "Plane normal")
        super().__init__(point, _frame_from_normal(n))
        self.normal_vector = n
        self.size = _positive(size, "Plane size")

    @property
    def point(self) -> np.ndarray:
        return self.anchor

    def distance(self, points):
        return (_points(points) - self.anchor) @ self.normal_vector

    def _local_distance(self, u):
        return u[:, 1]

    def _local_bounds(self):
        h = 0.5 * self.size
        return np.array([-h, 0.0, -h]), np.array([h, 0.0, h])

    def _local_mesh(self):
        h = 0.5 * self.size
        v = np.array([[-h, 0, -h], [h, 0, -h], [h, 0, h], [-h, 0, h]], dtype=np.float64)
        return v, np.array([[0, 3, 2], [0, 2, 1]])  # wound so the normal is +y (the plane's normal)

    def _local_planes(self):
        X, Y, Z = np.eye(3)
        return [_wall((0, 0, 0), Y, X, Z, name="plane")]

    def _local_samples(self, spacing, offset, outward):
        h = 0.5 * self.size
        a = _axis_nodes(-h, h, spacing)
        xx, zz = np.meshgrid(a, a, indexing="ij")
        y = -offset if outward else offset
        p = np.column_stack([xx.ravel(), np.full(xx.size, y), zz.ravel()])
        return p, np.tile([0.0, 1.0, 0.0], (len(p), 1))

    def _describe(self):
        return f"point={self.anchor.tolist()}, normal={self.normal_vector.tolist()}, size={self.size}"


# -- meshes -----------------------------------------------------------------------------------
def _seg_dist2(p, a, b):
    ab = b - a
    ap = p - a
    den = np.einsum("ij,ij->i", ab, ab)
    t = np.clip(np.einsum("ij,ij->i", ap, ab) / np.where(den > 0.0, den, 1.0), 0.0, 1.0)
    d = ap - t[:, None] * ab
    return np.einsum("ij,ij->i", d, d)


def _tri_dist2(p, a, b, c):
    """Squared distance from points p to triangles (a, b, c), all (M, 3): the projection onto
    the plane where it falls inside the triangle, else the nearest of the three edges (robust
    for degenerate triangles)."""
    ab, ac, ap = b - a, c - a, p - a
    d00 = np.einsum("ij,ij->i", ab, ab)
    d01 = np.einsum("ij,ij->i", ab, ac)
    d11 = np.einsum("ij,ij->i", ac, ac)
    d20 = np.einsum("ij,ij->i", ap, ab)
    d21 = np.einsum("ij,ij->i", ap, ac)
    den = d00 * d11 - d01 * d01
    ok = den > 1e-14 * d00 * d11
    sden = np.where(ok, den, 1.0)
    v = (d11 * d20 - d01 * d21) / sden
    w = (d00 * d21 - d01 * d20) / sden
    inside = ok & (v >= 0.0) & (w >= 0.0) & (v + w <= 1.0)
    q = ap - v[:, None] * ab - w[:, None] * ac
    out = np.einsum("ij,ij->i", q, q)
    e = ~inside
    if e.any():
        pe, ae, be, ce = p[e], a[e], b[e], c[e]
        out[e] = np.minimum(np.minimum(_seg_dist2(pe, ae, be), _seg_dist2(pe, be, ce)), _seg_dist2(pe, ce, ae))
    return out


def _index_ranges(lo, hi, origin, cell, dims):
    """Per item: node index ranges [i0, i1] (inclusive, clipped) covering [lo, hi] per axis."""
    i0 = np.ceil((lo - origin) / cell - 1e-9).astype(np.int64)
    i1 = np.floor((hi - origin) / cell + 1e-9).astype(np.int64)
    dims = np.asarray(dims)
    i0 = np.clip(i0, 0, dims - 1)
    i1 = np.clip(i1, -1, dims - 1)
    cnt = np.maximum(i1 - i0 + 1, 0)
    cnt[(hi - origin) / cell < -1e-9] = 0  # entirely before the grid
    cnt[(lo - origin) / cell > dims - 1 + 1e-9] = 0  # entirely after it
    return i0, cnt


def _enumerate(i0, cnt, items, max_pairs=1 << 21):
    """Yield (item ids, node index arrays per axis) for all nodes in each item's index box,
    in chunks of at most ~max_pairs pairs."""
    total = np.prod(cnt, axis=1)
    sel = np.nonzero(total)[0]
    if len(sel) == 0:
        return
    csum = np.cumsum(total[sel])
    start = 0
    while start < len(sel):
        base = csum[start - 1] if start else 0
        stop = int(np.searchsorted(csum, base + max_pairs, side="right"))
        stop = max(stop, start + 1)
        chunk = sel[start:stop]
        n = total[chunk]
        it = np.repeat(chunk, n)
        r = np.arange(int(n.sum())) - np.repeat(np.cumsum(n) - n, n)
        idx = []
        for d in range(cnt.shape[1]):
            c = cnt[it, d]
            idx.append(i0[it, d] + r % c)
            r = r // c
        yield items[it], idx
        start = stop


def _vertical_hits(px, pz, A, B, C):
    """Crossings of vertical rays (x = px, z = pz) with triangles (A, B, C) (all (M,) / (M, 3)).

    Returns (hit mask, y of the crossing). Ties (a ray through an edge or vertex) are broken
    as if the ray were moved by an infinitesimal in a fixed direction: edges are evaluated in a
    canonical vertex order, so two triangles sharing an edge decide it identically and a
    closed surface is crossed an even number of times ("simulation of simplicity")."""
    lam = []
    hit = np.ones(len(px), dtype=bool)
    for P, Q, O in ((B, C, A), (C, A, B), (A, B, C)):
        swap = (P[:, 0] > Q[:, 0]) | ((P[:, 0] == Q[:, 0]) & (P[:, 2] > Q[:, 2]))
        P0 = np.where(swap[:, None], Q, P)
        P1 = np.where(swap[:, None], P, Q)
        ex, ez = P1[:, 0] - P0[:, 0], P1[:, 2] - P0[:, 2]
        e = ex * (pz - P0[:, 2]) - ez * (px - P0[:, 0])
        so = ex * (O[:, 2] - P0[:, 2]) - ez * (O[:, 0] - P0[:, 0])
        hit &= ((so > 0.0) & (e >= 0.0)) | ((so < 0.0) & (e < 0.0))
        lam.append(np.abs(e))
    s = lam[0] + lam[1] + lam[2]
    s = np.where(s > 0.0, s, 1.0)
    y = (lam[0] * A[:, 1] + lam[1] * B[:, 1] + lam[2] * C[:, 1]) / s
    return hit, y


def _mesh_grid_sdf(V, F, origin, cell, dims, band: float, signed: bool = True):
    """Signed distance (positive inside) of a closed triangle mesh at grid nodes.

    1. exact unsigned distance at every node within ``band`` of the surface: each triangle
       is tested against the nodes in its bounding box grown by ``band``;
    2. beyond the band, closest-point propagation: a node takes the exact distance to the
       triangle closest to its nearest band node (scipy's EDT finds that node) -- an upper
       bound that equals the true distance except near the medial axis;
    3. sign by ray parity along the grid's y columns (every column at once: crossings are
       binned per node and a reverse cumulative sum counts the crossings above each node).
    """
    from scipy import ndimage

    nx, ny, nz = dims
    A, B, C = V[F[:, 0]], V[F[:, 1]], V[F[:, 2]]
    tlo = np.minimum(np.minimum(A, B), C)
    thi = np.maximum(np.maximum(A, B), C)
    N = nx * ny * nz
    best = np.full(N, np.inf)
    btri = np.full(N, -1, dtype=np.int64)
    nrm = np.cross(B - A, C - A)
    ln = np.linalg.norm(nrm, axis=1, keepdims=True)
    nrm = np.where(ln > 0.0, nrm / np.where(ln > 0.0, ln, 1.0), 0.0)  # degenerate: 0, never pruned
    ctr = (A + B + C) / 3.0
    rad = np.sqrt(np.max([np.einsum("ij,ij->i", X - ctr, X - ctr) for X in (A, B, C)], axis=0))
    i0, cnt = _index_ranges(tlo - band, thi + band, origin, cell, dims)
    for tri, (ix, iy, iz) in _enumerate(i0, cnt, np.arange(len(F))):
        p = origin + cell * np.column_stack([ix, iy, iz]).astype(np.float64)
        # cheap rejections first: farther than the band from the triangle's plane or bounding sphere
        keep = np.abs(np.einsum("ij,ij->i", p - A[tri], nrm[tri])) <= band
        keep &= np.linalg.norm(p - ctr[tri], axis=1) <= rad[tri] + band
        tri, p = tri[keep], p[keep]
        node = ((ix[keep] * ny + iy[keep]) * nz + iz[keep])
        d2 = _tri_dist2(p, A[tri], B[tri], C[tri])
        np.minimum.at(best, node, d2)
        m = d2 <= best[node]
        btri[node[m]] = tri[m]
    exact = best <= band * band
    if not exact.any():
        return None
    far = ~exact
    if far.any():
        idx = ndimage.distance_transform_edt(far.reshape(dims), return_distances=False, return_indices=True)
        near = ((idx[0] * ny + idx[1]) * nz + idx[2]).ravel()
        fi = np.nonzero(far)[0]
        for s in range(0, len(fi), 1 << 21):
            f = fi[s:s + (1 << 21)]
            t = btri[near[f]]
            ix, r = np.divmod(f, ny * nz)
            iy, iz = np.divmod(r, nz)
            p = origin + cell * np.column_stack([ix, iy, iz]).astype(np.float64)
            best[f] = np.minimum(best[f], _tri_dist2(p, A[t], B[t], C[t]))
    dist = np.sqrt(best).reshape(dims)
    if not signed:
        return dist
    # parity along +y columns
    lo2 = np.column_stack([tlo[:, 0], tlo[:, 2]])
    hi2 = np.column_stack([thi[:, 0], thi[:, 2]])
    o2 = np.array([origin[0], origin[2]])
    d2 = (nx, nz)
    j0, cnt2 = _index_ranges(lo2, hi2, o2, cell, d2)
    counts = np.zeros(nx * nz * (ny + 1), dtype=np.int64)
    for tri, (ix, iz) in _enumerate(j0, cnt2, np.arange(len(F))):
        px = origin[0] + cell * ix
        pz = origin[2] + cell * iz
        hit, y = _vertical_hits(px, pz, A[tri], B[tri], C[tri])
        k = np.clip(np.ceil((y[hit] - origin[1]) / cell), 0, ny).astype(np.int64)  # nodes below
        col = ix[hit] * nz + iz[hit]
        counts += np.bincount(col * (ny + 1) + k, minlength=counts.size)
    counts = counts.reshape(nx, nz, ny + 1)
    above = np.cumsum(counts[:, :, ::-1], axis=2)[:, :, ::-1]  # above[..., m] = sum_{k >= m}
    inside = (above[:, :, 1:] % 2 == 1).transpose(0, 2, 1)  # node j: crossings with k > j
    return np.where(inside, dist, -dist)


def _points_parity(points, V, F) -> np.ndarray:
    """Inside mask of a closed mesh by +y ray parity, for arbitrary points (2-D buckets)."""
    A, B, C = V[F[:, 0]], V[F[:, 1]], V[F[:, 2]]
    lo2 = np.minimum(np.minimum(A, B), C)[:, [0, 2]]
    hi2 = np.maximum(np.maximum(A, B), C)[:, [0, 2]]
    glo = lo2.min(axis=0)
    ext = hi2.max(axis=0) - glo
    size = max(float(np.median(hi2 - lo2)) * 2.0, float(ext.max()) / 256.0, 1e-12)
    nb = np.maximum(1, np.ceil(ext / size).astype(np.int64) + 1)
    b0 = np.clip(np.floor((lo2 - glo) / size).astype(np.int64), 0, nb - 1)
    b1 = np.clip(np.floor((hi2 - glo) / size).astype(np.int64), 0, nb - 1)
    pairs_t, pairs_b = [], []
    for tri, (bx, bz) in _enumerate(b0, b1 - b0 + 1, np.arange(len(F))):
        pairs_t.append(tri)
        pairs_b.append(bx * nb[1] + bz)
    pt = np.concatenate(pairs_t)
    pb = np.concatenate(pairs_b)
    order = np.argsort(pb, kind="stable")
    pt, pb = pt[order], pb[order]
    start = np.searchsorted(pb, np.arange(nb[0] * nb[1]))
    stop = np.searchsorted(pb, np.arange(nb[0] * nb[1]), side="right")
    p = _points(points)
    q = np.floor((p[:, [0, 2]] - glo) / size).astype(np.int64)
    valid = np.all((q >= 0) & (q < nb), axis=1)
    pid = np.nonzero(valid)[0]
    bucket = q[pid, 0] * nb[1] + q[pid, 1]
    n = stop[bucket] - start[bucket]
    odd = np.zeros(len(p), dtype=bool)
    cs = np.cumsum(n)
    s0 = 0
    while s0 < len(pid):
        base = cs[s0 - 1] if s0 else 0
        s1 = max(s0 + 1, int(np.searchsorted(cs, base + (1 << 21), side="right")))
        pp = np.repeat(pid[s0:s1], n[s0:s1])
        r = np.arange(len(pp)) - np.repeat(np.cumsum(n[s0:s1]) - n[s0:s1], n[s0:s1])
        t = pt[np.repeat(start[bucket[s0:s1]], n[s0:s1]) + r]
        hit, y = _vertical_hits(p[pp, 0], p[pp, 2], A[t], B[t], C[t])
        up = hit & (y > p[pp, 1])
        odd ^= (np.bincount(pp[up], minlength=len(p)) % 2).astype(bool)
        s0 = s1
    return odd


class Mesh(Shape):
    """A triangle mesh (OBJ, STL, PLY, ... anything ``trimesh.load`` reads) as a shape.

    ``source``: a path or a ``trimesh.Trimesh``. Placement: ``x = translate + R @ (scale * v)``
    with ``rotate`` as for the primitives and ``scale`` a number or per axis (applied to the
    vertices, so the distance stays exact).

    **Closed meshes** (the default): the mesh must be watertight, else :class:`GeometryError`
    (the inside of a mesh with holes is undefined, and a sign guessed from it would be a
    silently wrong field). Inside-out meshes are turned right. ``distance`` is the exact
    signed distance, positive inside the solid.

    **Open surfaces** (``open_surface=True``): the interior is the sheet thickened by
    ``thickness`` (default 1% of the bounding-box diagonal): ``d = thickness - unsigned
    distance`` -- positive within ``thickness`` of the surface. Use such a mesh as a collider
    (a thin-walled object); it has no inside/outside, so it cannot hold fluid by itself.

    Speed, and why grids do not use trimesh: ``distance(points)`` for arbitrary points uses
    trimesh's closest points (exact, ~0.15 ms/point on the 3k-triangle bowl) and our own ray
    parity for the sign (trimesh's ``contains`` was 3-5x slower still). For grids that is far
    too slow: trimesh's ``closest_point`` + ``contains`` took 6 s + 41 s for the bowl's 49k
    nodes at cell 0.05. :meth:`grid_distance` (used by :meth:`Boundaries.sdf_grid`) therefore
    runs our own vectorised algorithm (:func:`_mesh_grid_sdf`): ~0.6 s CPU for those 49k
    nodes, ~3 s for 2.2M. Grid values are exact (to 1e-6) within ``band`` of the surface -- the
    part the boundary methods read: wall weights and normals within a smoothing length
    (section 6.1.1) -- and an upper bound beyond it, equal to the exact distance except near the
    medial axis (measured: at most 0.28 cell above it). The sign is exact everywhere (ray
    parity with consistent tie-breaking; checked against trimesh's ``contains``). Grids are
    cached on disk (see :func:`cache_dir`), so a scene pays this once.
    """

    def __init__(self, source, translate=(0.0, 0.0, 0.0), rotate=None, scale=1.0, open_surface=False,
                 thickness=None):
        import trimesh

        self.source = source
        self.name = str(source) if not isinstance(source, trimesh.Trimesh) else "<trimesh>"
        mesh, digest = self._load(source)
        s = _scale3(scale)
        R = rotation_matrix(rotate)
        t = _vec3(translate, "translate")
        self.open_surface = bool(open_surface)
        if not self.open_surface:
            if not mesh.is_watertight:
                raise GeometryError(
                    f"mesh {self.name!r} is not watertight (it has holes or open edges), so it has no inside "
                    f"and its signed distance would be wrong; close the holes, or pass open_surface=True to use it "
                    f"as a thin sheet (distance = thickness - unsigned distance)")
            if not mesh.is_winding_consistent:
                trimesh.repair.fix_winding(mesh)
                if not mesh.is_winding_consistent:
                    raise GeometryError(f"mesh {self.name!r} has inconsistently oriented faces that could not be "
                                        f"repaired; fix its face winding, or pass open_surface=True")
        placed = mesh.copy()
        placed.apply_transform(_affine(R, t, s))
        if not self.open_surface and placed.volume < 0:
            placed.invert()
        self.mesh = placed
        self.R, self.anchor, self.scale = R, t, s
        self.aniso = None
        self.exact = True
        if thickness is None:
            thickness = 0.01 * float(np.linalg.norm(placed.bounds[1] - placed.bounds[0]))
        self.thickness = _positive(thickness, "thickness") if self.open_surface else 0.0
        self._V = np.asarray(placed.vertices, dtype=np.float64)
        self._F = np.asarray(placed.faces, dtype=np.int64)
        h = hashlib.sha256()
        h.update(digest.encode())
        for a in (R, t, s, np.array([float(self.open_surface), self.thickness])):
            h.update(np.ascontiguousarray(a, dtype=np.float64).tobytes())
        self.key = h.hexdigest()

    def _load(self, source):
        import trimesh

        if isinstance(source, trimesh.Trimesh):
            m = source.copy()
            h = hashlib.sha256(np.ascontiguousarray(m.vertices, dtype=np.float64).tobytes())
            h.update(np.ascontiguousarray(m.faces, dtype=np.int64).tobytes())
            digest = h.hexdigest()
        else:
            path = Path(source)
            if not path.is_file():
                raise GeometryError(f"cannot load mesh {str(path)!r}: no such file")
            try:
                digest = hashlib.sha256(path.read_bytes()).hexdigest()
                m = trimesh.load(str(path), force="mesh")
            except GeometryError:
                raise
            except Exception as e:  # trimesh raises many kinds for bad files
                raise GeometryError(f"cannot load mesh {str(path)!r}: {type(e).__name__}: {e}") from None
        if not isinstance(m, trimesh.Trimesh) or len(getattr(m, "faces", ())) == 0:
            raise GeometryError(f"cannot load mesh {self.name!r}: it holds no triangles (not a mesh file, "
                                f"or an unsupported format; OBJ, STL and PLY work)")
        if not np.all(np.isfinite(m.vertices)):
            raise GeometryError(f"cannot load mesh {self.name!r}: it has non-finite vertex coordinates")
        m.merge_vertices()  # STL-style triangle soups share no vertices until merged
        return m, digest

    # -- the field
    def distance(self, points) -> np.ndarray:
        import trimesh

        p = _points(points)
        out = np.empty(len(p))
        for s in range(0, len(p), 50000):
            q = p[s:s + 50000]
            _, d, _ = trimesh.proximity.closest_point(self.mesh, q)
            if self.open_surface:
                out[s:s + len(q)] = self.thickness - d
            else:
                out[s:s + len(q)] = np.where(_points_parity(q, self._V, self._F), d, -d)
        return out

    def grid_distance(self, origin, cell: float, dims, cache=True, band: float | None = None, info=None):
        """Signed distance at grid nodes (float32 (nx, ny, nz)), exact within ``band`` (default 3
        cells) of the surface; cached on disk under :func:`cache_dir` when ``cache`` is true (or a
        directory), keyed by the mesh content, placement, band and grid box."""
        origin = np.asarray(origin, dtype=np.float64)
        dims = tuple(int(d) for d in dims)
        band = 3.0 * cell if band is None else float(band)
        h = hashlib.sha256((self.key + _SDF_VERSION).encode())
        h.update(np.array([*origin, cell, *dims, band], dtype=np.float64).tobytes())
        key = h.hexdigest()[:40]
        folder = None if cache is False or cache is None else (cache_dir() if cache is True else Path(cache))
        stem = Path(self.name).stem if self.name != "<trimesh>" else "trimesh"
        path = folder / f"{stem}-{key}.npy" if folder is not None else None
        if path is not None and path.is_file():
            try:
                a = np.load(path, allow_pickle=False)
                if a.shape == dims and a.dtype == np.float32:
                    if info is not None:
                        info.append({"mesh": self.name, "cache": "hit", "path": str(path)})
                    return a
            except Exception:
                pass  # unreadable: recompute and overwrite
        t0 = time.perf_counter()
        d = _mesh_grid_sdf(self._V, self._F, origin, cell, dims, band, signed=not self.open_surface)
        if d is None:  # the surface is nowhere within the band of a node (the mesh is off the grid)
            d = self.distance(np.concatenate([_grid_nodes_x(origin, cell, dims, i) for i in range(dims[0])]))
            d = d.reshape(dims)
        elif self.open_surface:
            d = self.thickness - d
        a = np.ascontiguousarray(d, dtype=np.float32)
        status = "off"
        if path is not None:
            status = "miss" if _atomic_save(path, a) else "unwritable"
        if info is not None:
            info.append({"mesh": self.name, "cache": status, "path": str(path) if path else None,
                         "seconds": time.perf_counter() - t0})
        return a

    def bounds(self):
        lo, hi = self.mesh.bounds
        if self.open_surface:
            return lo - self.thickness, hi + self.thickness
        return np.array(lo, dtype=np.float64), np.array(hi, dtype=np.float64)

    def render_mesh(self):
        return self._V.copy(), self._F.copy()

    def planes(self):
        return []

    def sample_surface(self, spacing: float, layers: int = 1, role: str = CONTAINER, offset: float = 0.0):
        """Samples by ``trimesh.sample.sample_surface_even`` (Poisson-disk-like rejection, min
        distance ~0.85 spacing, seeded so it is repeatable), normals from the faces into the free
        space for ``role``; layers offset along the normal into the solid, then any that crossed
        to the fluid side (thin walls, concave parts) are dropped. Open surfaces: one layer on the
        sheet itself, normals = the face normals (the sheet has no solid side)."""
        import logging

        import trimesh

        spacing = _positive(spacing, "spacing")
        role = _role(role)
        layers = _layers(layers)
        count = max(1, int(math.ceil(self.mesh.area / (_HEX * spacing * spacing))))
        lg = logging.getLogger("trimesh")
        level = lg.level
        lg.setLevel(logging.ERROR)  # it warns when rejection leaves fewer than ``count`` samples
        try:
            p, fid = trimesh.sample.sample_surface_even(self.mesh, count, radius=0.85 * spacing, seed=0)
        finally:
            lg.setLevel(level)
        fn = np.asarray(self.mesh.face_normals[fid], dtype=np.float64)
        if self.open_surface:
            return np.asarray(p, dtype=np.float64), fn
        free = -fn if role == CONTAINER else fn  # face normals point out of the solid
        pts = [np.asarray(p, dtype=np.float64) - (float(offset) + k * spacing) * free for k in range(layers)]
        nrm = [free] * layers
        P, N = np.concatenate(pts), np.concatenate(nrm)
        if layers > 1 or offset > 0:
            keep = np.ones(len(P), dtype=bool)
            deep = np.arange(len(P)) >= (len(p) if offset == 0 else 0)
            d = self.distance(P[deep])
            keep[deep] = (d if role == CONTAINER else -d) <= 1e-6 * spacing
            P, N = P[keep], N[keep]
        return P, N

    def _describe(self):
        return (f"{self.name!r}, faces={len(self._F)}, open_surface={self.open_surface}"
                + (f", thickness={self.thickness}" if self.open_surface else ""))


def _affine(R, t, s):
    M = np.eye(4)
    M[:3, :3] = R * s[None, :]  # R @ diag(s)
    M[:3, 3] = t
    return M


# -- disk cache --------------------------------------------------------------------------------
def cache_dir() -> Path:
    """Where mesh SDF grids are cached: ``$ISOFLOW_CACHE/sdf`` if the variable is set (it names
    isoflow's cache root), else ``~/.cache/isoflow/sdf``."""
    root = os.environ.get("ISOFLOW_CACHE")
    base = Path(root).expanduser() if root else Path.home() / ".cache" / "isoflow"
    return base / "sdf"


def _atomic_save(path: Path, a: np.ndarray) -> bool:
    """np.save to a temp file in the same folder, then rename over ``path``; False if the
    folder cannot be written (the grid is then just not cached)."""
    tmp = None
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(prefix=path.stem + ".", suffix=".tmp", dir=path.parent)
        with os.fdopen(fd, "wb") as f:
            np.save(f, a, allow_pickle=False)
        os.replace(tmp, path)
        return True
    except OSError:
        if tmp is not None:
            try:
                os.unlink(tmp)
            except OSError:
                pass
        return False


# -- the grid -------------------------------------------------------------------------------------
@dataclass(eq=False)
class SDFGrid:
    """The free-space field ``phi`` sampled at nodes ``origin + cell * (i, j, k)``.

    ``phi`` is float32 (nx, ny, nz) (i along x, C order, as the Taichi field is indexed
    ``sdf[i, j, k]``); ``dims = (nx, ny, nz)`` node counts (each >= 2); the grid box is
    ``[origin, origin + cell * (dims - 1)]``. Section 6.1.1: the distance function and the
    normals are precomputed and interpolated during the simulation.

    Accuracy: for primitives the node values are the exact distance rounded to float32. Between
    nodes the trilinear interpolant reproduces any linear field exactly (flat walls away from
    edges: error 0), is within ``~cell^2 / (8 R)`` of the field of a curved surface of radius
    ``R``, and, being a convex combination of node values of a 1-Lipschitz field, is never off
    by more than ``sqrt(3)/2 * cell``. The larger errors sit on kinks of phi: ridges (the medial
    axis, far from walls) and concave corners. Measured on a jar with three colliders at
    cell 0.1: within one cell of a wall the median error is 0, the 99th percentile 0.13 cell and
    the maximum 0.37 cell (at the jar's floor/wall corners); the worst anywhere 0.56 cell (a ridge).
    For meshes the node values are exact within the band (see :class:`Mesh`).
    """
    phi: np.ndarray
    origin: np.ndarray
    cell: float
    info: dict = field(default_factory=dict)

    def __post_init__(self):
        self.phi = np.ascontiguousarray(self.phi, dtype=np.float32)
        self.origin = np.asarray(self.origin, dtype=np.float64)
        self.cell = float(self.cell)
        if self.phi.ndim != 3 or min(self.phi.shape) < 2:
            raise GeometryError(f"an SDF grid needs at least 2 nodes per axis, got {self.phi.shape}")

    @property
    def dims(self) -> tuple:
        return tuple(int(d) for d in self.phi.shape)

    @property
    def lo(self) -> np.ndarray:
        return self.origin.copy()

    @property
    def hi(self) -> np.ndarray:
        return self.origin + self.cell * (np.asarray(self.dims) - 1)

    def nodes(self) -> np.ndarray:
        """All node positions, (nx * ny * nz, 3) in the C order of ``phi``."""
        return np.concatenate([_grid_nodes_x(self.origin, self.cell, self.dims, i) for i in range(self.dims[0])])

    def values(self, points) -> np.ndarray:
        """phi at the points, exactly as the lead's Taichi kernel computes it (up to float32):
        clamp to the grid box, trilinear on the nodes, and where the clamped value is negative
        subtract the distance from the point to the box (so solid outside the grid keeps
        getting deeper)."""
        x = _points(points)
        dims = np.asarray(self.dims)
        lo, hi = self.origin, self.hi
        xc = np.clip(x, lo, hi)
        f = (xc - lo) / self.cell
        base = np.clip(np.floor(f).astype(np.int64), 0, dims - 2)
        t = f - base
        i, j, k = base[:, 0], base[:, 1], base[:, 2]
        tx, ty, tz = t[:, 0], t[:, 1], t[:, 2]
        g = self.phi
        v = np.zeros(len(x))
        for dx in (0, 1):
            wx = tx if dx else 1.0 - tx
            for dy in (0, 1):
                wy = ty if dy else 1.0 - ty
                for dz in (0, 1):
                    wz = tz if dz else 1.0 - tz
                    v += wx * wy * wz * g[i + dx, j + dy, k + dz]
        out = np.linalg.norm(x - xc, axis=1)
        return np.where(v < 0.0, v - out, v)

    def sample(self, points):
        """``(phi, normal)`` at the points: :meth:`values`, and the unit normal from central
        differences of that interpolant with step ``cell / 2`` (as the kernel's ``sdf_normal``;
        (0, 1, 0) where the difference vanishes). The normal points into the free space."""
        x = _points(points)
        e = 0.5 * self.cell
        g = np.empty_like(x)
        for d in range(3):
            off = np.zeros(3)
            off[d] = e
            g[:, d] = self.values(x + off) - self.values(x - off)
        n = np.linalg.norm(g, axis=1, keepdims=True)
        ok = n[:, 0] > 1e-12
        normal = np.tile([0.0, 1.0, 0.0], (len(x), 1))
        normal[ok] = g[ok] / n[ok]
        return self.values(x), normal

    def inside(self, points, tolerance: float = 0.0) -> np.ndarray:
        return self.values(points) >= -tolerance

    def leaked(self, points, tolerance: float = 0.0) -> int:
        """How many points the grid sees in solid (phi < -tolerance)."""
        return int(np.count_nonzero(self.values(points) < -tolerance))

    def save(self, path) -> None:
        np.savez(path, phi=self.phi, origin=self.origin, cell=np.float64(self.cell))

    @classmethod
    def load(cls, path) -> "SDFGrid":
        try:
            with np.load(path, allow_pickle=False) as z:
                return cls(z["phi"], z["origin"], float(z["cell"]))
        except Exception as e:
            raise GeometryError(f"cannot load SDF grid {str(path)!r}: {type(e).__name__}: {e}") from None

    def __repr__(self) -> str:
        return f"SDFGrid(dims={self.dims}, origin={self.origin.tolist()}, cell={self.cell})"


def _grid_box(lo, hi, cell: float):
    """Node counts and origin of a grid of ``cell`` covering [lo, hi], centred on it."""
    ext = np.maximum(hi - lo, 0.0)
    dims = np.maximum(2, np.ceil(ext / cell - 1e-9).astype(np.int64) + 1)
    origin = 0.5 * (lo + hi) - 0.5 * cell * (dims - 1)
    return origin, tuple(int(d) for d in dims)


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
