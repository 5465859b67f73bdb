"""PBF: position based fluids, Macklin & Müller 2013 ("Position Based Fluids", SIGGRAPH).

Incompressibility as a constraint on positions, solved like position based
dynamics, so the step can be as long as a video frame (the ISO report wanted
steps up to 50 ms for real time, its section 3.3). Per agent the density
constraint (eq. 1) is ``C_i = rho_i / rho0 - 1`` with rho_i summed with the
implicit solvers' cubic kernel plus the walls' share; only compression counts (``C_i >= 0``:
a free surface is not pulled in, the s_corr term below keeps it from clumping).
One substep (algorithm 1)::

    v <- v + dt (a + g); x* <- x + dt v           (predict, with last step's forces)
    bin at x*, neighbour lists
    repeat: lambda_i = -C_i / (sum_k |grad_k C_i|^2 + eps)      (eqs. 9, 11)
            dx_i = 1/rho0 sum_j m_j (lambda_i + lambda_j + s_corr) grad W_ij
                   + lambda_i g_b / rho0                       (eqs. 12, 14)
            x* <- x* + dx
    v <- (x* - x) / dt
    vorticity confinement (eqs. 15, 16), XSPH viscosity (eq. 17)

The gradients are those of the density sum (``grad W`` of the cubic kernel,
with the walls' ``g_b``; :mod:`isoflow.behaviors.solvers.incompressible`):
``grad_i C_i = (sum_j m_j grad W_ij + g_b) / rho0`` and
``grad_j C_i = -m_j grad W_ij / rho0``. ``eps`` (the constraint force mixing of
eq. 11) is ``relaxation / h^2``, so it keeps its meaning at any scale.
s_corr (eq. 13) is ``-k (W(r) / W(dq))^n`` with k, n and dq (in units of h) as
Params (0.1, 4, 0.2 in the paper); the paper's lambda is dimensionless in units
where h ~ 1, so here s_corr is measured in lambdas of a unit compression at an
agent of the rest lattice (the same look at any scale). The iterations run until the mean
compression is below ``tolerance`` (and at least ``min_iterations``; at most
``max_iterations``: then the stats say "not converged"). Neighbours are found
once per step at x* (the paper's choice); their distances are recomputed every
iteration. The walls' eq. 18 push-back (wall weights) and the other
``after_step`` constraints act after the step, as collision response.
"""
import math

import numpy as np
import taichi as ti

from ...backend import REDUCE_BLOCK
from ...kernels import coeffs_from, cubic, cubic_dw_np, cubic_from, cubic_grad, cubic_np
from ...integrate import AMAX2, NONFINITE, VMAX2, flush_stats, reset_stats, stat_terms
from ...launch import cached
from ...params import Param
from ...uniforms import Derived, UniformLayout
from ...space import GridND, load_grid
from ...swarm import NDI, ACC, AGE, DENSITY, IDX, MASS, ND1, ND3, POS, PRESSURE, VEL
from ...geometry.device import SDF3
from ...kernels import cubic_lattice_scale
from ..boundary.common import fluid_spacing
from ..fluid import U as FLUID_U, UNI, ZTAB
from .incompressible import (B4, F1, GW, IMPLICIT_U, NBR, STATS, U_SIZE, V3, WALL_MIRROR, ImplicitSolver, boundary_terms, gather,
                             listed_sums, heavy_block, serial, viscosity_pass, xsph_pass)

vec3 = ti.math.vec3
vec4 = ti.math.vec4
#: the f3 row PBF adds: the position at the start of the step
ROW_XPREV = "pbf_x_prev"


@cached
@ti.kernel
def _predict(f3: ND3, n: ti.i32, dt: ti.f32, gx: ti.f32, gy: ti.f32, gz: ti.f32, xrow: ti.i32,
             serial: ti.template()):
    """x_prev = x; v += dt (a + g); x += dt v; clears ``acc`` for this step's behaviors."""
    g = vec3(gx, gy, gz)
    ti.loop_config(serialize=serial)
    for i in range(n):
        x = f3[POS, i]
        f3[xrow, i] = x
        v = f3[VEL, i] + dt * (f3[ACC, i] + g)
        f3[VEL, i] = v
        f3[POS, i] = x + dt * v
        f3[ACC, i] = vec3(0.0)


@ti.func
def _lambda_of(i: ti.i32, rho: ti.f32, S: vec3, Q: ti.f32, gb: vec3, u: ti.template(), k: ti.template(),
               lam: ti.template(), f1: ti.template()) -> ti.f32:
    rho0 = u[FLUID_U.rest_density]
    C = ti.max(rho / rho0 - 1.0, 0.0)
    # the walls push back with WALL_MIRROR lambda_i (see _delta_pass)
    den = (ti.max(S.dot(S + (WALL_MIRROR - 1.0) * gb), 0.0) + Q) / (rho0 * rho0) + u[U.relaxation] / k.h2
    lam[i] = -C / den
    f1[DENSITY, i] = rho
    return C


@cached
@ti.kernel
def _lambda_pass(f3: ND3, f1: ND1, n: ti.i32, cs: IDX, grid: GridND, u: UNI, build: ti.template(), nbr: NBR,
                 nn: IDX, gw: GW, lam: F1, bnd: B4, stats: STATS, block: ti.i32, serial: ti.template(),
                 use_bp: ti.template(), b3: ND3, b1: ND1, bcs: IDX,
                 use_mp: ti.template(), m3: ND3, m1: ND1, mcs: IDX,
                 use_ww: ti.template(), sdf: SDF3, zt: ZTAB, mi: NDI, msrc: ti.i32) -> (ti.f32, ti.f32):
    """lambda_i (eqs. 9-11) at the current positions; with ``build`` the neighbour lists are
    recorded from the grid, else read. Returns (sum of C_i, largest neighbour count)."""
    stats[0] = 0.0
    stats[1] = 0.0
    ti.loop_config(serialize=serial)
    for blk in range((n + block - 1) // block):
        tot = 0.0
        most = 0
        for i in range(blk * block, ti.min(n, (blk + 1) * block)):
            g = load_grid(grid)
            k = coeffs_from(u, FLUID_U.kernel)
            cw = cubic_from(u, IMPLICIT_U.cubic)
            xi = f3[POS, i]
            rho, S, Q = 0.0, vec3(0.0), 0.0
            if ti.static(build):
                cnt = 0
                rho, S, Q, cnt, _av, _ax, _dv = gather(i, xi, f3, f1, cs, g, k, cw, nbr, gw, False, False, False)
                nn[i] = cnt
                most = ti.max(most, cnt)
            else:
                rho, S, Q = listed_sums(i, xi, f3, f1, k, cw, nbr, ti.min(nn[i], nbr.shape[1]))
            rb, gb, cb = boundary_terms(i, xi, u, g, k, use_bp, b3, b1, bcs, use_mp, m3, m1, mcs, use_ww, sdf, zt,
                                    mi, msrc)
            bnd[i] = vec4(gb[0], gb[1], gb[2], cb)
            tot += _lambda_of(i, rho + rb, S + gb, Q, gb, u, k, lam, f1)
        ti.atomic_add(stats[0], tot)
        ti.atomic_max(stats[1], ti.cast(most, ti.f32))
    return stats[0], stats[1]


@cached
@ti.kernel
def _delta_pass(f3: ND3, f1: ND1, n: ti.i32, u: UNI, nbr: NBR, nn: IDX, lam: F1, bnd: B4, dx: V3,
                serial: ti.template()):
    """dx_i (eqs. 12-14) for all agents, then x += dx (Jacobi: every dx from the same x)."""
    ti.loop_config(serialize=serial)
    for i in range(n):
        k = coeffs_from(u, FLUID_U.kernel)
        cw = cubic_from(u, IMPLICIT_U.cubic)
        rho0 = u[FLUID_U.rest_density]
        sk, sn, sw = u[U.scorr_scaled], u[U.scorr_n], u[U.scorr_inv_wdq]
        xi = f3[POS, i]
        li = lam[i]
        b = bnd[i]
        d = (WALL_MIRROR * li) * vec3(b[0], b[1], b[2])
        for t in range(ti.min(nn[i], nbr.shape[1])):
            j = nbr[i, t]
            r = xi - f3[POS, j]
            r2 = r.dot(r)
            if r2 < k.h2:
                sc = 0.0
                if sk > 0.0:
                    sc = -sk * ti.pow(cubic(r2, cw) * sw, sn)          # eq. 13
                d += f1[MASS, j] * (li + lam[j] + sc) * cubic_grad(r, r2, cw)
        dx[i] = d / rho0
    ti.loop_config(serialize=serial)
    for i in range(n):
        f3[POS, i] += dx[i]


@cached
@ti.kernel
def _velocity(f3: ND3, n: ti.i32, inv_dt: ti.f32, xrow: ti.i32, serial: ti.template()):
    """v = (x* - x) / dt (algorithm 1, line 21)."""
    ti.loop_config(serialize=serial)
    for i in range(n):
        f3[VEL, i] = (f3[POS, i] - f3[xrow, i]) * inv_dt


@cached
@ti.kernel
def _vorticity(f3: ND3, f1: ND1, n: ti.i32, u: UNI, nbr: NBR, nn: IDX, w: V3, dt: ti.f32, serial: ti.template()):
    """Vorticity confinement (eqs. 15-16): omega_i = sum_j V_j grad W_ij x (v_j - v_i),
    eta = grad |omega|, a_i = eps (N x omega_i) with N = eta / |eta|; v += dt a."""
    ti.loop_config(serialize=serial)
    for i in range(n):
        k = coeffs_from(u, FLUID_U.kernel)
        cw = cubic_from(u, IMPLICIT_U.cubic)
        xi, vi = f3[POS, i], f3[VEL, i]
        om = vec3(0.0)
        for t in range(ti.min(nn[i], nbr.shape[1])):
            j = nbr[i, t]
            r = xi - f3[POS, j]
            r2 = r.dot(r)
            if r2 < k.h2:
                om += (f1[MASS, j] / f1[DENSITY, j]) * cubic_grad(r, r2, cw).cross(f3[VEL, j] - vi)
        w[i] = om
    ti.loop_config(serialize=serial)
    for i in range(n):
        k = coeffs_from(u, FLUID_U.kernel)
        cw = cubic_from(u, IMPLICIT_U.cubic)
        xi = f3[POS, i]
        wi = w[i]
        mi = wi.norm()
        eta = vec3(0.0)
        for t in range(ti.min(nn[i], nbr.shape[1])):
            j = nbr[i, t]
            r = xi - f3[POS, j]
            r2 = r.dot(r)
            if r2 < k.h2:
                eta += (f1[MASS, j] / f1[DENSITY, j]) * (w[j].norm() - mi) * cubic_grad(r, r2, cw)
        en = eta.norm()
        if en > 1.0e-12:
            f3[VEL, i] += dt * u[U.vorticity] * (eta / en).cross(wi)


@cached
@ti.kernel
def _finish(f3: ND3, f1: ND1, n: ti.i32, dt: ti.f32, gx: ti.f32, gy: ti.f32, gz: ti.f32, u: UNI, lam: F1,
            stats: STATS, serial: ti.template()) -> (ti.f32, ti.f32, ti.f32):
    """Ages; the pressure row p = -lambda rho0 / dt^2 (the constraint's correction as a
    pressure); stats (max |v|^2, max |a|^2 of the next step's forces, non-finite count)."""
    reset_stats(stats)
    ti.loop_config(serialize=serial)
    for blk in range((n + REDUCE_BLOCK - 1) // REDUCE_BLOCK):
        g = vec3(gx, gy, gz)
        rho0 = u[FLUID_U.rest_density]
        vm, am, bad = 0.0, 0.0, 0.0
        for i in range(blk * REDUCE_BLOCK, ti.min(n, (blk + 1) * REDUCE_BLOCK)):
            x, v = f3[POS, i], f3[VEL, i]
            a = f3[ACC, i] + g
            f1[AGE, i] += dt
            f1[PRESSURE, i] = -lam[i] * rho0 / (dt * dt)
            tv, ta, tb = stat_terms(x, v, a)
            vm, am, bad = ti.max(vm, tv), ti.max(am, ta), bad + tb
        flush_stats(stats, vm, am, bad)
    return stats[VMAX2], stats[AMAX2], stats[NONFINITE]


class PBF(ImplicitSolver):
    """Position based fluids (Macklin & Müller 2013): constant density by position projection."""

    solver_name = "pbf"
    adds = {ROW_XPREV: (3, (0.0, 0.0, 0.0))}

    viscosity = Param(0.0, min=0.0, max=1e9, doc="viscosity coefficient mu of eq. 11 (explicit, with last step's "
                                                 "velocities); PBF's own viscosity is xsph")
    xsph = Param(0.01, min=0.0, max=1.0, doc="XSPH velocity smoothing c (eq. 17; 0.01 in the paper)")
    tolerance = Param(0.1, min=1e-4, max=10.0,
                      doc="stop the projection when the mean compression is below this (% of rho0)")
    min_iterations = Param(3, min=1, max=1000, doc="projection iterations at least (the paper: 2-4)")
    max_iterations = Param(50, min=1, max=10000,
                           doc="projection iterations at most (beyond: 'not converged' in the stats)")
    relaxation = Param(0.01, min=0.0, max=1e3,
                       doc="constraint force mixing eps of eq. 11, in units of 1/h^2 (softens the constraint)")
    scorr_k = Param(0.1, min=0.0, max=10.0, doc="artificial pressure s_corr: strength k of eq. 13 (0: off)")
    scorr_n = Param(4.0, min=1.0, max=8.0, doc="artificial pressure s_corr: exponent n of eq. 13")
    scorr_dq = Param(0.2, min=0.0, max=0.99, doc="artificial pressure s_corr: |dq| of eq. 13 in units of h")
    vorticity = Param(0.0, min=0.0, max=1e3, doc="vorticity confinement eps of eq. 16 (m/s; 0: off)")

    def __init__(self, name=None, enabled=True, **params):
        super().__init__(name, enabled, **params)
        self._predicted = False

    def write_solver_uniforms(self, u) -> None:
        h = self.smoothing
        s = fluid_spacing(self) if self.swarm is not None and self.swarm.n else 0.5 * h
        wdq = float(cubic_np(self.scorr_dq * h, h)) * cubic_lattice_scale(s, h)   # W(dq), the solver's kernel
        # eq. 13's s_corr is a value of lambda: the paper's is dimensionless (units where h ~ 1); here
        # it is scaled by lambda of a unit compression at a rest-lattice agent, 1 / D_rest
        U.pack(u, self, scorr_scaled=self.scorr_k / self._rest_denominator(), scorr_inv_wdq=1.0 / wdq)

    def _rest_denominator(self) -> float:
        """sum_k |grad_k C_i|^2 at an interior agent of the rest lattice (C = rho / rho0 - 1)."""
        s = fluid_spacing(self) if self.swarm is not None and self.swarm.n else 0.5 * self.smoothing
        key = (round(s, 12), round(self.smoothing, 12))
        if getattr(self, "_dkey", None) != key:
            h = self.smoothing
            m = int(math.ceil(h / s))
            ax = s * np.arange(-m, m + 1)
            g = np.stack(np.meshgrid(ax, ax, ax, indexing="ij"), -1).reshape(-1, 3)
            r = np.sqrt((g * g).sum(1))
            sigma = cubic_lattice_scale(s, h)
            with np.errstate(divide="ignore", invalid="ignore"):
                grad = np.where((r > 0)[:, None], (sigma * cubic_dw_np(r, h) / r)[:, None] * g, 0.0)
            V = 1.0 / (sigma * cubic_np(r, h).sum())     # m / rho0 on the calibrated lattice
            self._dden = float((V * V) * (grad.sum(0) @ grad.sum(0) + (grad * grad).sum()))
            self._dkey = key
        return self._dden

    def predict(self, dt: float, g) -> None:
        s = self.swarm
        if s.n == 0:
            return
        _predict(s.f3, s.n, dt, *g, s.attrs[ROW_XPREV].row, serial(s.n))
        self._predicted = True

    def begin(self, dt: float) -> None:
        if self.swarm.space is None:
            raise RuntimeError(f"fluid {self.param_prefix!r}: its swarm is in no space")

    def apply(self, dt: float) -> None:
        """The projection (after binning at x*), the velocity update, vorticity and viscosity."""
        s = self.swarm
        if s.n == 0:
            self._stats = {"iterations": 0, "density_error": 0.0, "converged": True}
            return
        slots = self._boundaries(dt)
        self._mirrors = any(b.follows_agents for b in self.boundaries)
        u = self.uniforms.sync()
        ws = self.ws
        ws.ensure(s.capacity)
        ser = serial(s.n)
        sp = s.space
        cs = sp.cell_start(s)
        if not self._predicted:   # priming (no step under way): densities and lists only
            self._lambdas(True, cs, sp, u, slots, ser)
            return
        self._predicted = False
        lo, hi = min(self.min_iterations, self.max_iterations), self.max_iterations
        it = 0
        scale = 100.0 / s.n
        err = self._lambdas(True, cs, sp, u, slots, ser) * scale
        while True:
            _delta_pass(s.f3, s.f1, s.n, u, ws["nbr"], ws["nn"], ws["k"], ws["bnd"], ws["v3"], ser)
            it += 1
            if it >= hi:
                break
            err = self._lambdas(False, cs, sp, u, slots, ser) * scale
            if err <= self.tolerance and it >= lo:
                break
        converged = err <= self.tolerance
        if not converged:
            self.unconverged += 1
        self._stats = {"iterations": it, "density_error": err, "converged": converged}
        _velocity(s.f3, s.n, 1.0 / dt, s.attrs[ROW_XPREV].row, ser)
        if self.vorticity > 0:
            _vorticity(s.f3, s.f1, s.n, u, ws["nbr"], ws["nn"], ws["v3"], dt, ser)
        if self.xsph > 0:
            xsph_pass(s.f3, s.f1, s.n, u, ws["nbr"], ws["nn"], ws["w3"], ser)
        if self.viscosity > 0:   # eq. 11 into acc: the next step's prediction
            viscosity_pass(s.f3, s.f1, s.n, u, ws["nbr"], ws["nn"], ws["bnd"], ser)

    def _lambdas(self, build: bool, cs, sp, u, slots, ser) -> float:
        s, ws = self.swarm, self.ws
        if not build and self._mirrors:      # mirror particles follow their agents through the iterations
            slots = self._boundaries(0.0)
        while True:
            tot, most = _lambda_pass(s.f3, s.f1, s.n, cs, sp.grid, u, build, ws["nbr"], ws["nn"], ws["gw"], ws["k"],
                                     ws["bnd"], ws.stats, heavy_block(), ser, *slots)
            if not build or most <= ws.cap:
                return tot
            ws.ensure(s.capacity, grow_to=int(most))

    def finish(self, dt: float, g):
        s = self.swarm
        if s.n == 0 or not self.ws.arrays:
            return 0.0, 0.0, 0.0
        return _finish(s.f3, s.f1, s.n, dt, *g, self.uniforms.sync(), self.ws["k"], self.ws.stats, serial(s.n))


#: PBF's own uniforms: the constraint-force mixing, s_corr (eq. 13: its k scaled to a value of lambda,
#: its n, 1 / W(dq)) and the vorticity confinement's epsilon
U = UniformLayout(PBF, ["relaxation", Derived("scorr_scaled", 1, "s_corr's k over the rest denominator"),
                        "scorr_n", Derived("scorr_inv_wdq", 1, "1 / W(dq) of eq. 13"), "vorticity"],
                  start=IMPLICIT_U.end, size=U_SIZE)
