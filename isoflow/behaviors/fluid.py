"""SPH fluid: Müller, Charypar & Gross 2003, as derived in ISO report sections 2-3.

Two data-parallel passes over the swarm, each visiting the neighbours within
the smoothing length ``h`` through the grid space:

1. **density and pressure**
   ``rho_i = sum_j m_j W_poly6(x_i - x_j)`` (eq. 6 with eq. 13), optionally
   Shepard-normalised by ``sum_j (m_j / rho_j) W_ij`` with this step's summation
   densities rho_j (section 2.1; a second neighbour pass), then an
   equation of state: ``p = k (rho - rho0)`` (eq. 9, ``eos = "linear"``) or
   Tait ``p = B ((rho / rho0)^gamma - 1)`` (eq. 10, ``eos = "tait"``, gamma = 7).

2. **forces**, as accelerations
   pressure, the symmetrised eq. 8 with the spiky gradient (eq. 14)::

       a_i^p = - sum_j m_j (p_i / rho_i^2 + p_j / rho_j^2) grad W_spiky(x_i - x_j)

   This sum approximates ``grad p / rho``, so it *is* the acceleration: the
   ISO report labels it ``-grad p`` and then divides by rho again (eq. 12); we apply
   eq. 12 (``a = f / rho``) to the viscosity force density only. Viscosity,
   eq. 11 with the viscosity kernel's Laplacian (eq. 15)::

       a_i^v = (mu / rho_i) sum_j m_j (v_j - v_i) / rho_j  lap W_visc(x_i - x_j)

   Both terms are antisymmetric in (i, j) after multiplying by m_i, so the
   internal forces conserve linear momentum exactly (up to float rounding).

Boundaries (:mod:`isoflow.behaviors.boundary`) plug into the same two passes:
boundary particles of type I and mirror particles of type II are extra
neighbour sets of the same space; wall weight functions add tabulated terms
looked up by the distance to the wall. Gravity is its own behavior
(:class:`isoflow.behaviors.forces.Gravity`).
"""
import math

import numpy as np
import taichi as ti

from .. import backend
from ..kernels import coefficient_values, coeffs_from, poly6, spiky_grad, viscosity_lap
from ..errors import ParamError
from ..params import Param
from ..space import (LANES, GridND, cell_coord, cell_group, cell_rows, chunk_lanes, grouped_by_cell, load_grid,
                     reach, row_range, row_span, vecL)
from ..swarm import DENSITY, IDX, MASS, ND1, ND3, POS, PRESSURE, VEL, ACC
from ..geometry.device import SDF3, sdf_info, sdf_value, sdf_value_normal
from ..uniforms import Derived, UniformLayout, Uniforms
from .base import Behavior
from .solver import FluidSolver
from ..launch import cached

vec3 = ti.math.vec3
ivec3 = ti.math.ivec3

# -- the fluid's uniform block: its layout ``U`` is generated from the Params after the class Fluid
FluidParams = ti.types.struct(rho0=ti.f32, stiffness=ti.f32, gamma=ti.f32, eos=ti.i32, clamp=ti.i32,
                              mu=ti.f32)
BoundaryParams = ti.types.struct(D=ti.f32, r0=ti.f32, lj=ti.i32, mirror_pressure=ti.i32, friction=ti.f32,
                                 rho0=ti.f32)
#: wall weight tables Z(d) for d in [0, dmax], as volume sums of a wall lattice (rows):
#: ZR = sum V_w W_poly6, ZG = |sum V_w grad W_spiky . n|, ZV = sum V_w lap W_visc
WallParams = ti.types.struct(dmax=ti.f32, inv_dd=ti.f32, nz=ti.i32, push_d=ti.f32, push=ti.i32,
                             pgrad=ti.i32, friction=ti.f32)
ZTAB = ti.types.ndarray(dtype=ti.f32, ndim=2)
UNI = ti.types.ndarray(dtype=ti.f32, ndim=1)
NBR = ti.types.ndarray(dtype=ti.i32, ndim=2)
vec9 = ti.types.vector(9, ti.f32)
AUX = ti.types.ndarray(dtype=vec9, ndim=1)
#: neighbours recorded per agent by the density pass for the force pass
MAX_LISTED = 64
#: candidates one chunk of the cell-grouped passes records for the force pass (beyond them it scans the cells)
MAX_CHUNK_LISTED = 96
ZR, ZG, ZV = 0, 1, 2

# The passes' arguments: f3 and f1 are a swarm's vec3 and scalar rows (isoflow.swarm), cs its cell starts,
# g the grid, k the kernel constants; virtual3, virtual1, virtual_cells the same of the type-I boundary
# particles (slot "bp"), mirror3, mirror1, mirror_cells of the mirror particles ("mp"); sdf the walls'
# distance grid, sdf_grid where it lies, wall_tables the wall weight tables Z(d) and wall their constants
# ("ww"); fluid and virtual the fluid's and the boundary particles' constants from the uniform block.


@ti.func
def fluid_params(u: ti.template()) -> FluidParams:
    return FluidParams(rho0=u[U.rest_density], stiffness=u[U.stiffness], gamma=u[U.gamma],
                       eos=ti.cast(u[U.eos], ti.i32), clamp=ti.cast(u[U.clamp_pressure], ti.i32), mu=u[U.viscosity])


@ti.func
def boundary_params(u: ti.template()) -> BoundaryParams:
    return BoundaryParams(D=u[U.virtual_strength], r0=u[U.virtual_r0], lj=ti.cast(u[U.virtual_repulsion], ti.i32),
                          mirror_pressure=ti.cast(u[U.virtual_mirror_pressure], ti.i32), friction=u[U.virtual_friction],
                          rho0=u[U.rest_density])


@ti.func
def wall_params(u: ti.template()) -> WallParams:
    return WallParams(dmax=u[U.wall_table_range], inv_dd=u[U.wall_table_inv_step],
                      nz=ti.cast(u[U.wall_table_samples], ti.i32), push_d=u[U.wall_push_distance],
                      push=ti.cast(u[U.wall_push], ti.i32), pgrad=ti.cast(u[U.wall_pressure_term], ti.i32),
                      friction=u[U.wall_friction])


@ti.func
def ztable(wall_tables: ti.template(), wall: ti.template(), row: ti.i32, d: ti.f32) -> ti.f32:
    """Linear interpolation of wall weight table ``row`` at wall distance ``d``."""
    v = 0.0
    if d < wall.dmax:
        f = ti.max(d, 0.0) * wall.inv_dd
        k = ti.min(ti.cast(f, ti.i32), wall.nz - 2)
        t = f - k
        v = (1.0 - t) * wall_tables[row, k] + t * wall_tables[row, k + 1]
    return v


@ti.func
def _eos(rho: ti.f32, fluid: ti.template()) -> ti.f32:
    p = 0.0
    if fluid.eos == 0:
        p = fluid.stiffness * (rho - fluid.rho0)                                   # eq. 9
    else:
        p = fluid.stiffness * (ti.pow(ti.max(rho, 0.0) / fluid.rho0, fluid.gamma) - 1.0)  # eq. 10
    if fluid.clamp and p < 0.0:
        p = 0.0
    return p


@ti.func
def _neighbour_sum(xi: vec3, x3: ti.template(), x1: ti.template(), cs: ti.template(), g: ti.template(),
                   k: ti.template(), volume: ti.template(), rho0: ti.f32) -> ti.f32:
    """sum_j m_j W(x_i - x_j) (eq. 6), or with ``volume`` sum_j m_j / rho_j W (rho_j from the
    DENSITY row; rho0 if that is 0)."""
    acc = 0.0
    c = cell_coord(xi, g)
    R = reach(k.h, g)
    for dz, dy in ti.ndrange((-R, R + 1), (-R, R + 1)):
        b, e = row_range(cs, g, c, dy, dz, R)
        for j in range(b, e):
            d = xi - x3[POS, j]
            r2 = d.dot(d)
            if r2 < k.h2:
                w = poly6(r2, k) * x1[MASS, j]
                if ti.static(volume):
                    rj = x1[DENSITY, j]
                    w /= rj if rj > 0.0 else rho0
                acc += w
    return acc


@ti.func
def _row_density(i: ti.i32, xi: vec3, b: ti.i32, e: ti.i32, f3: ti.template(), f1: ti.template(),
                 k: ti.template(), nbr: ti.template(), acc: ti.f32, cnt: ti.i32):
    """eq. 6 over the agents ``b .. e-1`` of one row, recording the neighbours j != i for the
    force pass (at most ``nbr.shape[1]``; the count is kept even beyond, and the force pass
    then scans the cells)."""
    cap = nbr.shape[1]
    for j in range(b, e):
        d = xi - f3[POS, j]
        r2 = d.dot(d)
        if r2 < k.h2:
            acc += poly6(r2, k) * f1[MASS, j]
            if j != i:
                if cnt < cap:
                    nbr[i, cnt] = j
                cnt += 1
    return acc, cnt


@ti.func
def _density_and_list(i: ti.i32, xi: vec3, f3: ti.template(), f1: ti.template(), cs: ti.template(),
                      g: ti.template(), k: ti.template(), nbr: ti.template(), nn: ti.template()) -> ti.f32:
    """eq. 6 over the fluid within ``h`` of agent i, its neighbour list into ``nbr`` and ``nn``."""
    acc = 0.0
    cnt = 0
    c = cell_coord(xi, g)
    R = reach(k.h, g)
    for dz, dy in ti.ndrange((-R, R + 1), (-R, R + 1)):
        b, e = row_span(cs, g, c, xi[0], k.h, dy, dz)
        acc, cnt = _row_density(i, xi, b, e, f3, f1, k, nbr, acc, cnt)
    nn[i] = cnt
    return acc


@ti.func
def _total(i: ti.i32, xi: vec3, f3: ti.template(), f1: ti.template(), cs: ti.template(), g: ti.template(),
           k: ti.template(), fluid: ti.template(), volume: ti.template(), nbr: ti.template(), nn: ti.template(),
           use_bp: ti.template(), virtual3: ti.template(), virtual1: ti.template(), virtual_cells: ti.template(),
           use_mp: ti.template(), mirror3: ti.template(), mirror1: ti.template(), mirror_cells: ti.template(),
           use_ww: ti.template(), sdf: ti.template(), sdf_grid: ti.template(), wall_tables: ti.template(),
           wall: ti.template()) -> ti.f32:
    """Density (eq. 6, and eq. 16's wall term) or, with ``volume``, the Shepard sum of volumes.
    Boundary and mirror particles count with the rest density in the volume sum."""
    acc = 0.0
    if ti.static(volume):
        acc = _neighbour_sum(xi, f3, f1, cs, g, k, volume, fluid.rho0)
    else:
        acc = _density_and_list(i, xi, f3, f1, cs, g, k, nbr, nn)
    return _boundary_density(acc, xi, fluid, volume, g, k, use_bp, virtual3, virtual1, virtual_cells,
                             use_mp, mirror3, mirror1, mirror_cells, use_ww, sdf, sdf_grid, wall_tables, wall)


@ti.func
def _boundary_density(fluid_sum: ti.f32, xi: vec3, fluid: ti.template(), volume: ti.template(), g: ti.template(),
                      k: ti.template(),
                      use_bp: ti.template(), virtual3: ti.template(), virtual1: ti.template(),
                      virtual_cells: ti.template(),
                      use_mp: ti.template(), mirror3: ti.template(), mirror1: ti.template(),
                      mirror_cells: ti.template(),
                      use_ww: ti.template(), sdf: ti.template(), sdf_grid: ti.template(), wall_tables: ti.template(),
                      wall: ti.template()) -> ti.f32:
    """``fluid_sum`` plus the boundary methods' share of the density (or, with ``volume``, of the
    Shepard sum)."""
    acc = fluid_sum
    scale = 1.0 / fluid.rho0 if ti.static(volume) else 1.0
    if ti.static(use_bp):
        acc += _neighbour_sum(xi, virtual3, virtual1, virtual_cells, g, k, False, fluid.rho0) * scale
    if ti.static(use_mp):
        acc += _neighbour_sum(xi, mirror3, mirror1, mirror_cells, g, k, False, fluid.rho0) * scale
    if ti.static(use_ww):
        acc += fluid.rho0 * ztable(wall_tables, wall, ZR, sdf_value(sdf, sdf_grid, xi)) * scale
    return acc


@ti.func
def _store_density(i: ti.i32, rho: ti.f32, f3: ti.template(), f1: ti.template(), fluid: ti.template(),
                   eos: ti.template(), aux: ti.template()):
    f1[DENSITY, i] = rho
    if ti.static(eos):
        pr = _eos(rho, fluid)
        f1[PRESSURE, i] = pr
        aux[i] = _aux(f3[POS, i], f3[VEL, i], f1[MASS, i], rho, pr)


@ti.func
def _chunk_density(base: ti.i32, last: ti.i32, B: ti.template(), E: ti.template(), f3: ti.template(),
                   f1: ti.template(), k: ti.template(), lists: ti.template(), counts: ti.template()) -> vecL:
    """eq. 6 for up to LANES agents of one cell at once, one lane each: every candidate of the
    cell's rows is loaded once and tested against all lanes (missing lanes sit far away).
    Each candidate within ``h`` of some lane is recorded for the force pass in row ``base`` of
    ``lists`` (past the row's capacity the stores land in its last column and the count runs
    on; then the force pass scans the cells). No per-lane mask: there a candidate beyond ``h``
    of a lane adds exactly zero to that lane's sums. poly6's constant is applied once at the end."""
    X, Y, Z = chunk_lanes(base, last, f3, POS, 1.0e10)
    acc = vecL(0.0)
    cnt = 0
    cap = lists.shape[1] - 1
    for r in ti.static(range(9)):
        for j in range(B[r], E[r]):
            pj = f3[POS, j]
            dx, dy, dz = X - pj[0], Y - pj[1], Z - pj[2]
            q = ti.max(k.h2 - (dx * dx + dy * dy + dz * dz), 0.0)   # (h^2 - r^2) inside, 0 beyond
            acc += q * q * q * f1[MASS, j]
            near = q[0]
            for l in ti.static(range(1, LANES)):
                near = ti.max(near, q[l])
            lists[base, ti.min(cnt, cap)] = j
            cnt += ti.cast(near > 0.0, ti.i32)
    counts[base] = cnt
    return acc * k.poly6


@ti.func
def _chunk_pair_sums(base: ti.i32, last: ti.i32, nm: ti.i32, f3: ti.template(), aux: ti.template(),
                     k: ti.template(), lists: ti.template()):
    """:func:`_listed_pair_sums` for the lanes of a chunk over its ``nm`` recorded candidates:
    rows 0-2 sum m_j grad W, rows 3-5 sum (m p / rho^2)_j grad W, rows 6-8 sum (m / rho)_j
    lap W (v_j - v_i); one column per lane. A candidate beyond ``h`` of a lane has ``h - r``
    clamped to 0, so both kernels' terms are exactly zero there; r = 0 (the lane itself) is
    skipped as in :func:`_listed_pair_sums`."""
    X, Y, Z = chunk_lanes(base, last, f3, POS, 1.0e10)
    VX, VY, VZ = chunk_lanes(base, last, f3, VEL, 0.0)
    smx, smy, smz = vecL(0.0), vecL(0.0), vecL(0.0)
    spx, spy, spz = vecL(0.0), vecL(0.0), vecL(0.0)
    avx, avy, avz = vecL(0.0), vecL(0.0), vecL(0.0)
    for t in range(nm):
        a = aux[lists[base, t]]
        dx, dy, dz = X - a[0], Y - a[1], Z - a[2]
        r2 = dx * dx + dy * dy + dz * dz
        rl = ti.sqrt(ti.max(r2, 1.0e-30))
        d = ti.select(r2 > 0.0, ti.max(k.h - rl, 0.0), 0.0)
        gc = -3.0 * k.spiky * d * d / rl      # spiky_grad / r
        lap = a[8] * (k.visc_lap * d)         # (m / rho)_j viscosity_lap
        gx, gy, gz = gc * dx, gc * dy, gc * dz
        smx += a[6] * gx
        smy += a[6] * gy
        smz += a[6] * gz
        spx += a[7] * gx
        spy += a[7] * gy
        spz += a[7] * gz
        avx += lap * (a[3] - VX)
        avy += lap * (a[4] - VY)
        avz += lap * (a[5] - VZ)
    return ti.Matrix.rows([smx, smy, smz, spx, spy, spz, avx, avy, avz])


@ti.func
def _pass_constants(grid: ti.template(), u: ti.template()):
    """The grid, kernel coefficients, fluid, distance-field and wall-weight constants."""
    return load_grid(grid), coeffs_from(u, U.kernel), fluid_params(u), sdf_info(u, U.sdf), wall_params(u)


@cached
@ti.kernel
def _density_pass(f3: ND3, f1: ND1, n: ti.i32, cs: IDX, grid: GridND, u: UNI, serial: ti.template(),
                  by_cell: ti.template(), eos: ti.template(), nbr: NBR, nn: IDX, aux: AUX,
                  use_bp: ti.template(), virtual3: ND3, virtual1: ND1, virtual_cells: IDX,
                  use_mp: ti.template(), mirror3: ND3, mirror1: ND1, mirror_cells: IDX,
                  use_ww: ti.template(), sdf: SDF3, wall_tables: ZTAB):
    """rho_i (eq. 6) into the DENSITY row, and with ``eos`` the pressure (eq. 9 or 10).

    ``by_cell`` (the CPU): the first agent of each cell does all the cell's agents, which share
    one set of row ranges (:func:`isoflow.space.cell_rows`) when the cells are at least ``h``,
    in chunks of LANES agents that test each candidate together (:func:`_chunk_density`).
    ``nbr`` then holds one row of recorded candidates per chunk. Elsewhere (GPUs, where one
    thread per agent keeps the warps even, or cells finer than ``h``) each agent looks its
    rows up itself and ``nbr`` holds its neighbours. The same sums either way, in the same
    order, up to float rounding.

    The constants are read inside the agent loop. Read before it, Taichi keeps them in its
    global temporaries, and the pair loops reload each one through three pointers for every
    candidate (a store to the neighbour list may alias them); read inside, they stay in
    registers. Measured single-threaded at 7k agents: -6% for this pass, -50% for the
    force pass."""
    ti.loop_config(serialize=serial)
    for i in range(n):
        g, k, fluid, sdf_grid, wall = _pass_constants(grid, u)
        first, last = i, i + 1
        if ti.static(by_cell):
            c, last = cell_group(cs, g, i, f3[POS, i])   # nothing to do unless i begins its cell
            if last > i and reach(k.h, g) == 1:
                B, E = cell_rows(cs, g, c, k.h)
                base = i
                while base < last:
                    acc = _chunk_density(base, last, B, E, f3, f1, k, nbr, nn)
                    for l in range(LANES):
                        a = base + l
                        if a < last:
                            rho = _boundary_density(acc[l], f3[POS, a], fluid, False, g, k,
                                                    use_bp, virtual3, virtual1, virtual_cells,
                                                    use_mp, mirror3, mirror1, mirror_cells,
                                                    use_ww, sdf, sdf_grid, wall_tables, wall)
                            _store_density(a, rho, f3, f1, fluid, eos, aux)
                    base += LANES
                last = i    # done
        for a in range(first, last):
            rho = _total(a, f3[POS, a], f3, f1, cs, g, k, fluid, False, nbr, nn,
                         use_bp, virtual3, virtual1, virtual_cells, use_mp, mirror3, mirror1, mirror_cells,
                         use_ww, sdf, sdf_grid, wall_tables, wall)
            _store_density(a, rho, f3, f1, fluid, eos, aux)


@cached
@ti.kernel
def _shepard_pass(f3: ND3, f1: ND1, n: ti.i32, cs: IDX, grid: GridND, u: UNI, serial: ti.template(),
                  out: ti.types.ndarray(dtype=ti.f32, ndim=1), nbr: NBR, nn: IDX, aux: AUX,
                  use_bp: ti.template(), virtual3: ND3, virtual1: ND1, virtual_cells: IDX,
                  use_mp: ti.template(), mirror3: ND3, mirror1: ND1, mirror_cells: IDX,
                  use_ww: ti.template(), sdf: SDF3, wall_tables: ZTAB):
    """Shepard normalisation (ISO report section 2.1): rho_i / sum_j (m_j / rho_j) W_ij with the raw
    summation densities of this step, then the pressure."""
    ti.loop_config(serialize=serial)
    for i in range(n):
        g, k, fluid, sdf_grid, wall = _pass_constants(grid, u)  # per agent, into registers (see _density_pass)
        vol = _total(i, f3[POS, i], f3, f1, cs, g, k, fluid, True, nbr, nn, use_bp, virtual3, virtual1, virtual_cells,
                     use_mp, mirror3, mirror1, mirror_cells, use_ww, sdf, sdf_grid, wall_tables, wall)
        out[i] = f1[DENSITY, i] / vol if vol > 1e-6 else f1[DENSITY, i]
    ti.loop_config(serialize=serial)
    for i in range(n):
        fluid = fluid_params(u)
        pr = _eos(out[i], fluid)
        f1[DENSITY, i] = out[i]
        f1[PRESSURE, i] = pr
        aux[i] = _aux(f3[POS, i], f3[VEL, i], f1[MASS, i], out[i], pr)


@ti.func
def _pair_sums(xi: vec3, vi: vec3, pti: ti.f32, i: ti.i32, skip_self: ti.template(), x3: ti.template(),
               x1: ti.template(), cs: ti.template(), g: ti.template(), k: ti.template()):
    """sum m_j (p_i/rho_i^2 + p_j/rho_j^2) grad W  and  sum m_j (v_j - v_i)/rho_j lap W."""
    ap = vec3(0.0)
    av = vec3(0.0)
    c = cell_coord(xi, g)
    R = reach(k.h, g)
    for dz, dy in ti.ndrange((-R, R + 1), (-R, R + 1)):
        b, e = row_range(cs, g, c, dy, dz, R)
        for j in range(b, e):
            if ti.static(skip_self):
                if j == i:
                    continue
            d = xi - x3[POS, j]
            r2 = d.dot(d)
            if 0.0 < r2 < k.h2:
                rl = ti.sqrt(r2)
                m = x1[MASS, j]
                rj = x1[DENSITY, j]
                ap += m * (pti + x1[PRESSURE, j] / (rj * rj)) * spiky_grad(d, rl, k)
                av += (m / rj * viscosity_lap(rl, k)) * (x3[VEL, j] - vi)
    return ap, av


@ti.func
def _aux(x: vec3, v: vec3, m: ti.f32, rho: ti.f32, p: ti.f32) -> vec9:
    """All the force pass needs of a neighbour in one record (one cache line instead of five
    arrays, no divisions in the pair loop): x, v, m, m p / rho^2, m / rho."""
    return vec9(x[0], x[1], x[2], v[0], v[1], v[2], m, m * p / (rho * rho), m / rho)


@ti.func
def _listed_pair_sums(xi: vec3, vi: vec3, pti: ti.f32, i: ti.i32, f3: ti.template(), aux: ti.template(),
                      k: ti.template(), nbr: ti.template(), cnt: ti.i32):
    """:func:`_pair_sums` over the neighbours the density pass recorded, with their ``aux``:
    sum m_j (p_i/rho_i^2 + p_j/rho_j^2) grad W = (p_i/rho_i^2) sum m_j grad W + sum (m_j p_j/rho_j^2) grad W."""
    sm = vec3(0.0)
    sp = vec3(0.0)
    av = vec3(0.0)
    for t in range(cnt):
        a = aux[nbr[i, t]]
        d = xi - vec3(a[0], a[1], a[2])
        r2 = d.dot(d)
        if 0.0 < r2 < k.h2:
            rl = ti.sqrt(r2)
            gw = spiky_grad(d, rl, k)
            sm += a[6] * gw
            sp += a[7] * gw
            av += (a[8] * viscosity_lap(rl, k)) * (vec3(a[3], a[4], a[5]) - vi)
    return pti * sm + sp, av


@ti.func
def _boundary_sums(xi: vec3, vi: vec3, pti: ti.f32, virtual3: ti.template(), virtual1: ti.template(),
                   virtual_cells: ti.template(), g: ti.template(), k: ti.template(), virtual: ti.template()):
    """Type-I boundary particles: mirrored (or zero) pressure, friction, eq. 7 repulsion."""
    ap = vec3(0.0)
    av = vec3(0.0)
    alj = vec3(0.0)
    c = cell_coord(xi, g)
    rad = ti.max(k.h, virtual.r0 if virtual.lj else 0.0)
    R = reach(rad, g)
    r02 = virtual.r0 * virtual.r0
    for dz, dy in ti.ndrange((-R, R + 1), (-R, R + 1)):
        b, e = row_range(virtual_cells, g, c, dy, dz, R)
        for j in range(b, e):
            d = xi - virtual3[POS, j]
            r2 = d.dot(d)
            if 0.0 < r2 < k.h2:
                rl = ti.sqrt(r2)
                m = virtual1[MASS, j]
                pb = pti if virtual.mirror_pressure else 0.0
                ap += m * (pti + pb) * spiky_grad(d, rl, k)
                av += (m / virtual.rho0 * viscosity_lap(rl, k) * virtual.friction) * (virtual3[VEL, j] - vi)
            if virtual.lj and 0.0 < r2 < r02:
                # eq. 7: D ((r0/r)^12 - (r0/r)^4) x_ij / r^2, as an acceleration, with r >= r0/2
                # (the force is capped there: an explicit step cannot resolve r^-13 any closer)
                rc2 = ti.max(r2, 0.25 * r02)
                q2 = r02 / rc2
                q4 = q2 * q2
                alj += virtual.D * (q4 * q4 * q4 - q4) / ti.sqrt(rc2 * r2) * d
    return ap, av, alj


@ti.func
def _force_finish(i: ti.i32, xi: vec3, vi: vec3, rhoi: ti.f32, pti: ti.f32, ap: vec3, av: vec3, f3: ti.template(),
                  u: ti.template(), g: ti.template(), k: ti.template(), fluid: ti.template(), virtual: ti.template(),
                  use_bp: ti.template(), virtual3: ti.template(), virtual1: ti.template(), virtual_cells: ti.template(),
                  use_mp: ti.template(), mirror3: ti.template(), mirror1: ti.template(), mirror_cells: ti.template(),
                  use_ww: ti.template(), sdf: ti.template(), sdf_grid: ti.template(), wall_tables: ti.template(),
                  wall: ti.template()):
    """The boundary methods' terms, then eq. 8 and eq. 11/12 as accelerations."""
    extra = vec3(0.0)
    if ti.static(use_bp):
        bap, bav, blj = _boundary_sums(xi, vi, pti, virtual3, virtual1, virtual_cells, g, k, virtual)
        ap += bap
        av += bav
        extra += blj
    if ti.static(use_mp):
        map_, mav = _pair_sums(xi, vi, pti, i, False, mirror3, mirror1, mirror_cells, g, k)
        ap += map_
        av += mav
    if ti.static(use_ww):
        phi, nrm = sdf_value_normal(sdf, sdf_grid, xi)
        if phi < wall.dmax:
            # wall particles lie along -n: the spiky-gradient sum points along -n
            if wall.pgrad:
                ap -= 2.0 * pti * fluid.rho0 * ztable(wall_tables, wall, ZG, phi) * nrm
            av -= ztable(wall_tables, wall, ZV, phi) * wall.friction * vi
    f3[ACC, i] += -u[U.gradient_factor] * ap + (fluid.mu / rhoi) * av + extra


@cached
@ti.kernel
def _force_pass(f3: ND3, f1: ND1, n: ti.i32, cs: IDX, grid: GridND, u: UNI, serial: ti.template(),
                by_cell: ti.template(), nbr: NBR, nn: IDX, aux: AUX,
                use_bp: ti.template(), virtual3: ND3, virtual1: ND1, virtual_cells: IDX,
                use_mp: ti.template(), mirror3: ND3, mirror1: ND1, mirror_cells: IDX,
                use_ww: ti.template(), sdf: SDF3, wall_tables: ZTAB):
    """Pressure (eq. 8) and viscosity (eqs. 11, 12) over the neighbours the density pass
    recorded in ``nbr`` (laid out as ``by_cell`` says: see :func:`_density_pass`)."""
    virtual = boundary_params(u)  # outside the loop: in registers it made type I walls 2x slower (measured)
    ti.loop_config(serialize=serial)
    for i in range(n):
        g, k, fluid, sdf_grid, wall = _pass_constants(grid, u)  # per agent, into registers (see _density_pass)
        first, last = i, i + 1
        if ti.static(by_cell):
            _c, last = cell_group(cs, g, i, f3[POS, i])   # nothing to do unless i begins its cell
            if last > i and reach(k.h, g) == 1:
                base = i
                while base < last:
                    nm = nn[base]
                    S = ti.Matrix.zero(ti.f32, 9, LANES)
                    if nm < nbr.shape[1]:
                        S = _chunk_pair_sums(base, last, nm, f3, aux, k, nbr)
                    for l in range(LANES):
                        a = base + l
                        if a < last:
                            xa, va = f3[POS, a], f3[VEL, a]
                            rhoa = f1[DENSITY, a]
                            pta = f1[PRESSURE, a] / (rhoa * rhoa)
                            ap, av = vec3(0.0), vec3(0.0)
                            if nm < nbr.shape[1]:
                                ap = pta * vec3(S[0, l], S[1, l], S[2, l]) + vec3(S[3, l], S[4, l], S[5, l])
                                av = vec3(S[6, l], S[7, l], S[8, l])
                            else:   # more candidates than the row holds (a compressed spot)
                                ap, av = _pair_sums(xa, va, pta, a, True, f3, f1, cs, g, k)
                            _force_finish(a, xa, va, rhoa, pta, ap, av, f3, u, g, k, fluid, virtual,
                                          use_bp, virtual3, virtual1, virtual_cells,
                                          use_mp, mirror3, mirror1, mirror_cells,
                                          use_ww, sdf, sdf_grid, wall_tables, wall)
                    base += LANES
                last = i    # done
        for a in range(first, last):
            xa, va = f3[POS, a], f3[VEL, a]
            rhoa = f1[DENSITY, a]
            pta = f1[PRESSURE, a] / (rhoa * rhoa)
            ap, av = vec3(0.0), vec3(0.0)
            cnt = nn[a]
            if cnt <= nbr.shape[1]:
                ap, av = _listed_pair_sums(xa, va, pta, a, f3, aux, k, nbr, cnt)
            else:   # more neighbours than the list holds (a compressed spot): scan the cells
                ap, av = _pair_sums(xa, va, pta, a, True, f3, f1, cs, g, k)
            _force_finish(a, xa, va, rhoa, pta, ap, av, f3, u, g, k, fluid, virtual,
                          use_bp, virtual3, virtual1, virtual_cells, use_mp, mirror3, mirror1, mirror_cells,
                          use_ww, sdf, sdf_grid, wall_tables, wall)


_DUMMY: dict = {}


def dummies():
    """Tiny placeholder arrays for the boundary slots a fluid does not use."""
    if not _DUMMY:
        _DUMMY["f3"] = ti.Vector.ndarray(3, ti.f32, (8, 1))
        _DUMMY["f1"] = ti.ndarray(ti.f32, (8, 1))
        _DUMMY["cs"] = ti.ndarray(ti.i32, 4)
        _DUMMY["sdf"] = ti.ndarray(ti.f32, (2, 2, 2))
        _DUMMY["zt"] = ti.ndarray(ti.f32, (3, 2))
        _DUMMY["rho"] = ti.ndarray(ti.f32, 1)
        _DUMMY["i1"] = ti.ndarray(ti.i32, (1, 8))
    return _DUMMY


def boundary_slots(fluid, boundaries: list, dt: float) -> dict:
    """The kernels' boundary slots (``bp``, ``mp``, ``ww``) filled by the boundary methods taking
    part (each writes its uniforms into ``fluid.uniforms`` too); unused slots get placeholders."""
    d = dummies()
    slots = {"bp": (False, d["f3"], d["f1"], d["cs"]),
             "mp": (False, d["f3"], d["f1"], d["cs"]),
             "ww": (False, d["sdf"], d["zt"]),
             "mp_source": (d["i1"], 0)}     # the mirrors' agents (the implicit solvers' own-mirror term)
    for b in boundaries:
        got = b.fluid_slots(fluid, dt)
        clash = set(got) & {k for k, v in slots.items() if v[0] is True}
        if clash:
            raise ParamError(f"swarm {fluid.swarm.name!r}: two boundary behaviors use the same "
                             f"slot ({', '.join(clash)}); keep one of each method")
        slots.update(got)
    return slots


class FluidBoundary(Behavior):
    """Base of boundary methods that take part in the fluid's two passes.

    ``fluid_slots`` returns the arrays for the kernels' slots (``"bp"``: boundary
    particles type I, ``"mp"``: mirror particles type II, ``"ww"``: wall weight
    tables) and writes the method's values into the fluid's uniform block;
    ``prepare`` runs before the density pass, ``after_density`` between the
    passes, ``after_forces`` after them.
    """

    #: the method's particles are made from the agents' positions (mirrors): a solver that moves
    #: agents within its step (PBF) calls ``prepare`` again before each of its density passes
    follows_agents = False

    def fluid_slots(self, fluid: "Fluid", dt: float) -> dict:
        return {}

    def prepare(self, fluid: "Fluid", dt: float) -> None:
        pass

    def after_density(self, fluid: "Fluid") -> None:
        pass

    def after_forces(self, fluid: "Fluid", dt: float) -> None:
        pass


class Fluid(FluidSolver):
    """SPH fluid of Müller et al. 2003 (ISO report sections 2-3): density, pressure, viscosity.

    The ``wcsph`` solver: explicit weakly compressible SPH under the stage's integrator."""

    solver_name = "wcsph"
    reads = ("pos", "vel", "mass")
    writes = ("density", "pressure", "acc")

    eos = Param("tait", choices=("linear", "tait"), doc="equation of state: linear eq. 9 or Tait eq. 10")
    stiffness = Param(50000.0, min=0.0, max=1e12, doc="k of eq. 9 or B of eq. 10 (pressure units)")
    gamma = Param(7.0, min=1.0, max=10.0, doc="exponent gamma of the Tait equation, eq. 10")
    normalize_density = Param(False, doc="Shepard-normalise the density (section 2.1)")
    gradient_correction = Param(True, doc="scale grad W so the pressure gradient is exact on the rest lattice "
                                          "(1/C, C = 0.947 at h = 2 spacings)")
    clamp_pressure = Param(True, doc="clamp negative pressure to 0 (no tensile clumping at free surfaces)")

    def __init__(self, name=None, enabled=True, **params):
        super().__init__(name, enabled, **params)
        self._rho = None
        self._nbr = None
        self._nn = None
        self._aux = None
        self._gkey = None
        self._gfactor = 1.0
        self.uniforms = Uniforms(U)

    # -- stepping ------------------------------------------------------------
    def length_scale(self):
        return self.smoothing

    def sound_speed(self) -> float:
        """c = sqrt(dp/drho) at rest: sqrt(k) for eq. 9, sqrt(B gamma / rho0) for eq. 10."""
        if self.eos == "linear":
            return math.sqrt(self.stiffness)
        return math.sqrt(self.stiffness * self.gamma / self.rest_density)

    def dt_limit(self, vmax: float, amax: float) -> float:
        h = self.smoothing
        cfl = self.stage.sim.cfl if self.stage is not None else 0.4
        dt = cfl * h / (self.sound_speed() + vmax + 1e-12)
        nu = self.viscosity / self.rest_density
        if nu > 0:
            dt = min(dt, 0.125 * h * h / nu)  # Morris et al., ISO report section 4.1.4
        return dt

    def dt_limit_name(self, vmax: float, amax: float) -> str:
        h = self.smoothing
        cfl = self.stage.sim.cfl if self.stage is not None else 0.4
        nu = self.viscosity / self.rest_density
        sound = cfl * h / (self.sound_speed() + vmax + 1e-12)
        return "viscous bound 0.125 h^2/nu" if nu > 0 and 0.125 * h * h / nu < sound else "sound speed bound"

    def gradient_factor(self) -> float:
        """1/C with C = -(1/3) sum_j V_j r_ij . grad W_spiky over the rest lattice (1 when off).

        The spiky gradient summed over a lattice of spacing s is not first-order
        consistent: a linear pressure field's SPH gradient is C times too small
        (C = 0.947 at h = 2 s, 0.954 at 2.5 s, 0.991 at 2.8 s), so a settled column
        would carry 1/C too much pressure (the "particle inconsistency" of the ISO
        report, section 2.1.2). One constant factor restores consistency on the lattice
        and keeps the pair forces antisymmetric (momentum is still conserved).
        The spacing is estimated as (m / rho0)^(1/3) of the swarm's median agent.
        """
        if not self.gradient_correction or self.swarm is None or self.swarm.n == 0:
            return 1.0
        m = self.swarm.median_mass()
        key = (round(self.smoothing, 12), round(m, 15), round(self.rest_density, 9))
        if key != self._gkey:
            s = (m / self.rest_density) ** (1.0 / 3.0)
            c = lattice_gradient_consistency(s, self.smoothing)
            self._gfactor = 1.0 / c if c > 0.5 else 1.0
            self._gkey = key
        return self._gfactor

    def _write_uniforms(self) -> None:
        U.pack(self.uniforms, self, kernel=coefficient_values(self.smoothing), gradient_factor=self.gradient_factor())

    def _slots(self, boundaries: list, dt: float) -> dict:
        return boundary_slots(self, boundaries, dt)

    def apply(self, dt: float) -> None:
        s = self.swarm
        sp = s.space
        if sp is None:
            raise RuntimeError(f"fluid {self.param_prefix!r}: its swarm is in no space")
        if s.n == 0:
            return
        boundaries = self.boundaries
        for b in boundaries:
            b.prepare(self, dt)
        self._write_uniforms()
        sl = self._slots(boundaries, dt)
        u = self.uniforms.sync()
        bp, mp, ww = sl["bp"], sl["mp"], sl["ww"]
        cs = sp.cell_start(s)
        serial = backend.serial(s.n, heavy=True)
        shepard = bool(self.normalize_density)
        by_cell = grouped_by_cell()
        cols = MAX_CHUNK_LISTED + 1 if by_cell else MAX_LISTED   # +1: the column that takes the overflow
        if self._nbr is None or self._nbr.shape[0] < s.capacity or self._nbr.shape[1] != cols:
            self._nbr = ti.ndarray(ti.i32, (s.capacity, cols))
            self._nn = ti.ndarray(ti.i32, s.capacity)
            self._aux = ti.Vector.ndarray(9, ti.f32, s.capacity)
        nbr, nn, aux = self._nbr, self._nn, self._aux
        _density_pass(s.f3, s.f1, s.n, cs, sp.grid, u, serial, by_cell, not shepard, nbr, nn, aux,
                      *bp, *mp, *ww)
        if shepard:
            if self._rho is None or self._rho.shape[0] < s.capacity:
                self._rho = ti.ndarray(ti.f32, s.capacity)
            _shepard_pass(s.f3, s.f1, s.n, cs, sp.grid, u, serial, self._rho, nbr, nn, aux, *bp, *mp, *ww)
        for b in boundaries:
            b.after_density(self)
        _force_pass(s.f3, s.f1, s.n, cs, sp.grid, u, serial, by_cell, nbr, nn, aux, *bp, *mp, *ww)
        for b in boundaries:
            b.after_forces(self, dt)


#: The fluid's uniform block (see :class:`isoflow.uniforms.UniformLayout`): the Fluid's own values, then the
#: boundary methods' (written by them in ``fluid_slots``; the implicit solvers use the same entries and put
#: their own values after :data:`U_SIZE`). Kernels read ``u[U.rest_density]``.
U_SIZE = 48
U = UniformLayout(Fluid, [
    Derived("kernel", 6, "h, h^2 and the constants of eqs. 13-15 (isoflow.kernels.coefficient_values)"),
    "rest_density", "stiffness", "gamma", "eos", "clamp_pressure", "viscosity",
    Derived("gradient_factor", 1, "1/C of the lattice gradient consistency (Fluid.gradient_factor)"),
    # type-I boundary particles: eq. 7's D and r0, repulsion on, pressure mirrored, friction; their density share
    Derived("virtual_strength", 1, "D of eq. 7", writer="VirtualParticles"),
    Derived("virtual_r0", 1, "r0 of eq. 7", writer="VirtualParticles"),
    Derived("virtual_repulsion", 1, "eq. 7's repulsion on (1) or off (0)", writer="VirtualParticles"),
    Derived("virtual_mirror_pressure", 1, "the wall takes the agent's pressure (1) or none (0)",
            writer="VirtualParticles"),
    Derived("virtual_friction", 1, "the wall's share of the viscosity", writer="VirtualParticles"),
    Derived("virtual_density_scale", 1, "the scale of their density share in the implicit solvers",
            writer="VirtualParticles"),
    # mirror particles: their drag in the implicit solvers (2 no-slip, 0 free-slip)
    Derived("mirror_friction", 1, "2 for a no-slip wall, 0 free-slip (implicit solvers)", writer="MirrorParticles"),
    # wall weights: table range and step, eq. 18 distance and switch, pressure term, friction
    Derived("wall_table_range", 1, "the tables' range dmax (h)", writer="WallWeights"),
    Derived("wall_table_inv_step", 1, "1 / the tables' step", writer="WallWeights"),
    Derived("wall_table_samples", 1, "samples per table", writer="WallWeights"),
    Derived("wall_push_distance", 1, "eq. 18's distance", writer="WallWeights"),
    Derived("wall_push", 1, "eq. 18's push-back on (1) or off (0)", writer="WallWeights"),
    Derived("wall_pressure_term", 1, "the wall's pressure term on (1) or off (0)", writer="WallWeights"),
    Derived("wall_friction", 1, "the wall's share of the viscosity", writer="WallWeights"),
    Derived("sdf", 8, "signed distance grid: origin (3), cell, 1/cell, dims (3) (isoflow.sdf.sdf_info)",
            writer="WallWeights"),
], size=U_SIZE)


def lattice_density(spacing: float, h: float, mass: float) -> float:
    """Density (eq. 6) at an interior agent of an infinite cubic lattice: m sum_j W_poly6."""
    m = int(math.ceil(h / spacing))
    tot = 0.0
    c = 315.0 / (64.0 * math.pi * h ** 9)
    for i in range(-m, m + 1):
        for j in range(-m, m + 1):
            for l in range(-m, m + 1):
                r2 = spacing * spacing * (i * i + j * j + l * l)
                if r2 < h * h:
                    tot += c * (h * h - r2) ** 3
    return mass * tot


def lattice_gradient_consistency(spacing: float, h: float) -> float:
    """C = -(1/3) sum_j V r_j dW_spiky/dr over a cubic lattice, with V = 1 / sum_j W_poly6."""
    m = int(math.ceil(h / spacing))
    ax = spacing * np.arange(-m, m + 1)
    g = np.stack(np.meshgrid(ax, ax, ax, indexing="ij"), -1).reshape(-1, 3)
    r = np.linalg.norm(g, axis=1)
    inside = r < h
    w = np.where(inside, 315.0 / (64.0 * math.pi * h ** 9) * (h * h - r * r) ** 3, 0.0)
    dw = np.where(inside & (r > 0), -45.0 / (math.pi * h ** 6) * (h - r) ** 2, 0.0)
    return float(-(r * dw).sum() / (3.0 * w.sum()))


def block_mass(rest_density: float, spacing: float, h: float) -> float:
    """Agent mass that gives an interior lattice agent exactly ``rest_density``."""
    return rest_density / lattice_density(spacing, h, 1.0)
