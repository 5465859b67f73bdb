"""Force fields: vectors on a regular grid acting on agents (ISO report section 1.1.2).

ISO's grid space "manages the distribution of vectors on an n-dimensional regular
grid [that] can serve as static or dynamic force fields and propel or slow down
agents", and one application "updates such a force field based on tracked
visitor motion". Here:

* :class:`VectorGrid` holds the vectors, on nodes ``origin + cell * (i, j, k)``
  (the convention of the boundary module's ``SDFGrid``). A 3D grid has shape
  ``(nx, ny, nz, 3)``; a 2D grid ``(nx, ny, 2 or 3)`` lies in the x-y plane and is
  extruded along z. Sampling is trilinear (bilinear in 2D), hence exact on linear
  fields; outside the grid the field is clamped to its border, zero, or repeats
  periodically (``outside``).
* static fields are built by class methods: :meth:`~VectorGrid.uniform`,
  :meth:`~VectorGrid.vortex`, :meth:`~VectorGrid.sink` (a negative strength is a
  source), :meth:`~VectorGrid.curl_noise` (divergence-free: the analytic curl of a
  random Fourier noise potential), :meth:`~VectorGrid.load` (``.npy``) and
  :meth:`~VectorGrid.from_image` (RGB as x-y vectors, or a grayscale potential whose
  gradient or 2D curl is used);
* dynamic fields change from Python between frames (:meth:`~VectorGrid.set`,
  :meth:`~VectorGrid.update`; ``draw()`` calls them), from any Taichi kernel
  (``grid.device`` is the ndarray, :func:`sample` the sampling function), or from
  agents: :class:`StirField` splats its swarm's velocities into the grid each step
  (trilinear weights, normalised by the weight sum), with decay and diffusion, so
  that tracked motion stirs the field;
* :class:`ForceField` is the behavior that makes a grid act on a swarm: as an
  acceleration ``a = strength * F(x)``, or as a target velocity with drag
  ``a = drag * (strength * F(x) - v)`` (agents are carried by the field).

A grid may drive several swarms and be stirred by others: it is an object of its
own, not a part of one behavior.
"""
import math
from typing import Callable

import numpy as np
import taichi as ti

from .. import backend
from ..errors import ParamError
from ..params import Param
from ..swarm import ACC, ND3, POS, VEL
from .base import Behavior
from ..launch import cached

vec3 = ti.math.vec3
ivec3 = ti.math.ivec3
VALS = ti.types.ndarray(dtype=vec3, ndim=3)
WGT = ti.types.ndarray(dtype=ti.f32, ndim=3)
INFO = ti.types.ndarray(dtype=ti.f32, ndim=1)

OUTSIDE = ("clamp", "zero", "repeat")
#: grid info block: origin xyz, 1/cell xyz, dims xyz, outside mode
I_ORIGIN, I_INV, I_DIMS, I_MODE, I_LEN = 0, 3, 6, 9, 12


@ti.func
def _corners(info: ti.template(), x: vec3, ox: ti.f32, oy: ti.f32, oz: ti.f32):
    """Base node, next node and weights along each axis for position x (the grid shifted by o)."""
    i0 = ivec3(0)
    i1 = ivec3(0)
    t = vec3(0.0)
    inside = 1
    mode = ti.cast(info[I_MODE], ti.i32)
    o = vec3(ox, oy, oz)
    for d in ti.static(range(3)):
        n = ti.cast(info[I_DIMS + d], ti.i32)
        if n > 1:
            f = (x[d] - info[I_ORIGIN + d] - o[d]) * info[I_INV + d]
            if mode == 2:  # repeat: period n cells, node n is node 0
                fl = ti.floor(f)
                t[d] = f - fl
                k = ti.cast(fl, ti.i32) % n
                if k < 0:
                    k += n
                i0[d] = k
                i1[d] = (k + 1) % n
            else:
                if mode == 1 and not (0.0 <= f <= n - 1.0):
                    inside = 0
                fc = ti.min(ti.max(f, 0.0), n - 1.0)  # NaN-safe enough: clamps into the grid
                k = ti.min(ti.cast(ti.floor(fc), ti.i32), n - 2)
                k = ti.max(k, 0)
                i0[d] = k
                i1[d] = k + 1
                t[d] = fc - k
    return i0, i1, t, inside


@ti.func
def sample(vals: ti.template(), info: ti.template(), x: vec3, ox: ti.f32, oy: ti.f32, oz: ti.f32) -> vec3:
    """Trilinear sample of grid ``vals`` (described by ``info``) at ``x``, the grid shifted by o."""
    i0, i1, t, inside = _corners(info, x, ox, oy, oz)
    v = vec3(0.0)
    if inside:
        for dx, dy, dz in ti.static(ti.ndrange(2, 2, 2)):
            w = (t[0] if dx else 1.0 - t[0]) * (t[1] if dy else 1.0 - t[1]) * (t[2] if dz else 1.0 - t[2])
            ix = i1[0] if dx else i0[0]
            iy = i1[1] if dy else i0[1]
            iz = i1[2] if dz else i0[2]
            v += w * vals[ix, iy, iz]
    return v


@cached
@ti.kernel
def _field_force(f3: ND3, n: ti.i32, vals: VALS, info: INFO, mode: ti.i32, strength: ti.f32, drag: ti.f32,
                 ox: ti.f32, oy: ti.f32, oz: ti.f32, serial: ti.template()):
    ti.loop_config(serialize=serial)
    for i in range(n):
        F = strength * sample(vals, info, f3[POS, i], ox, oy, oz)
        if mode == 0:
            f3[ACC, i] += F
        else:
            f3[ACC, i] += drag * (F - f3[VEL, i])


@cached
@ti.kernel
def _sample_points(pts: ti.types.ndarray(dtype=vec3, ndim=1), out: ti.types.ndarray(dtype=vec3, ndim=1),
                   vals: VALS, info: INFO):
    for i in range(pts.shape[0]):
        out[i] = sample(vals, info, pts[i], 0.0, 0.0, 0.0)


# -- splatting agents into a grid ----------------------------------------------------------
@cached
@ti.kernel
def _clear(num: VALS, wsum: WGT):
    for I in ti.grouped(wsum):
        num[I] = vec3(0.0)
        wsum[I] = 0.0


@cached
@ti.kernel
def _splat(f3: ND3, n: ti.i32, num: VALS, wsum: WGT, info: INFO, serial: ti.template()):
    ti.loop_config(serialize=serial)
    for i in range(n):
        i0, i1, t, inside = _corners(info, f3[POS, i], 0.0, 0.0, 0.0)
        if inside:
            v = f3[VEL, i]
            for dx, dy, dz in ti.static(ti.ndrange(2, 2, 2)):
                w = (t[0] if dx else 1.0 - t[0]) * (t[1] if dy else 1.0 - t[1]) * (t[2] if dz else 1.0 - t[2])
                if w > 0.0:
                    ix = i1[0] if dx else i0[0]
                    iy = i1[1] if dy else i0[1]
                    iz = i1[2] if dz else i0[2]
                    ti.atomic_add(num[ix, iy, iz], w * v)
                    ti.atomic_add(wsum[ix, iy, iz], w)


@cached
@ti.kernel
def _blend(vals: VALS, num: VALS, wsum: WGT, keep: ti.f32, follow: ti.f32):
    """vals = keep * vals, then toward the splatted mean velocity by follow * coverage;
    clears the splat buffers for the next step."""
    for I in ti.grouped(wsum):
        f = vals[I] * keep
        w = wsum[I]
        if w > 0.0:
            c = follow * ti.min(w, 1.0)
            f += c * (num[I] / w - f)
            num[I] = vec3(0.0)
            wsum[I] = 0.0
        vals[I] = f


@cached
@ti.kernel
def _diffuse(src: VALS, dst: VALS, k: ti.f32, repeat: ti.i32):
    """dst = src + k * (sum of neighbours - count * src): explicit diffusion, walls or periodic."""
    nx, ny, nz = src.shape[0], src.shape[1], src.shape[2]
    for i, j, l in ti.ndrange(nx, ny, nz):
        c = src[i, j, l]
        acc = vec3(0.0)
        for d in ti.static(range(3)):
            nd = nx if d == 0 else (ny if d == 1 else nz)
            if nd > 1:
                for s in ti.static((-1, 1)):
                    q = ivec3(i, j, l)
                    q[d] += s
                    ok = True
                    if q[d] < 0 or q[d] >= nd:
                        if repeat:
                            q[d] = (q[d] + nd) % nd
                        else:
                            ok = False
                    if ok:
                        acc += src[q[0], q[1], q[2]] - c
        dst[i, j, l] = c + k * acc


def _vec3_list(v, what: str) -> tuple[float, float, float]:
    a = np.asarray(v, np.float64).reshape(-1)
    if a.size == 2:          # a 2D grid's x-y origin: z = 0
        a = np.append(a, 0.0)
    if a.size not in (1, 3):
        raise ParamError(f"{what} = {v!r}: expected 3 numbers (or 2 for a 2D grid's x, y)")
    a = np.broadcast_to(a, (3,))
    if not np.all(np.isfinite(a)):
        raise ParamError(f"{what} = {v!r} must be finite")
    return tuple(float(x) for x in a)


class VectorGrid:
    """Vectors on the nodes ``origin + cell * (i, j, k)`` of a regular grid.

    Args:
        values: ``(nx, ny, nz, 3)`` (3D) or ``(nx, ny, 2|3)`` (2D, x-y plane, extruded in z).
        origin: position of node (0, 0, 0).
        cell: node spacing (a number or one per axis).
        outside: ``clamp`` (border value), ``zero``, or ``repeat`` (period dims * cell).
    """

    def __init__(self, values, origin=(0.0, 0.0, 0.0), cell=1.0, outside: str = "clamp"):
        if outside not in OUTSIDE:
            raise ParamError(f"outside = {outside!r}; expected one of {', '.join(OUTSIDE)}")
        self.outside = outside
        self.origin = _vec3_list(origin, "origin")
        self.cell = _vec3_list(cell, "cell")
        if min(self.cell) <= 0:
            raise ParamError(f"cell = {cell!r} must be > 0")
        self.device = None
        self.info = ti.ndarray(ti.f32, I_LEN)
        self._stale = False       # device newer than host (a kernel wrote)
        self._nodes = None
        self._host = None
        self.set(values)

    # -- values ----------------------------------------------------------------
    @staticmethod
    def _as3d(values) -> np.ndarray:
        a = np.asarray(values, np.float32)
        if a.ndim == 3 and a.shape[-1] in (2, 3):
            if a.shape[-1] == 2:
                a = np.concatenate([a, np.zeros(a.shape[:2] + (1,), np.float32)], -1)
            a = a[:, :, None, :]
        if a.ndim != 4 or a.shape[-1] != 3:
            raise ParamError(f"field values must have shape (nx, ny, nz, 3) or (nx, ny, 2|3), got {np.shape(values)}")
        if not np.all(np.isfinite(a)):
            raise ParamError("field values contain NaN or infinity")
        return np.ascontiguousarray(a)

    @property
    def dims(self) -> tuple[int, int, int]:
        return tuple(int(d) for d in self._host.shape[:3])

    @property
    def is_2d(self) -> bool:
        return self.dims[2] == 1

    @property
    def values(self) -> np.ndarray:
        """The vectors as a numpy array (nx, ny, nz, 3) (read back if a kernel wrote them)."""
        if self._stale:
            self._host = self.device.to_numpy()
            self._stale = False
        return self._host

    def set(self, values) -> None:
        """Replace the vectors (any grid shape: the grid is re-allocated if it changes)."""
        a = self._as3d(values)
        if self.device is None or tuple(self.device.shape) != a.shape[:3]:
            self.device = ti.Vector.ndarray(3, ti.f32, a.shape[:3])
            self._nodes = None
        self._host = a.copy()
        self.device.from_numpy(self._host)
        self._stale = False
        self._write_info()

    def update(self, fn: Callable[[np.ndarray], "np.ndarray | None"]) -> None:
        """Change the vectors from Python (e.g. in ``draw()``): ``fn(values)`` edits the
        (nx, ny, nz, 3) array in place or returns a new one; :attr:`nodes` gives positions."""
        v = self.values.copy()
        out = fn(v)
        self.set(v if out is None else out)

    def mark_device_written(self) -> None:
        """Tell the grid that a kernel wrote ``device`` (the host copy is re-read when needed)."""
        self._stale = True

    def move(self, origin) -> None:
        self.origin = _vec3_list(origin, "origin")
        self._write_info()

    def _write_info(self) -> None:
        d = self.dims
        info = np.zeros(I_LEN, np.float32)
        info[I_ORIGIN:I_ORIGIN + 3] = self.origin
        info[I_INV:I_INV + 3] = [1.0 / c for c in self.cell]
        info[I_DIMS:I_DIMS + 3] = d
        info[I_MODE] = OUTSIDE.index(self.outside)
        self.info.from_numpy(info)

    @property
    def nodes(self) -> np.ndarray:
        """Node positions (nx, ny, nz, 3) (z = origin z for a 2D grid)."""
        if self._nodes is None:
            self._nodes = node_positions(self.origin, self.cell, self.dims)
        return self._nodes

    def bounds(self):
        d = self.dims
        lo = np.asarray(self.origin)
        return lo, lo + np.asarray(self.cell) * (np.asarray(d) - 1)

    def sample(self, points) -> np.ndarray:
        """The field at ``points`` (N, 3), sampled by the same kernel function agents use."""
        p = np.ascontiguousarray(np.asarray(points, np.float32).reshape(-1, 3))
        pts = ti.Vector.ndarray(3, ti.f32, max(len(p), 1))
        out = ti.Vector.ndarray(3, ti.f32, max(len(p), 1))
        if len(p):
            pts.from_numpy(p)
            _sample_points(pts, out, self.device, self.info)
        return out.to_numpy()[:len(p)]

    # -- static fields ---------------------------------------------------------
    @classmethod
    def _box(cls, lo, hi, cell, plane: bool):
        lo = np.asarray(_vec3_list(lo, "lo"))
        hi = np.asarray(_vec3_list(hi, "hi"))
        if np.any(hi[:2] <= lo[:2]) or (not plane and hi[2] <= lo[2]):
            raise ParamError(f"field box {tuple(lo)}..{tuple(hi)} must have hi > lo")
        dims = [max(int(round((hi[d] - lo[d]) / cell)) + 1, 2) for d in range(3)]
        if plane:
            dims[2] = 1
        cells = [(hi[d] - lo[d]) / (dims[d] - 1) if dims[d] > 1 else cell for d in range(3)]
        return lo, tuple(cells), tuple(dims), node_positions(lo, cells, dims)

    @classmethod
    def uniform(cls, vector=(1.0, 0.0, 0.0), lo=(-1, -1, -1), hi=(1, 1, 1)) -> "VectorGrid":
        """The same vector everywhere (a 2 x 2 x 2 grid, clamped)."""
        v = np.broadcast_to(np.asarray(vector, np.float32), (2, 2, 2, 3))
        lo = np.asarray(lo, float)
        return cls(v, lo, np.maximum(np.asarray(hi, float) - lo, 1e-6))

    @classmethod
    def vortex(cls, center=(0.0, 0.0, 0.0), axis=(0.0, 1.0, 0.0), strength=1.0, core=0.2, pull=0.0,
               lo=(-1, -1, -1), hi=(1, 1, 1), cell=0.05, plane=False) -> "VectorGrid":
        """Swirl around an axis: speed ``strength * r / (r^2 + core^2)`` at distance r from it
        (solid rotation inside the core, ~1/r outside), plus ``pull`` toward the axis (spirals)."""
        lo, cells, dims, X = cls._box(lo, hi, cell, plane)
        a = np.asarray(axis, float)
        a /= np.linalg.norm(a)
        r = X - np.asarray(center, float)
        rp = r - (r @ a)[..., None] * a
        d2 = (rp * rp).sum(-1)[..., None] + core * core
        v = strength * np.cross(a, rp) / d2 - pull * rp / d2
        return cls(v, lo, cells)

    @classmethod
    def sink(cls, center=(0.0, 0.0, 0.0), strength=1.0, core=0.2, lo=(-1, -1, -1), hi=(1, 1, 1), cell=0.05,
             plane=False) -> "VectorGrid":
        """Radial pull toward ``center``: ``-strength * r / (|r|^2 + core^2)``; negative strength: a source."""
        lo, cells, dims, X = cls._box(lo, hi, cell, plane)
        r = X - np.asarray(center, float)
        if plane:
            r[..., 2] = 0.0
        v = -strength * r / ((r * r).sum(-1)[..., None] + core * core)
        return cls(v, lo, cells)

    @classmethod
    def curl_noise(cls, lo=(-1, -1, -1), hi=(1, 1, 1), cell=0.05, scale=0.5, octaves=2, amplitude=1.0,
                   seed=0, plane=False, modes=24, outside="clamp") -> "VectorGrid":
        """Divergence-free noise: the curl of a random smooth potential (Bridson et al. 2007).

        The potential is a sum of ``modes`` random Fourier modes per octave with wavelengths
        around ``scale`` (halved each octave, amplitude halved); its curl is taken
        analytically, so the node values are exactly divergence-free up to the grid's
        interpolation. 3D: a vector potential psi, v = curl psi. ``plane``: a scalar
        potential in x-y, v = (d psi/dy, -d psi/dx, 0). The field is scaled to RMS speed
        ``amplitude``. With ``outside='repeat'`` the wave vectors are snapped to the box's
        harmonics, so the field tiles without seams.
        """
        lo, cells, dims, X = cls._box(lo, hi, cell, plane)
        rs = np.random.default_rng(seed)
        v = np.zeros(X.shape, np.float64)
        period = np.asarray(cells) * np.asarray(dims)
        for o in range(octaves):
            kmag = 2 * np.pi / (scale * 0.5 ** o)
            amp = 0.5 ** o
            for _ in range(modes):
                k = rs.normal(size=3)
                if plane:
                    k[2] = 0.0
                k *= kmag / np.linalg.norm(k)
                if outside == "repeat":
                    for d in range(3 if not plane else 2):
                        k[d] = 2 * np.pi * np.round(k[d] * period[d] / (2 * np.pi)) / period[d]
                    if not np.any(k):
                        continue
                ph = rs.uniform(0, 2 * np.pi, 3)
                A = rs.normal(size=3) * amp / kmag
                arg = X @ k
                if plane:
                    c = np.cos(arg + ph[0]) * A[0]
                    v[..., 0] += c * k[1]
                    v[..., 1] -= c * k[0]
                else:
                    # psi_c = A_c sin(k.x + ph_c): (curl psi)_i = eps_ijc k_j A_c cos(k.x + ph_c)
                    c = np.cos(arg[..., None] + ph) * A            # (..., 3) per component c
                    v[..., 0] += k[1] * c[..., 2] - k[2] * c[..., 1]
                    v[..., 1] += k[2] * c[..., 0] - k[0] * c[..., 2]
                    v[..., 2] += k[0] * c[..., 1] - k[1] * c[..., 0]
        rms = np.sqrt((v * v).sum(-1).mean())
        if rms > 0:
            v *= amplitude / rms
        return cls(v, lo, cells, outside=outside)

    @classmethod
    def load(cls, path, origin=(0.0, 0.0, 0.0), cell=1.0, outside="clamp") -> "VectorGrid":
        """A field saved with ``numpy.save``: (nx, ny, nz, 3), or (nx, ny, 2|3) for the x-y plane."""
        return cls(np.load(path), origin, cell, outside)

    def save(self, path) -> None:
        np.save(path, self.values)

    @classmethod
    def from_image(cls, image, lo=(-1.0, -1.0, 0.0), hi=(1.0, 1.0, 0.0), mode="rgb", scale=1.0,
                   outside="clamp") -> "VectorGrid":
        """A 2D field (x-y plane) from an image file or array (H, W[, C]) mapped onto lo..hi.

        The image's top row is at ``hi`` y (images are stored top-down). Modes:

        * ``rgb``: red and green in [0, 1] are the x and y components, 0.5 meaning zero:
          ``v = scale * (2 r - 1, 2 g - 1)`` (the usual flow-map encoding);
        * ``gradient``: the brightness b (mean of the channels, in [0, 1]) is a potential;
          ``v = scale * grad b``: agents are pushed toward bright regions;
        * ``curl``: ``v = scale * (db/dy, -db/dx)``: agents flow along the brightness
          contours (divergence-free, swirling around bright spots clockwise).
        """
        if mode not in ("rgb", "gradient", "curl"):
            raise ParamError(f"from_image mode = {mode!r}; expected rgb, gradient or curl")
        if isinstance(image, np.ndarray):
            img = image
        else:
            import imageio.v3 as iio
            img = iio.imread(image)
        raw = np.asarray(img)
        img = raw.astype(np.float64)
        if np.issubdtype(raw.dtype, np.integer):
            img /= float(np.iinfo(raw.dtype).max)
        if img.ndim == 2:
            img = img[..., None]
        img = img[::-1].transpose(1, 0, 2)          # (W, H, C): index [x, y], y up
        nx, ny = img.shape[:2]
        lo = np.asarray(_vec3_list(lo, "lo"))
        hi = np.asarray(_vec3_list(hi, "hi"))
        cells = ((hi[0] - lo[0]) / max(nx - 1, 1), (hi[1] - lo[1]) / max(ny - 1, 1), 1.0)
        v = np.zeros((nx, ny, 3))
        if mode == "rgb":
            if img.shape[2] < 2:
                raise ParamError("from_image mode 'rgb' needs an image with at least two channels")
            v[..., 0] = scale * (2 * img[..., 0] - 1)
            v[..., 1] = scale * (2 * img[..., 1] - 1)
        else:
            b = img[..., :3].mean(-1)
            gx, gy = np.gradient(b, cells[0], cells[1])
            if mode == "gradient":
                v[..., 0], v[..., 1] = scale * gx, scale * gy
            else:
                v[..., 0], v[..., 1] = scale * gy, -scale * gx
        return cls(v, (lo[0], lo[1], lo[2]), cells, outside)


def node_positions(origin, cell, dims) -> np.ndarray:
    cell = np.broadcast_to(np.asarray(cell, float), (3,))
    axes = [origin[d] + cell[d] * np.arange(dims[d]) for d in range(3)]
    return np.stack(np.meshgrid(*axes, indexing="ij"), -1)


def _as_grid(grid, **kw) -> VectorGrid:
    if isinstance(grid, VectorGrid):
        return grid
    if grid is None:
        return VectorGrid.uniform((0.0, 0.0, 0.0))
    return VectorGrid(grid, **kw)


class ForceField(Behavior):
    """A vector grid acting on the swarm: acceleration ``strength * F(x)``, or carrying
    the agents at the target velocity ``strength * F(x)`` with ``drag``.

    ``ForceField(grid)`` with a :class:`VectorGrid` (or a numpy array and ``origin=``,
    ``cell=``); ``field.grid.set(...)`` / ``field.grid.update(fn)`` change it live.
    """

    default_name = "field"
    reads = ("pos", "vel")
    writes = ("acc",)
    mode = Param("acceleration", choices=("acceleration", "velocity"),
                 doc="acceleration: a = strength F(x); velocity: a = drag (strength F(x) - v)")
    strength = Param(1.0, min=-1e6, max=1e6, doc="multiplies the field (units/s^2 or units/s per field unit)")
    drag = Param(2.0, min=0.0, max=1e6, doc="velocity mode: how fast agents take the field's velocity (1/s)")
    offset = Param((0.0, 0.0, 0.0), doc="moves the field (live, no re-upload): samples at x - offset")

    def __init__(self, grid=None, name=None, enabled=True, *, origin=(0.0, 0.0, 0.0), cell=1.0,
                 outside="clamp", **params):
        super().__init__(name, enabled, **params)
        self.grid = _as_grid(grid, origin=origin, cell=cell, outside=outside)

    def dt_limit(self, vmax, amax):
        if self.mode == "velocity" and self.drag > 0:
            return 1.0 / self.drag
        return math.inf

    def apply(self, dt):
        s = self.swarm
        if not s.n or self.strength == 0.0:
            return
        g = self.grid
        _field_force(s.f3, s.n, g.device, g.info, 0 if self.mode == "acceleration" else 1, self.strength,
                     self.drag, *self.offset, backend.serial(s.n))


class StirField(Behavior):
    """The swarm's motion stirs a :class:`VectorGrid` (ISO report 1.1.2: "a force field based on
    tracked visitor motion").

    Every step, after the integrator: each agent splats its velocity onto the 8 nodes
    around it with trilinear weights; each node's splatted mean velocity (weighted sum /
    weight sum) pulls the node's vector toward it at ``stir`` (1/s), in proportion to the
    node's coverage (weight sum, capped at 1); all vectors decay at ``decay`` (1/s) and
    diffuse at ``diffusion`` (units^2/s, explicit, capped at the stable step). Agents
    outside the grid do not splat (with ``outside='repeat'`` they wrap).
    """

    default_name = "stir"
    reads = ("pos", "vel")
    writes = ()
    stir = Param(8.0, min=0.0, max=1e6, doc="how fast covered nodes take the agents' mean velocity (1/s)")
    decay = Param(0.5, min=0.0, max=1e6, doc="how fast the field fades where nothing stirs it (1/s)")
    diffusion = Param(0.01, min=0.0, max=1e6, doc="spreading of the stirred motion (units^2/s)")

    def __init__(self, grid: VectorGrid, name=None, enabled=True, **params):
        super().__init__(name, enabled, **params)
        if not isinstance(grid, VectorGrid):
            raise ParamError("StirField needs the VectorGrid it stirs (the one a ForceField samples)")
        self.grid = grid
        self._num = self._wsum = self._tmp = None

    def _buffers(self):
        shape = self.grid.dims
        if self._wsum is None or tuple(self._wsum.shape) != shape:
            self._num = ti.Vector.ndarray(3, ti.f32, shape)
            self._tmp = ti.Vector.ndarray(3, ti.f32, shape)
            self._wsum = ti.ndarray(ti.f32, shape)
            _clear(self._num, self._wsum)     # then _blend clears what it used
        return self._num, self._wsum, self._tmp

    def after_step(self, dt):
        s = self.swarm
        g = self.grid
        num, wsum, tmp = self._buffers()
        if s.n:
            # atomics: serial on the CPU keeps the sums bit-reproducible
            _splat(s.f3, s.n, num, wsum, g.info, backend.on_cpu())
        _blend(g.device, num, wsum, math.exp(-self.decay * dt), 1.0 - math.exp(-self.stir * dt))
        if self.diffusion > 0:
            h2 = min(c * c for c, d in zip(g.cell, g.dims) if d > 1)
            ndim = sum(1 for d in g.dims if d > 1)
            k = min(self.diffusion * dt / h2, 0.9 / (2 * ndim))
            _diffuse(g.device, tmp, k, 1 if g.outside == "repeat" else 0)
            g.device, self._tmp = tmp, g.device      # ping-pong: samplers read grid.device each step
        g.mark_device_written()


def divergence(values: np.ndarray, cell) -> np.ndarray:
    """Central-difference divergence of node values (nx, ny, nz, 3) at interior nodes."""
    cell = np.broadcast_to(np.asarray(cell, float), (3,))
    div = 0.0
    sl = [slice(1, -1) if values.shape[d] > 2 else slice(None) for d in range(3)]
    for d in range(3):
        if values.shape[d] < 3:
            continue
        lo = [s for s in sl]
        hi = [s for s in sl]
        lo[d] = slice(0, -2)
        hi[d] = slice(2, None)
        div = div + (values[tuple(hi) + (d,)] - values[tuple(lo) + (d,)]) / (2 * cell[d])
    return np.asarray(div)
