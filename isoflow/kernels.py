"""SPH smoothing kernels of Müller, Charypar & Gross 2003 (ISO report section 3.2).

* ``poly6``   eq. 13, for density (eq. 6) and other non-force quantities;
* ``spiky``   eq. 14 (Desbrun 1996), its gradient for the pressure force (eq. 8);
* ``viscosity`` eq. 15, its Laplacian 45/(pi h^6) (h - r) for the viscosity force (eq. 11);
* ``cubic``   the cubic B-spline (Monaghan 1992) of the implicit solvers (DFSPH, PBF), for
  density and its gradient alike.

All kernels have compact support ``h`` (the smoothing length) and are
normalised in 3D. The constant factors depend on ``h`` only and are computed
once per kernel launch (:func:`coefficients`) and passed as a struct, so that a
new smoothing length never recompiles anything.

``evaluate`` runs any of these functions on a batch of offsets; the tests use it
to check normalisation and derivatives against quadrature and finite
differences, so the formulas live here only.
"""

import math

import numpy as np
import taichi as ti

from . import backend

vec3 = ti.math.vec3

#: kernel constants for one smoothing length (a kernel argument)
Coeffs = ti.types.struct(h=ti.f32, h2=ti.f32, poly6=ti.f32, spiky=ti.f32, visc=ti.f32,
                         visc_lap=ti.f32)


def coefficient_values(h: float) -> list[float]:
    """The same constants as a list (h, h2, poly6, spiky, visc, visc_lap), for uniform blocks
    (plain Python: building a Taichi struct costs ~0.25 ms, too much for every step)."""
    h = float(h)
    return [h, h * h, 315.0 / (64.0 * math.pi * h ** 9), 15.0 / (math.pi * h ** 6),
            15.0 / (2.0 * math.pi * h ** 3), 45.0 / (math.pi * h ** 6)]


def coefficients(h: float):
    """Constants of eqs. 13-15 for smoothing length ``h``, as the kernels' struct."""
    return Coeffs(*coefficient_values(h))


@ti.func
def coeffs_from(u: ti.template(), at: ti.template()) -> Coeffs:
    """Build the struct in a kernel from a uniform block written by :func:`coefficient_values`."""
    return Coeffs(h=u[at], h2=u[at + 1], poly6=u[at + 2], spiky=u[at + 3], visc=u[at + 4],
                  visc_lap=u[at + 5])


def poly6_at_zero(h: float) -> float:
    """W_poly(0, h) = 315 / (64 pi h^3): the self-density factor (ISO report appendix: 1.5667/h^3)."""
    return 315.0 / (64.0 * math.pi * h ** 3)


# -- poly6, eq. 13 ------------------------------------------------------------
@ti.func
def poly6(r2: ti.f32, k: ti.template()) -> ti.f32:
    """W_poly(r) = 315/(64 pi h^9) (h^2 - r^2)^3, given r^2 (no square root)."""
    w = 0.0
    if r2 < k.h2:
        d = k.h2 - r2
        w = k.poly6 * d * d * d
    return w


@ti.func
def poly6_grad(r: vec3, r2: ti.f32, k: ti.template()) -> vec3:
    g = vec3(0.0)
    if r2 < k.h2:
        d = k.h2 - r2
        g = -6.0 * k.poly6 * d * d * r
    return g


@ti.func
def poly6_lap(r2: ti.f32, k: ti.template()) -> ti.f32:
    lap = 0.0
    if r2 < k.h2:
        d = k.h2 - r2
        lap = -6.0 * k.poly6 * d * (3.0 * k.h2 - 7.0 * r2)
    return lap


# -- spiky, eq. 14 ------------------------------------------------------------
@ti.func
def spiky(r_len: ti.f32, k: ti.template()) -> ti.f32:
    w = 0.0
    if r_len < k.h:
        d = k.h - r_len
        w = k.spiky * d * d * d
    return w


@ti.func
def spiky_grad(r: vec3, r_len: ti.f32, k: ti.template()) -> vec3:
    """grad W_spiky = -45/(pi h^6) (h - r)^2 r/|r|; zero at r = 0 (no direction)."""
    g = vec3(0.0)
    if 0.0 < r_len < k.h:
        d = k.h - r_len
        g = (-3.0 * k.spiky * d * d / r_len) * r
    return g


@ti.func
def spiky_lap(r_len: ti.f32, k: ti.template()) -> ti.f32:
    lap = 0.0
    if 0.0 < r_len < k.h:
        d = k.h - r_len
        lap = 6.0 * k.spiky * d - 6.0 * k.spiky * d * d / r_len
    return lap


# -- viscosity, eq. 15 --------------------------------------------------------
@ti.func
def viscosity(r_len: ti.f32, k: ti.template()) -> ti.f32:
    w = 0.0
    if 0.0 < r_len < k.h:
        q = r_len / k.h
        w = k.visc * (-0.5 * q * q * q + q * q + 0.5 / q - 1.0)
    return w


@ti.func
def viscosity_grad(r: vec3, r_len: ti.f32, k: ti.template()) -> vec3:
    g = vec3(0.0)
    if 0.0 < r_len < k.h:
        h = k.h
        g = k.visc * (-1.5 * r_len / (h * h * h) + 2.0 / (h * h) - h / (2.0 * r_len * r_len * r_len)) * r
    return g


@ti.func
def viscosity_lap(r_len: ti.f32, k: ti.template()) -> ti.f32:
    """laplacian W_viscosity = 45/(pi h^6) (h - r) (ISO report section 3.2.3)."""
    lap = 0.0
    if r_len < k.h:
        lap = k.visc_lap * (k.h - r_len)
    return lap


# -- cubic spline (Monaghan 1992), the implicit solvers' kernel ---------------
#: constants of the cubic spline: 1/h, sigma 8/(pi h^3), sigma 48/(pi h^4) (sigma: lattice scale)
Cubic = ti.types.struct(inv_h=ti.f32, w=ti.f32, g=ti.f32)


def cubic_values(h: float, scale: float = 1.0) -> list[float]:
    """Host constants of :func:`cubic` / :func:`cubic_grad` for support ``h``, times ``scale``."""
    h = float(h)
    return [1.0 / h, scale * 8.0 / (math.pi * h ** 3), scale * 48.0 / (math.pi * h ** 4)]


@ti.func
def cubic_from(u: ti.template(), at: ti.template()) -> Cubic:
    return Cubic(inv_h=u[at], w=u[at + 1], g=u[at + 2])


@ti.func
def cubic(r2: ti.f32, c: ti.template()) -> ti.f32:
    """The cubic B-spline with support h (Monaghan 1992, in the form of Bender & Koschier's
    DFSPH): 8/(pi h^3) (6 q^3 - 6 q^2 + 1) for q = r/h <= 1/2, 16/(pi h^3) (1 - q)^3 up to 1.
    Its gradient only vanishes at r = 0 and peaks at q = 1/3, so in a solver driving densities
    to rho0 agents do not pair up (poly6's gradient peaks at q = 0.45 and pairs them)."""
    q = ti.sqrt(r2) * c.inv_h
    w = 0.0
    if q <= 0.5:
        w = c.w * (6.0 * q * q * (q - 1.0) + 1.0)
    elif q < 1.0:
        t = 1.0 - q
        w = c.w * 2.0 * t * t * t
    return w


@ti.func
def cubic_grad(d: vec3, r2: ti.f32, c: ti.template()) -> vec3:
    """grad W_cubic at offset ``d`` (|d|^2 = ``r2``): 48/(pi h^4) q (3q - 2) d/r, resp.
    -48/(pi h^4) (1 - q)^2 d/r; zero at r = 0."""
    r = ti.sqrt(r2)
    q = r * c.inv_h
    g = vec3(0.0)
    if 1.0e-9 < q < 1.0:
        f = 0.0
        if q <= 0.5:
            f = q * (3.0 * q - 2.0)
        else:
            t = 1.0 - q
            f = -t * t
        g = (c.g * f / r) * d
    return g


@ti.func
def cubic_w_dw(r: ti.f32, c: ti.template()):
    """(W, dW/dr / r) of the cubic spline at distance ``r`` in one go (one square root per pair
    for the caller: grad W = (dW/dr / r) d)."""
    q = r * c.inv_h
    w, f = 0.0, 0.0
    if q <= 0.5:
        w = c.w * (6.0 * q * q * (q - 1.0) + 1.0)
        f = q * (3.0 * q - 2.0)
    elif q < 1.0:
        t = 1.0 - q
        w = c.w * 2.0 * t * t * t
        f = -t * t
    dwr = 0.0
    if r > 0.0:
        dwr = c.g * f / r
    return w, dwr


def cubic_np(r: np.ndarray, h: float) -> np.ndarray:
    """:func:`cubic` in numpy (scale 1)."""
    q = np.asarray(r, float) / h
    k = 8.0 / (math.pi * h ** 3)
    return np.where(q <= 0.5, k * (6.0 * q ** 3 - 6.0 * q ** 2 + 1.0), np.where(q < 1.0, 2.0 * k * (1.0 - q) ** 3, 0.0))


def cubic_dw_np(r: np.ndarray, h: float) -> np.ndarray:
    """dW_cubic / dr in numpy (scale 1)."""
    q = np.asarray(r, float) / h
    k = 48.0 / (math.pi * h ** 4)
    return np.where(q <= 0.5, k * q * (3.0 * q - 2.0), np.where(q < 1.0, -k * (1.0 - q) ** 2, 0.0))


def cubic_lattice_scale(spacing: float, h: float) -> float:
    """sum W_poly6 / sum W_cubic over a cubic lattice of ``spacing``: with the cubic spline times
    this, a lattice of :func:`isoflow.behaviors.fluid.block_mass` agents has exactly the rest
    density the poly6 kernel gives it (every sketch's masses are calibrated for poly6)."""
    m = int(math.ceil(h / spacing))
    ax = spacing * np.arange(-m, m + 1)
    g = np.stack(np.meshgrid(ax, ax, ax, indexing="ij"), -1).reshape(-1, 3)
    r = np.linalg.norm(g, axis=1)
    p6 = np.where(r < h, 315.0 / (64.0 * math.pi * h ** 9) * (h * h - r * r) ** 3, 0.0).sum()
    return float(p6 / cubic_np(r, h).sum())


def cubic_gradient_consistency(spacing: float, h: float) -> float:
    """C = -(1/3) sum_j V r_j . grad W over a cubic lattice for the lattice-scaled cubic spline
    (V = 1 / sum_j W): a linear pressure field's SPH gradient is C times the true one, so the
    pressure that balances a force is 1/C times the physical one (0.77 at h = 2 spacings)."""
    m = int(math.ceil(h / spacing))
    ax = spacing * np.arange(-m, m + 1)
    g = np.stack(np.meshgrid(ax, ax, ax, indexing="ij"), -1).reshape(-1, 3)
    r = np.linalg.norm(g, axis=1)
    return float(-(r * cubic_dw_np(r, h)).sum() / (3.0 * cubic_np(r, h).sum()))


# -- batch evaluation (tests, plots) -----------------------------------------
_EVAL: dict = {}


def _evaluator(name: str):
    if name in _EVAL:
        return _EVAL[name]

    @ti.kernel
    def run(r: ti.types.ndarray(dtype=vec3, ndim=1), out_w: ti.types.ndarray(dtype=ti.f32, ndim=1),
            out_g: ti.types.ndarray(dtype=vec3, ndim=1), out_l: ti.types.ndarray(dtype=ti.f32, ndim=1),
            k: Coeffs):
        for i in range(r.shape[0]):
            x = r[i]
            r2 = x.dot(x)
            rl = ti.sqrt(r2)
            if ti.static(name == "poly6"):
                out_w[i] = poly6(r2, k)
                out_g[i] = poly6_grad(x, r2, k)
                out_l[i] = poly6_lap(r2, k)
            elif ti.static(name == "spiky"):
                out_w[i] = spiky(rl, k)
                out_g[i] = spiky_grad(x, rl, k)
                out_l[i] = spiky_lap(rl, k)
            else:
                out_w[i] = viscosity(rl, k)
                out_g[i] = viscosity_grad(x, rl, k)
                out_l[i] = viscosity_lap(rl, k)

    _EVAL[name] = run
    return run


def evaluate(name: str, offsets: np.ndarray, h: float):
    """Value, gradient and Laplacian of kernel ``name`` at each offset (N, 3).

    Returns ``(w, grad, lap)`` as float32 numpy arrays.
    """
    if name not in ("poly6", "spiky", "viscosity"):
        raise ValueError(f"kernel {name!r}: expected poly6, spiky or viscosity")
    backend.ensure()
    offsets = np.ascontiguousarray(offsets, dtype=np.float32).reshape(-1, 3)
    n = len(offsets)
    r = ti.Vector.ndarray(3, ti.f32, n)
    r.from_numpy(offsets)
    w, lap = ti.ndarray(ti.f32, n), ti.ndarray(ti.f32, n)
    g = ti.Vector.ndarray(3, ti.f32, n)
    _evaluator(name)(r, w, g, lap, coefficients(h))
    return w.to_numpy(), g.to_numpy(), lap.to_numpy()
