"""Shapes: the primitives' exact signed distances, planar walls, surface samples; the conventions.

This is the layer the three boundary methods of the ISO report stand on: virtual
particles of type I sampled on the walls (section 2.1.3), mirror particles of
type II reflected in planar walls (sections 2.1.3 and 4.1.3: up to 3 mirrors per
agent in a corner), and Harada's wall weight functions, which look up a
precomputed *distance function* and take the wall normals from its gradient
(section 6.1.1). The ISO report's jar (appendix 7.1.1: ``JarLength = 6``,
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

Example (the ISO report's jar with a ball in it, for the three boundary methods)::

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
import math
from dataclasses import dataclass

import numpy as np

from ..errors import GeometryError

__all__ = ["Shape", "Box", "Jar", "Cylinder", "Sphere", "Bowl", "Plane", "Wall", "rotation_matrix"]

CONTAINER = "container"
COLLIDER = "collider"
_ROLES = (CONTAINER, COLLIDER)

#: hexagonal packing: area per point for nearest-neighbour distance s is (sqrt(3)/2) s^2
_HEX = math.sqrt(3.0) / 2.0
_GOLDEN = math.pi * (3.0 - math.sqrt(5.0))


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
    """The ISO report's open-top jar (appendix 7.1.1): a floor of side ``length`` (a number, or
    ``(length_x, length_z)`` for a rectangular floor) at ``y = corner.y``, spanning
    ``corner.x .. corner.x + length_x`` and ``corner.z .. corner.z + length_z``, with walls of
    ``height``. ``Jar(6, 3)`` is the ISO report's jar (``JarLength 6, JarHeight 3,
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
