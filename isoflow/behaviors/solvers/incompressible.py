"""What the implicit solvers (DFSPH, PBF) share: their kernel, neighbour lists, the walls' terms,
viscosity.

Both solvers keep the density of every agent at the rest density ``rho0`` by
solving for velocity (DFSPH) or position (PBF) corrections along the gradient
of the density sum

    rho_i = sum_j m_j W_ij + rho_b(x_i).

**The kernel.** The explicit solver's pair (poly6 density, spiky gradient,
the ISO report's section 3.2) does not suit a solver that differentiates its
density: the constraint's own gradient must be that of the density sum (else
predicted and summed densities part), and poly6's own gradient peaks at
q = 0.45 and vanishes towards r = 0, so under the solvers' pressure agents
paired up: measured, four agents of a resting column ended at one point. Both
implicit solvers therefore use the cubic B-spline (Monaghan 1992; the kernel of
Bender & Koschier's DFSPH) for W and grad W, scaled so that a rest lattice of
the poly6-calibrated masses (:func:`isoflow.behaviors.fluid.block_mass`, which
every sketch uses) has exactly rho0 (:func:`isoflow.kernels.cubic_lattice_scale`).
Per agent, one pass after binning gathers

* the neighbours j within h and ``m_j grad W_ij`` for each (:func:`gather`),
* ``S_i = sum_j m_j grad W_ij + g_b`` and ``Q_i = m_i sum_j m_j |grad W_ij|^2``,
  the two parts of the factor's denominator (Bender & Koschier 2017, eq. 9),
* the walls' share: ``rho_b``, ``g_b = sum_b m_b grad W_ib`` and the friction
  coefficient ``c_b = sum_b (m_b / rho0) lap W_visc`` (:func:`boundary_terms`).

**Boundaries as pieces of the pass.** Each boundary method contributes its
three terms in its own section of :func:`boundary_terms`, switched on at
kernel-build time by the slot it fills (``bp``, ``mp``, ``ww``, the same slots
and uniforms as the explicit solver of :mod:`isoflow.behaviors.fluid`):

* virtual particles (type I): a sum over the boundary swarm, ``m_b`` the
  particles' masses (each the volume of a fluid agent's share of the wall);
* mirror particles (type II): the same sum over the mirrors of the step. In
  PBF a mirror is a wall particle at rest during the projection, except that
  an agent's own mirror, which moves with it, counts twice in the gradient.
  DFSPH records the mirrors in its neighbour lists as ghost agents
  (:func:`gather_mirrors`): in its solves a mirror moves with its agent
  (velocity reflected in the wall) and pushes with its agent's factor. No-slip
  walls drag with twice the friction. Agents closer than a quarter spacing to
  a wall are put back (collision response, ``MirrorParticles.after_step``);
* wall weights (Harada 2007, eqs. 16-17): ``rho_b = rho0 Z_cubic(phi)``,
  ``g_b = -rho0 Z_cgrad(phi) n`` and ``c_b = Z_visc(phi) friction`` from the
  tables of :func:`isoflow.behaviors.boundary.wall_weight.wall_tables`.

Walls are at rest, so they enter the density change only through
``g_b . v_i``, and the pressure acts on them with the agent's own factor
alone (the wall has no unknown of its own).

**Viscosity** is two methods that both solvers reuse: the report's eq. 11
with the viscosity kernel's Laplacian (eq. 15) and the walls' friction as
eq. 17, an acceleration (:func:`viscosity_pass`), and XSPH (Monaghan 1989;
Macklin & Müller 2013, eq. 17), a smoothing of the velocities
``v_i += c sum_j (m_j / rho_j) (v_j - v_i) W_ij`` (:func:`xsph_pass`).
"""
import math

import numpy as np
import taichi as ti

from ... import backend
from ...backend import REDUCE_BLOCK
from ...errors import ParamError
from ...kernels import (coefficient_values, coeffs_from, cubic, cubic_from, cubic_grad, cubic_lattice_scale,
                        cubic_np, cubic_values, cubic_w_dw, viscosity_lap)
from ...launch import cached
from ...params import Param
from ...geometry.device import sdf_info, sdf_value_normal
from ...space import LANES, cell_coord, chunk_lanes, reach, row_span, vecL
from ...swarm import ACC, DENSITY, IDX, MASS, ND1, ND3, POS, VEL
from ...uniforms import Derived, UniformLayout, Uniforms
from ..boundary.common import fluid_spacing
from ..fluid import U as FLUID_U, UNI, ZV, boundary_slots, wall_params, ztable
from ..solver import FluidSolver

vec3 = ti.math.vec3
vec4 = ti.math.vec4
ivecL = ti.types.vector(LANES, ti.i32)
#: the wall weight tables' rows of the cubic kernel: the wall's density share and its gradient
ZC, ZCG = 3, 4
#: the implicit solvers' uniform block: the fluid's entries (:data:`isoflow.behaviors.fluid.U`, at
#: the same offsets, so the boundary methods write theirs by name), then :data:`IMPLICIT_U`, then
#: each solver's own layout from ``IMPLICIT_U.end``
U_SIZE = 64

#: the share of the agent's own pressure the walls push back with (DFSPH: v_i -= dt c k_i g_b, with
#: the wall's share of the density change c g_b . v_i in its solves, so that the push does no work
#: of its own; PBF: dx_i += c lambda_i g_b / rho0). With
#: c = 1 (the walls' pressure zero, as in Akinci-style boundaries) a uniform pressure presses an
#: agent into the wall, since the fluid side pushes with (k_i + k_j); full mirroring (c = 2,
#: k_b = k_i) balances a uniform pressure at a lattice-consistent wall (S_fluid = -g_b). Measured
#: (resting 1 x 0.5 x 1 m tank, spacing s = 0.05, 2 s; the dam break of ``isoflow bench --only
#: simtime``): c = 1 rests the first layer at 0.66 s/2 from a wall-weight floor (0.78 s/2 over
#: virtual particles), and the dam break's mean compression is 0.142%, max 3.5%, mostly in the
#: two layers at the walls; c = 2 rests it at 1.15 s/2 and the resting tank jitters (median speed
#: 0.07 m/s against 0.04); c = 1.5 rests it at 0.97 s/2 (0.95 s/2 over virtual particles), where
#: the walls' tables and calibration put it, with the dam break at 0.110%, max 2.0%. (Measured
#: before DFSPH's rate took the c too; with it the first layer rests at 1.09 s/2 over wall weights,
#: 0.98 s/2 over virtual particles.)
WALL_MIRROR = 1.5

NBR = ti.types.ndarray(dtype=ti.i32, ndim=2)
GW = ti.types.ndarray(dtype=vec3, ndim=2)
B4 = ti.types.ndarray(dtype=vec4, ndim=1)
F1 = ti.types.ndarray(dtype=ti.f32, ndim=1)
V3 = ti.types.ndarray(dtype=vec3, ndim=1)
STATS = ti.types.ndarray(dtype=ti.f32, ndim=1)


@ti.func
def _particle_terms(i: ti.i32, xi: vec3, b3: ti.template(), b1: ti.template(), bcs: ti.template(),
                    g: ti.template(), k: ti.template(), cw: ti.template(), own: ti.template(), bi: ti.template(),
                    src: ti.i32):
    """sum_b m_b W, sum_b m_b grad W (the cubic kernel ``cw``) and sum_b m_b lap W_visc over the particles of one
    boundary swarm within h of ``xi``. With ``own`` (mirrors), the mirror of agent i itself
    (``bi[src, b] == i``) moves with it, mirrored: its distance changes twice as fast, and
    its gradient counts twice."""
    rho = 0.0
    gb = vec3(0.0)
    c = 0.0
    cc = cell_coord(xi, g)
    R = reach(k.h, g)
    for dz, dy in ti.ndrange((-R, R + 1), (-R, R + 1)):
        b, e = row_span(bcs, g, cc, xi[0], k.h, dy, dz)
        for j in range(b, e):
            d = xi - b3[POS, j]
            r2 = d.dot(d)
            if r2 < k.h2:
                m = b1[MASS, j]
                rho += m * cubic(r2, cw)
                gm = m * cubic_grad(d, r2, cw)
                if ti.static(own):
                    if bi[src, j] == i:
                        gm *= 2.0
                gb += gm
                c += m * viscosity_lap(ti.sqrt(r2), k)
    return rho, gb, c


@ti.func
def boundary_terms(i: ti.i32, xi: vec3, u: ti.template(), g: ti.template(), k: ti.template(),
                   use_bp: ti.template(), b3: ti.template(), b1: ti.template(), bcs: ti.template(),
                   use_mp: ti.template(), m3: ti.template(), m1: ti.template(), mcs: ti.template(),
                   use_ww: ti.template(), sdf: ti.template(), zt: ti.template(), mi: ti.template(),
                   msrc: ti.i32):
    """The walls' (rho_b, g_b, c_b) at ``xi`` (see the module docstring), each method one section."""
    rho0 = u[FLUID_U.rest_density]
    cw = cubic_from(u, IMPLICIT_U.cubic)
    rho = 0.0
    gb = vec3(0.0)
    cb = 0.0
    if ti.static(use_bp):       # virtual particles, type I
        r, gg, c = _particle_terms(i, xi, b3, b1, bcs, g, k, cw, False, mi, msrc)
        sc = u[FLUID_U.virtual_density_scale]   # their share calibrated on a flat wall (VirtualParticles.density_scale)
        rho += sc * r
        gb += sc * gg
        cb += c * u[FLUID_U.virtual_friction] / rho0
    if ti.static(use_mp):       # mirror particles, type II, as wall particles at rest
        r, gg, c = _particle_terms(i, xi, m3, m1, mcs, g, k, cw, True, mi, msrc)
        rho += r
        gb += gg
        cb += c * u[FLUID_U.mirror_friction] / rho0
    if ti.static(use_ww):       # wall weights, Harada 2007
        si = sdf_info(u, FLUID_U.sdf)
        wp = wall_params(u)
        phi, nrm = sdf_value_normal(sdf, si, xi)
        if phi < wp.dmax:
            rho += rho0 * ztable(zt, wp, ZC, phi)
            gb -= rho0 * ztable(zt, wp, ZCG, phi) * nrm
            cb += ztable(zt, wp, ZV, phi) * wp.friction
    return rho, gb, cb


@ti.func
def pair_terms(mj: ti.f32, r: ti.f32, r2: ti.f32, w: ti.f32, dwr: ti.f32, d: vec3, vij: vec3, k: ti.template(),
               viscous: ti.template(), divergence: ti.template()):
    """What neighbour j (mass ``mj`` at offset ``d``, |d| = ``r``, with W and dW/dr / r, relative
    velocity ``vij = v_j - v_i``) adds to agent i's sums in :func:`gather` and
    :func:`gather_chunk` (one place for both layouts): m_j grad W_ij, m_j |grad W|^2, with
    ``viscous`` eq. 11's m_j lap W_visc v_ij and XSPH's m_j W v_ij, with ``divergence`` the rate
    of compression m_j grad W_ij . (v_i - v_j)."""
    gv = (mj * dwr) * d                        # m_j grad W_ij
    q = mj * dwr * dwr * r2                    # m_j |grad W|^2 (times m_i by the caller)
    a1 = vec3(0.0)
    a2 = vec3(0.0)
    d1 = 0.0
    if ti.static(viscous):
        a1 = (mj * k.visc_lap * (k.h - r)) * vij
        a2 = (mj * w) * vij
    if ti.static(divergence):
        d1 = -gv.dot(vij)
    return gv, q, a1, a2, d1


@ti.func
def gather(i: ti.i32, xi: vec3, f3: ti.template(), f1: ti.template(), cs: ti.template(), g: ti.template(),
           k: ti.template(), cw: ti.template(), nbr: ti.template(), gw: ti.template(), record_gw: ti.template(),
           viscous: ti.template(), divergence: ti.template()):
    """One agent's fluid sums over the grid: rho (eq. 6), S = sum m_j grad W, Q = m_i sum m_j
    |grad W|^2; records the neighbours (and with ``record_gw`` their m_j grad W_ij) into row i
    of ``nbr`` / ``gw``. Returns the count too, which may exceed the row (the caller grows it).
    With ``viscous``, also the sums of eq. 11 and of XSPH, ``sum_j m_j lap W_visc (v_j - v_i)``
    and ``sum_j m_j W (v_j - v_i)``, for the caller to divide by rho0: the rest volumes
    m_j / rho0 stand for m_j / rho_j (the fluid is incompressible to the solver's tolerance,
    and the neighbours' summation densities are not known yet when the pass reaches agent i):
    one pass instead of two. With ``divergence``, also the fluid's part of the density's rate of
    change ``sum_j m_j grad W_ij . (v_i - v_j)`` (DFSPH's divergence residual at the start)."""
    mi = f1[MASS, i]
    vi = f3[VEL, i]
    rho = 0.0
    S = vec3(0.0)
    Q = 0.0
    av = vec3(0.0)
    ax = vec3(0.0)
    dv = 0.0
    cnt = 0
    cap = nbr.shape[1]
    c = cell_coord(xi, g)
    R = reach(k.h, g)
    for dz, dy in ti.ndrange((-R, R + 1), (-R, R + 1)):
        b, e = row_span(cs, g, c, xi[0], k.h, dy, dz)
        for j in range(b, e):
            d = xi - f3[POS, j]
            r2 = d.dot(d)
            if r2 < k.h2:
                mj = f1[MASS, j]
                r = ti.sqrt(r2)
                w, dwr = cubic_w_dw(r, cw)
                rho += mj * w
                if j != i:
                    vij = vec3(0.0)
                    if ti.static(viscous or divergence):
                        vij = f3[VEL, j] - vi
                    gv, q, a1, a2, d1 = pair_terms(mj, r, r2, w, dwr, d, vij, k, viscous, divergence)
                    S += gv
                    Q += q
                    av += a1
                    ax += a2
                    dv += d1
                    if cnt < cap:
                        nbr[i, cnt] = j
                        if ti.static(record_gw):
                            gw[i, cnt] = gv
                    cnt += 1
    return rho, S, Q * mi, cnt, av, ax, dv


@ti.func
def gather_chunk(base: ti.i32, last: ti.i32, B: ti.template(), E: ti.template(), f3: ti.template(),
                 f1: ti.template(), k: ti.template(), cw: ti.template(), nbr: ti.template(), gw: ti.template(),
                 viscous: ti.template(), divergence: ti.template()):
    """:func:`gather` (with ``record_gw``) for the up to LANES agents ``base ..`` of one cell at
    once, over the nine row ranges ``B``, ``E`` they share (:func:`isoflow.space.cell_rows`):
    each candidate is loaded once and tested against every lane; a lane it reaches gets the
    same terms, in the same order, as :func:`gather` gives that agent alone (so the lists and
    sums are the same bits). Returns per lane (one vector component each) rho, S (three
    vectors), Q (times the lane's mass), the count, the viscous and XSPH sums (three vectors
    each) and the rate of compression, as :func:`gather`."""
    X, Y, Z = chunk_lanes(base, last, f3, POS, 1.0e10)
    VX, VY, VZ = chunk_lanes(base, last, f3, VEL, 0.0)
    rho = vecL(0.0)
    Sx, Sy, Sz = vecL(0.0), vecL(0.0), vecL(0.0)
    Q = vecL(0.0)
    cnt = ivecL(0)
    avx, avy, avz = vecL(0.0), vecL(0.0), vecL(0.0)
    axx, axy, axz = vecL(0.0), vecL(0.0), vecL(0.0)
    dv = vecL(0.0)
    cap = nbr.shape[1]
    for rr in ti.static(range(9)):
        for j in range(B[rr], E[rr]):
            pj = f3[POS, j]
            dx, dy, dz = X - pj[0], Y - pj[1], Z - pj[2]
            r2 = dx * dx + dy * dy + dz * dz
            near = r2[0] < k.h2
            for l in ti.static(range(1, LANES)):
                near = near or r2[l] < k.h2
            if near:
                mj = f1[MASS, j]
                vj = vec3(0.0)
                if ti.static(viscous or divergence):
                    vj = f3[VEL, j]
                for l in ti.static(range(LANES)):
                    if r2[l] < k.h2:
                        r = ti.sqrt(r2[l])
                        w, dwr = cubic_w_dw(r, cw)
                        rho[l] += mj * w
                        if base + l != j:
                            d = vec3(dx[l], dy[l], dz[l])
                            vij = vec3(0.0)
                            if ti.static(viscous or divergence):
                                vij = vj - vec3(VX[l], VY[l], VZ[l])
                            gv, q, a1, a2, d1 = pair_terms(mj, r, r2[l], w, dwr, d, vij, k, viscous, divergence)
                            Sx[l] += gv[0]
                            Sy[l] += gv[1]
                            Sz[l] += gv[2]
                            Q[l] += q
                            avx[l] += a1[0]
                            avy[l] += a1[1]
                            avz[l] += a1[2]
                            axx[l] += a2[0]
                            axy[l] += a2[1]
                            axz[l] += a2[2]
                            dv[l] += d1
                            c = cnt[l]
                            if c < cap:
                                nbr[base + l, c] = j
                                gw[base + l, c] = gv
                            cnt[l] = c + 1
    for l in ti.static(range(LANES)):
        if base + l < last:
            Q[l] *= f1[MASS, base + l]
    return rho, Sx, Sy, Sz, Q, cnt, avx, avy, avz, axx, axy, axz, dv


@ti.func
def reflected(v: vec3, xs: vec3, xb: vec3) -> vec3:
    """The velocity of a mirror at ``xb`` of an agent at ``xs`` moving at ``v``: ``v`` reflected in
    the wall between them, v - 2 (v . n) n (its agent on the wall: -v)."""
    d = xs - xb
    d2 = d.dot(d)
    out = -v
    if d2 > 1.0e-20:
        out = v - (2.0 * v.dot(d) / d2) * d
    return out


@ti.func
def ghost(j: ti.i32, f3: ti.template(), m3: ti.template(), mi: ti.template(), msrc: ti.i32):
    """A mirror's entry ``j = -(b + 1)`` of DFSPH's lists: (its agent, the mirror's velocity now:
    the agent's reflected in the wall, :func:`reflected`)."""
    b = -j - 1
    src = mi[msrc, b]
    return src, reflected(f3[VEL, src], f3[POS, src], m3[POS, b])


@ti.func
def gather_mirrors(i: ti.i32, xi: vec3, cnt: ti.i32, m3: ti.template(), m1: ti.template(), mcs: ti.template(),
                   mi: ti.template(), msrc: ti.i32, g: ti.template(), k: ti.template(), cw: ti.template(),
                   nbr: ti.template(), gw: ti.template(), f3: ti.template()):
    """DFSPH's mirrors as ghost agents: each mirror b within h of agent i is recorded in i's list
    as ``-(b + 1)`` with m_b grad W_ib, so that the solves see it move and push with its agent
    (factor k_source; velocity the source's reflected in the wall, :func:`ghost`: the density
    constraint mirrors the flow, and a no-slip wall's drag is its friction c_b alone -- with the
    velocity negated, the solves coupled motion along the wall to the pressure, and with the
    drag the first layer over a floor flipped its velocity every step, measured, up to 0.6 m/s).
    Returns (rho, S, Q, c_b, count, the mirrors' part of the density's rate of change); the
    agent's own mirror responds to its own k twice (S counts it twice)."""
    rho = 0.0
    S = vec3(0.0)
    Q = 0.0
    c = 0.0
    dv = 0.0
    vi = f3[VEL, i]
    cap = nbr.shape[1]
    cc = cell_coord(xi, g)
    R = reach(k.h, g)
    for dz, dy in ti.ndrange((-R, R + 1), (-R, R + 1)):
        b, e = row_span(mcs, g, cc, xi[0], k.h, dy, dz)
        for j in range(b, e):
            d = xi - m3[POS, j]
            r2 = d.dot(d)
            if r2 < k.h2:
                m = m1[MASS, j]
                src = mi[msrc, j]
                vb = reflected(f3[VEL, src], f3[POS, src], m3[POS, j])
                rho += m * cubic(r2, cw)
                gv = m * cubic_grad(d, r2, cw)
                c += m * viscosity_lap(ti.sqrt(r2), k)
                dv += gv.dot(vi - vb)
                if src == i:
                    S += 2.0 * gv
                else:
                    S += gv
                    Q += gv.dot(gv)
                if cnt < cap:
                    nbr[i, cnt] = -(j + 1)
                    gw[i, cnt] = gv
                cnt += 1
    return rho, S, Q, c, cnt, dv


@ti.func
def listed_sums(i: ti.i32, xi: vec3, f3: ti.template(), f1: ti.template(), k: ti.template(), cw: ti.template(),
                nbr: ti.template(), cnt: ti.i32):
    """:func:`gather`'s sums over the recorded neighbours at their current positions."""
    mi = f1[MASS, i]
    rho = mi * cw.w
    S = vec3(0.0)
    Q = 0.0
    for t in range(cnt):
        j = nbr[i, t]
        d = xi - f3[POS, j]
        r2 = d.dot(d)
        if r2 < k.h2:
            mj = f1[MASS, j]
            rho += mj * cubic(r2, cw)
            gv = mj * cubic_grad(d, r2, cw)
            S += gv
            Q += gv.dot(gv) * (mi / mj)
    return rho, S, Q


@ti.func
def viscous_acc(i: ti.i32, f3: ti.template(), f1: ti.template(), k: ti.template(), u: ti.template(),
                nbr: ti.template(), cnt: ti.i32, cb: ti.f32) -> vec3:
    """Eq. 11 with eq. 12's 1/rho_i and the walls' friction c_b (eq. 17), over the recorded
    neighbours of agent i."""
    xi, vi = f3[POS, i], f3[VEL, i]
    av = vec3(0.0)
    for t in range(cnt):
        j = nbr[i, t]
        if j < 0:       # a mirror (DFSPH's lists): the walls' drag is c_b
            continue
        d = xi - f3[POS, j]
        r2 = d.dot(d)
        if r2 < k.h2:
            av += (f1[MASS, j] / f1[DENSITY, j] * viscosity_lap(ti.sqrt(r2), k)) * (f3[VEL, j] - vi)
    return (u[FLUID_U.viscosity] / f1[DENSITY, i]) * (av - cb * vi)    # the report's eq. 11 with eq. 12


@cached
@ti.kernel
def viscosity_pass(f3: ND3, f1: ND1, n: ti.i32, u: UNI, nbr: NBR, nn: IDX, bnd: B4, serial: ti.template()):
    """acc += :func:`viscous_acc` (eq. 11) for every agent."""
    ti.loop_config(serialize=serial)
    for i in range(n):
        k = coeffs_from(u, FLUID_U.kernel)
        cnt = ti.min(nn[i], nbr.shape[1])
        f3[ACC, i] += viscous_acc(i, f3, f1, k, u, nbr, cnt, bnd[i][3])


@cached
@ti.kernel
def xsph_pass(f3: ND3, f1: ND1, n: ti.i32, u: UNI, nbr: NBR, nn: IDX, w: V3, serial: ti.template()):
    """XSPH (Monaghan 1989; Macklin & Müller 2013, eq. 17): v_i += c sum_j (m_j / rho_ij)
    (v_j - v_i) W_ij with Monaghan's mean density rho_ij = (rho_i + rho_j) / 2 (symmetric:
    momentum is kept), all from the same velocities (Jacobi)."""
    ti.loop_config(serialize=serial)
    for i in range(n):
        k = coeffs_from(u, FLUID_U.kernel)
        cw = cubic_from(u, IMPLICIT_U.cubic)
        xi, vi = f3[POS, i], f3[VEL, i]
        ax = vec3(0.0)
        for t in range(ti.min(nn[i], nbr.shape[1])):
            j = nbr[i, t]
            if j < 0:   # a mirror (DFSPH's lists)
                continue
            d = xi - f3[POS, j]
            r2 = d.dot(d)
            if r2 < k.h2:
                ax += (2.0 * f1[MASS, j] / (f1[DENSITY, i] + f1[DENSITY, j]) * cubic(r2, cw)) * (f3[VEL, j] - vi)
        w[i] = u[IMPLICIT_U.xsph] * ax
    ti.loop_config(serialize=serial)
    for i in range(n):
        f3[VEL, i] += w[i]


@cached
@ti.kernel
def compression(f1: ND1, n: ti.i32, rho0: ti.f32, out: STATS, serial: ti.template()) -> (ti.f32, ti.f32, ti.f32):
    """(sum of rho/rho0 - 1 over the agents above rest density, their count, the largest)."""
    out[0] = 0.0
    out[1] = 0.0
    out[2] = 0.0
    ti.loop_config(serialize=serial)
    for blk in range((n + REDUCE_BLOCK - 1) // REDUCE_BLOCK):
        s, c, m = 0.0, 0.0, 0.0
        for i in range(blk * REDUCE_BLOCK, ti.min(n, (blk + 1) * REDUCE_BLOCK)):
            e = f1[DENSITY, i] / rho0 - 1.0
            if e > 0.0:
                s += e
                c += 1.0
                m = ti.max(m, e)
        ti.atomic_add(out[0], s)
        ti.atomic_add(out[1], c)
        ti.atomic_max(out[2], m)
    return out[0], out[1], out[2]


class Workspace:
    """Per-swarm scratch arrays of an implicit solver, grown with the swarm (never per step)."""

    def __init__(self):
        self.cap = 48          # neighbours per agent; grown when an agent has more
        self.capacity = 0
        self.arrays: dict = {}
        self.stats = ti.ndarray(ti.f32, 8)

    def ensure(self, capacity: int, grow_to: int = 0) -> bool:
        """Allocate for ``capacity`` agents (and at least ``grow_to`` neighbours); True if it did."""
        cap = self.cap
        if grow_to > cap:
            cap = int(np.ceil(grow_to * 1.25 / 8.0)) * 8
        if capacity <= self.capacity and cap == self.cap and self.arrays:
            return False
        self.capacity = max(capacity, self.capacity)
        self.cap = cap
        c = self.capacity
        self.arrays = {
            "nbr": ti.ndarray(ti.i32, (c, cap)),
            "nn": ti.ndarray(ti.i32, c),
            "gw": ti.Vector.ndarray(3, ti.f32, (c, cap)),
            "bnd": ti.Vector.ndarray(4, ti.f32, c),
            "alpha": ti.ndarray(ti.f32, c),
            "k": ti.ndarray(ti.f32, c),
            "v3": ti.Vector.ndarray(3, ti.f32, c),
            "w3": ti.Vector.ndarray(3, ti.f32, c),
        }
        return True

    def __getitem__(self, key):
        return self.arrays[key]


def heavy_block() -> int:
    """Agents per block of a heavy pass that also reduces (a sum, a largest count): on the CPU a
    block reduces in registers and flushes with one atomic (REDUCE_BLOCK); on a GPU each agent is
    its own thread (blocks would leave it a few dozen threads)."""
    return REDUCE_BLOCK if backend.on_cpu() else 1


def serial(n: int) -> bool:
    """The implicit solvers' neighbour passes are heavy: threads from a few thousand agents."""
    return backend.serial(n, heavy=True)


class ImplicitSolver(FluidSolver):
    """Base of DFSPH and PBF: shared Params, the walls' slots, the scratch arrays, the stats."""

    explicit = False
    owns_step = True
    #: the figures of :meth:`solver_stats` (the live window's status line, ``isoflow params``, the bench)
    stats_doc = {"iterations": "density solve iterations of the last substep",
                 "density_error": "its mean compression at the end, % of rho0 (the tolerance's measure)",
                 "converged": "False when the solve stopped at max_iterations"}
    reads = ("pos", "vel", "mass")
    writes = ("pos", "vel", "density", "pressure", "acc")

    xsph = Param(0.0, min=0.0, max=1.0, doc="XSPH velocity smoothing c (Macklin & Müller 2013, eq. 17)")
    tolerance = Param(0.05, min=1e-4, max=10.0,
                      doc="density solve: stop when the mean compression is below this (% of rho0)")
    min_iterations = Param(2, min=1, max=1000, doc="density solve: at least this many iterations")
    max_iterations = Param(100, min=1, max=10000,
                           doc="density solve: at most this many iterations (beyond: 'not converged' in the stats)")

    def __init__(self, name=None, enabled=True, **params):
        super().__init__(name, enabled, **params)
        backend.ensure()
        self.uniforms = Uniforms(U_SIZE)
        self.ws = Workspace()
        self._stats: dict = {}
        self.unconverged = 0      # substeps whose solve stopped at max_iterations

    def on_attach(self) -> None:
        if self.min_iterations > self.max_iterations:
            raise ParamError(f"{self.param_prefix}.min_iterations={self.min_iterations} exceeds "
                             f"max_iterations={self.max_iterations}")

    def length_scale(self):
        """The fluid's lattice spacing: with the stage's CFL number no agent moves more than
        ``sim.cfl`` spacings in a step."""
        if self.swarm is None or self.swarm.n == 0:
            return 0.5 * self.smoothing
        return fluid_spacing(self)

    def dt_limit(self, vmax: float, amax: float) -> float:
        nu = self.viscosity / self.rest_density
        return 0.125 * self.smoothing ** 2 / nu if nu > 0 else math.inf   # explicit eq. 11 (Morris et al.)

    def dt_limit_name(self, vmax: float, amax: float) -> str:
        return "viscous bound 0.125 h^2/nu (eq. 11 is explicit)"

    def _write_uniforms(self) -> None:
        u = self.uniforms
        FLUID_U.put(u, kernel=coefficient_values(self.smoothing), rest_density=self.rest_density,
                    viscosity=self.viscosity, gradient_factor=1.0)
        s = fluid_spacing(self) if self.swarm is not None and self.swarm.n else 0.5 * self.smoothing
        key = (round(s, 12), round(self.smoothing, 12))
        if key != getattr(self, "_ckey", None):
            self._cubic = cubic_values(self.smoothing, cubic_lattice_scale(s, self.smoothing))
            self._ckey = key
        IMPLICIT_U.pack(u, self, cubic=self._cubic)
        self.write_solver_uniforms(u)

    def write_solver_uniforms(self, u: Uniforms) -> None:
        """The solver's own values (its layout, from ``IMPLICIT_U.end``)."""

    def _boundaries(self, dt: float):
        """Let the boundary methods build what they need (mirrors of this step...) and fill the slots."""
        bs = self.boundaries
        for b in bs:
            b.prepare(self, dt)
        self._write_uniforms()
        sl = boundary_slots(self, bs, dt)
        return (*sl["bp"], *sl["mp"], *sl["ww"], *sl["mp_source"])

    def compression(self) -> tuple[float, float]:
        """(mean, max) of rho/rho0 - 1 over the agents above rest density, now."""
        s = self.swarm
        if s is None or s.n == 0:
            return 0.0, 0.0
        tot, cnt, mx = compression(s.f1, s.n, self.rest_density, self.ws.stats, backend.serial(s.n))
        return (tot / cnt if cnt > 0 else 0.0), mx

    def solver_stats(self) -> dict:
        return dict(self._stats)

    def kernel_np(self, r):
        """The solver's kernel W(r) in numpy (the cubic spline, lattice-scaled), for calibrations."""
        s = fluid_spacing(self) if self.swarm is not None and self.swarm.n else 0.5 * self.smoothing
        return cubic_lattice_scale(s, self.smoothing) * cubic_np(r, self.smoothing)


#: the entries every implicit solver adds after the fluid's (see :data:`U_SIZE`)
IMPLICIT_U = UniformLayout(ImplicitSolver, [
    "xsph",
    Derived("cubic", 3, "the cubic spline's 1/h and its lattice-scaled factors (isoflow.kernels.cubic_values)"),
], start=FLUID_U.block_size, size=U_SIZE)
