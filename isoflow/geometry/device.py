"""Signed distance fields on the device: the distance function of the ISO report's section 6.1.1.

A field phi is sampled on grid nodes ``origin + cell * (i, j, k)``; phi > 0 in
free space (where agents may be), < 0 in solids. Kernels interpolate it
trilinearly (:func:`sdf_value`) and take normals from its gradient
(:func:`sdf_normal`), as the ISO report proposes: "the normal vectors of the
boundaries can be obtained by calculating the gradient vectors". The grid's
placement travels in a uniform block (:func:`sdf_info`, 8 floats written by
:func:`sdf_info_values`), the values in an ndarray (:class:`DistanceGrid`).
Used by the wall weight functions, Collide and the flock's avoidance.
"""
import numpy as np
import taichi as ti

from ..errors import ParamError

vec3 = ti.math.vec3
ivec3 = ti.math.ivec3

SDF3 = ti.types.ndarray(dtype=ti.f32, ndim=3)
#: a signed distance grid's placement
SDFInfo = ti.types.struct(origin=vec3, cell=ti.f32, inv_cell=ti.f32, dims=ivec3)


@ti.func
def sdf_info(u: ti.template(), at: ti.template()) -> SDFInfo:
    return SDFInfo(origin=vec3(u[at], u[at + 1], u[at + 2]), cell=u[at + 3], inv_cell=u[at + 4],
                   dims=ivec3(ti.cast(u[at + 5], ti.i32), ti.cast(u[at + 6], ti.i32),
                              ti.cast(u[at + 7], ti.i32)))


def sdf_info_values(origin, cell: float, dims) -> list[float]:
    """Host side of :func:`sdf_info` (8 floats)."""
    return [*map(float, origin), float(cell), 1.0 / float(cell), *map(float, dims)]


@ti.func
def sdf_value(sdf: ti.template(), s: ti.template(), x: vec3) -> ti.f32:
    """Trilinear interpolation of the grid ``sdf`` at ``x`` (clamped; beyond the grid a
    negative value keeps decreasing with the distance to the grid box)."""
    lo = s.origin
    hi = s.origin + (s.dims - 1) * s.cell
    xc = ti.math.clamp(x, lo, hi)
    f = (xc - lo) * s.inv_cell
    base = ti.min(ti.cast(ti.floor(f), ti.i32), s.dims - 2)
    base = ti.max(base, 0)
    t = f - base
    v = 0.0
    for dx, dy, dz in ti.static(ti.ndrange(2, 2, 2)):
        w = (t[0] if dx else 1.0 - t[0]) * (t[1] if dy else 1.0 - t[1]) * (t[2] if dz else 1.0 - t[2])
        v += w * sdf[base[0] + dx, base[1] + dy, base[2] + dz]
    out = (x - xc).norm()
    if v < 0.0:
        v -= out
    return v


@ti.func
def sdf_value_normal(sdf: ti.template(), s: ti.template(), x: vec3):
    """phi and the unit gradient of the trilinear interpolant at ``x`` from one cell's 8 nodes
    (7 times cheaper than :func:`sdf_value` plus :func:`sdf_normal`; the gradient is exact on
    flat walls and piecewise constant across cells near corners)."""
    lo = s.origin
    hi = s.origin + (s.dims - 1) * s.cell
    xc = ti.math.clamp(x, lo, hi)
    f = (xc - lo) * s.inv_cell
    base = ti.max(ti.min(ti.cast(ti.floor(f), ti.i32), s.dims - 2), 0)
    t = f - base
    v = 0.0
    g = vec3(0.0)
    for dx, dy, dz in ti.static(ti.ndrange(2, 2, 2)):
        wx = t[0] if dx else 1.0 - t[0]
        wy = t[1] if dy else 1.0 - t[1]
        wz = t[2] if dz else 1.0 - t[2]
        val = sdf[base[0] + dx, base[1] + dy, base[2] + dz]
        v += wx * wy * wz * val
        g += vec3((1.0 if dx else -1.0) * wy * wz, (1.0 if dy else -1.0) * wx * wz,
                  (1.0 if dz else -1.0) * wx * wy) * val
    out = (x - xc).norm()
    if v < 0.0:
        v -= out
    n = vec3(0.0, 1.0, 0.0)
    ln = g.norm()
    if ln > 1e-12:
        n = g / ln
    return v, n


@ti.func
def sdf_direction(sdf: ti.template(), s: ti.template(), x: vec3, e: ti.f32) -> vec3:
    """Unit gradient of the distance field by central differences of half-width ``e``
    (wider than a cell: smooth across corners and the medial axis); +y where it vanishes."""
    g = vec3(0.0)
    for d in ti.static(range(3)):
        off = vec3(0.0)
        off[d] = e
        g[d] = sdf_value(sdf, s, x + off) - sdf_value(sdf, s, x - off)
    n = vec3(0.0, 1.0, 0.0)
    ln = g.norm()
    if ln > 1e-12:
        n = g / ln
    return n


@ti.func
def sdf_normal(sdf: ti.template(), s: ti.template(), x: vec3) -> vec3:
    """The wall normal at ``x``: the field's unit gradient at half a cell (points into free space)."""
    return sdf_direction(sdf, s, x, 0.5 * s.cell)


class DistanceGrid:
    """A signed distance field on grid nodes ``origin + cell * (i, j, k)``, positive in free space.

    Build it from a numpy ``phi`` (nx, ny, nz), from an ``SDFGrid`` (anything with
    ``phi``, ``origin``, ``cell``), or from a shape / Boundaries (anything with
    ``sdf_grid(cell, margin)`` or ``distance(points)``) with :meth:`of`.
    """

    def __init__(self, phi, origin, cell: float):
        phi = np.ascontiguousarray(phi, dtype=np.float32)
        if phi.ndim != 3 or min(phi.shape) < 2:
            raise ParamError(f"distance grid: phi must be a 3D array with at least 2 nodes per axis, "
                             f"got shape {phi.shape}")
        if not cell > 0:
            raise ParamError(f"distance grid: cell = {cell} must be > 0")
        self.phi = phi
        self.origin = tuple(float(v) for v in np.asarray(origin, np.float64).reshape(3))
        self.cell = float(cell)
        self.dims = phi.shape
        self.device = ti.ndarray(ti.f32, phi.shape)
        self.device.from_numpy(phi)

    @classmethod
    def of(cls, obj, cell: float | None = None, bounds=None, margin: float = 0.1) -> "DistanceGrid":
        """A distance grid from ``(phi, origin, cell)``, an SDFGrid, a Boundaries (``sdf_grid``)
        or a shape (``distance(points)``, ``bounds()``); shapes are sampled on a grid of
        ``cell`` (default: 1/64 of their largest extent) over their bounds plus ``margin``."""
        if isinstance(obj, DistanceGrid):
            return obj
        if isinstance(obj, (tuple, list)) and len(obj) == 3:
            return cls(*obj)
        if hasattr(obj, "phi") and hasattr(obj, "origin") and hasattr(obj, "cell"):
            return cls(obj.phi, obj.origin, obj.cell)
        if not hasattr(obj, "distance"):
            raise ParamError(f"{obj!r} is not a distance field: give (phi, origin, cell), an SDFGrid or a shape")
        if bounds is None:
            if not hasattr(obj, "bounds"):
                raise ParamError("a shape with distance(points) but no bounds() needs bounds=(lo, hi)")
            bounds = obj.bounds()
        lo = np.asarray(bounds[0], np.float64)
        hi = np.asarray(bounds[1], np.float64)
        if cell is None:
            cell = float(np.max(hi - lo)) / 64.0
        if hasattr(obj, "sdf_grid"):
            grid = obj.sdf_grid(cell, margin=margin, bounds=(lo, hi))
            return cls(grid.phi, grid.origin, grid.cell)
        lo, hi = lo - margin, hi + margin
        dims = np.maximum(np.ceil((hi - lo) / cell).astype(int) + 1, 2)
        axes = [lo[d] + cell * np.arange(dims[d]) for d in range(3)]
        pts = np.stack(np.meshgrid(*axes, indexing="ij"), -1).reshape(-1, 3)
        phi = np.asarray(obj.distance(pts), np.float32).reshape(tuple(dims))
        return cls(phi, lo, cell)

    def info(self) -> list[float]:
        return sdf_info_values(self.origin, self.cell, self.dims)
