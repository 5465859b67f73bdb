"""DFSPH: divergence-free SPH, Bender & Koschier 2015 ("Divergence-free smoothed particle
hydrodynamics", SCA) and 2017 ("Divergence-free SPH for incompressible and viscous fluids", TVCG).

Two implicit pressure solvers keep the fluid incompressible with time steps
bounded only by the CFL condition on velocity, not by a sound speed:

* the **constant-density solver** (2017, section 4.2) makes the density
  predicted at the end of the step equal rho0,
* the **divergence-free solver** (section 4.1) makes the density's rate of
  change zero, which removes the springiness of explicit WCSPH.

Both use the factor of eq. 9 (2017), here written with ``k_i = kappa_i / rho_i``::

    1 / alpha_i = S_i . S_i + m_i sum_j m_j |grad W_ij|^2,   S_i = sum_j m_j grad W_ij + c g_b
    k_i = (rho*_i - rho0) alpha_i / dt^2            (constant density, eq. 11)
    k_i = (D rho_i / Dt) alpha_i / dt               (divergence, eq. 13)
    v_i -= dt [ sum_j m_j (k_i + k_j) grad W_ij + c k_i g_b ]      (eqs. 12, 14)

with the predicted density ``rho*_i = rho_i + dt sum_j m_j (v_i - v_j) . grad W_ij
+ dt c g_b . v_i`` (eq. 10). The walls push back with ``c`` = 1.5 times the agent's own k
(:data:`~isoflow.behaviors.solvers.incompressible.WALL_MIRROR`: between none of the walls' own
pressure and full mirroring), and the solves see the wall's share of the density change with
the same ``c``: the push is then the transpose of the rate (the pressures do no work beyond
-k d rho, Σ m_i k_i r_i). With the rate at ``g_b . v_i`` alone the push did work of its own,
(c - 1) k_i g_b . v_i, which the warm-started pressure's lag turned into energy: a resting
column on virtual particles bounced at dt 0.005 (its mean vertical speed swinging by 0.05 m/s,
measured; 0.001 now). The sums of the step (rho_i) are the walls' true share; only the
prediction within the step scales it. Both solves are Jacobi iterations over all agents at
once, each one pass for the velocity update and one for the residual (one
launch), until the mean compression residual over the fluid is below the
tolerance (at least ``min_iterations``), or ``max_iterations`` are spent: then
the stats say "not converged" and the step goes on. Only compression counts,
and pressures never fall below zero, so the free surface is not pulled in.
The tolerance is a density error per step (as SPlisHSPlasH's), so what it leaves as velocity
grows as the step shrinks: about tolerance x H / dt over a column of height H. Measured on a
resting column over wall weights: mean vertical speed 0.021 m/s rms at dt 0.0025 against 0.0027
at 0.005; tolerance 0.025 at dt 0.0025 gives 0.0043, 0.0125 gives 0.0014, while min_iterations 6
gives 0.020 and a full warm start 0.027 (all at omega 0.5; at 0.6: 0.0185 at dt 0.0025, 0.0024
at 0.005, tolerance 0.025 0.0095 and 0.0125 0.0017). Scaling the tolerance by the step's share
of the stage's stable step was tried: a sim.dt set small is that bound itself, so it changed
nothing there. A velocity tolerance (the tolerance in effect min(tolerance, 100 v dt / h)) was
tried too: at v = 0.01 m/s it did not stop the shimmer (0.016 m/s at dt 0.0025: the shimmer
falls steeply only below 0.025%), and since a CFL-bound step shrinks as the flow speeds up, it
tightens the solve in fast flows, where an absolute velocity error matters least.

**What the prediction misses** (measured; nothing adopted). Eq. 10 is first order in the step,
so the density the next step sums differs from the predicted rho*. In the dam break of ``isoflow
bench --only simtime`` (6,859 agents, CFL 0.4) at tolerance 0.05% the agents above rest ended at
0.136% mean compression where the solve had predicted 0.087%, which is why the bench needs
0.018% for 0.1% (SPlisHSPlasH's 0.05% gives it 0.10%). Per agent the miss is 0.3-0.45% rms in
the first layer at a wall, 0.17-0.26% in the second and 0.02% in the bulk (+0.011% on average
there: second order); at the walls it halves with the CFL number (first order), and an agent's
misses in consecutive steps correlate by 0.8 there. Its causes, each switched off in turn: the
walls' rate counted c times (with the true rate the first layer's miss fell to 0.14% rms but the
iterations rose from 2.3 to 3.2 and the total stayed at 0.140%) and eq. 18's collision response
(off, the second layer's systematic miss went, the first layer's grew). Tried: each solve aiming
at rho0 minus the agent's last miss (kept in a row). Fed back whole, it gave 0.076% against
0.118% at tolerance 0.025% (sampled every 0.1 s) but fed the walls' motion into their push: a
resting column bounced at dt 0.005. Without the walls' c part it gave 0.091% against 0.108% at
tolerance 0.022% (sampled every step; about 7% less work at 0.1%, nothing at 0.05%), but at dt
0.0025 a resting column's mean vertical speed swung by 0.016 m/s rms against 0.0014 (tolerance
0.0125%): a miss corrected within one step moves agents by about miss x h / dt. Clamped to the
tolerance it no longer shimmered and no longer helped. Not adopted; a wall model whose push is
the transpose of the true rate and that still rests the first layer half a spacing from the wall
(volume maps, Bender et al. 2019) would remove the first-order part at its source.

The update is a relaxed (``omega``, 0.6) projected Jacobi step on each agent's
total k of the step, ``k_i <- max(k_i + omega r_i alpha_i / dt^2, 0)``, as in
the authors' own implementation (SPlisHSPlasH) rather than the paper's sum of
non-negative increments: a pressure can fall again where its agent expands, so
a warm start that overshoots is taken back, never below zero (plain Jacobi,
omega = 1, diverges once pressures may fall: measured here). Measured on the dam break of
``isoflow bench --only simtime`` at tolerance 0.018%: omega 0.5 takes 4.83 density iterations a
step at 6,859 agents and 9.29 at 59,319; 0.6 takes 4.11 and 7.68 at the same compression (0.099%
and 0.082%, sampled every 0.1 s), about 10% less work per simulated second; 0.7 diverged at
59,319 agents (t = 0.109 s: the residual of a solve alternating and growing), 0.8 at 6,859. So a
solve watches its residual: once it climbs 25% above its best after two iterations, omega is
multiplied by 0.7 for the rest of that solve (``omega_backoffs`` in the stats). At 0.6 that
never happened in either dam break; at 0.7 and 0.8 both ran to the end (at 2-3x the iterations).
Warm starts
(2017, section 4.3) begin each solve from the previous step's pressures: the
density solve from every agent's k (mostly hydrostatic: the pressure itself
carries over between steps of another size), the divergence solve from the
impulse k dt of the agents that compress at the start. Both are kept in rows
of the swarm, so they follow the agents through the sort. Measured on a
resting column, half a warm start (the paper's choice for the increments)
needed 33 iterations a step against 2.

One substep, with the stage (see :mod:`isoflow.behaviors.solver`)::

    bin at x_n; rho_n, alpha_n, neighbour lists (begin)
    divergence-free solve on v_n (begin)
    non-pressure accelerations a: eq. 11 viscosity, XSPH, every other behavior
    v* = v_n + dt (a + g); constant-density solve on v* (finish)
    x_{n+1} = x_n + dt v*; v_{n+1} = v* (finish)

which is the loop of the 2017 paper's algorithm 1 started at its neighbourhood
update. The neighbour lists keep ``m_j grad W_ij`` of the step, so each
iteration is a gather of neighbour velocities (or k) against stored vectors.
The kernel is the cubic spline for the density and its own gradient (see
:mod:`isoflow.behaviors.solvers.incompressible`); the pressure reported in the
``pressure`` row is ``p_i = (k_i + k^v_i) rho_i^2``: both solves push the agents
over the step (at rest the divergence solve carries part of the weight).
"""
import math

import taichi as ti

from ...backend import REDUCE_BLOCK
from ...kernels import coeffs_from, cubic_from
from ...integrate import AMAX2, NONFINITE, VMAX2, flush_stats, reset_stats, stat_terms
from ...launch import cached
from ...params import Param
from ...uniforms import UniformLayout
from ...space import LANES, GridND, cell_group, cell_rows, grouped_by_cell, load_grid, reach
from ...swarm import NDI, ACC, AGE, DENSITY, IDX, ND1, ND3, POS, PRESSURE, VEL
from ...geometry.device import SDF3
from ..fluid import U as FLUID_U, UNI, ZTAB
from .incompressible import (B4, F1, GW, IMPLICIT_U, NBR, STATS, U_SIZE, V3, ImplicitSolver, boundary_terms, gather,
                             WALL_MIRROR, gather_chunk, gather_mirrors, ghost, heavy_block, serial)

vec3 = ti.math.vec3
vec4 = ti.math.vec4
#: the f1 rows DFSPH adds to its swarm: the warm starts of the two solves (k, and k dt)
ROW_KAPPA = "dfsph_kappa"
ROW_KAPPA_V = "dfsph_kappa_v"


@ti.func
def _finish_agent(i: ti.i32, xi: vec3, rho: ti.f32, S: vec3, Q: ti.f32, cnt: ti.i32, av: vec3, ax: vec3,
                  div: ti.f32, f3: ti.template(), f1: ti.template(), g: ti.template(), k: ti.template(),
                  cw: ti.template(), u: ti.template(), nbr: ti.template(), nn: ti.template(), gw: ti.template(),
                  alpha: ti.template(), bnd: ti.template(), viscous: ti.template(), w3: ti.template(),
                  use_bp: ti.template(), b3: ti.template(), b1: ti.template(), bcs: ti.template(),
                  use_mp: ti.template(), m3: ti.template(), m1: ti.template(), mcs: ti.template(),
                  use_ww: ti.template(), sdf: ti.template(), zt: ti.template(), mi: ti.template(), msrc: ti.i32,
                  divergence: ti.template(), kk: ti.template(), kvrow: ti.i32, dt: ti.f32, warm: ti.f32):
    """:func:`_begin_pass` for agent i after its fluid sums (:func:`gather`): the walls' terms,
    the factor, the rows; returns its neighbour count."""
    rb, gb, cb = boundary_terms(i, xi, u, g, k, use_bp, b3, b1, bcs, False, m3, m1, mcs, use_ww, sdf, zt,
                                mi, msrc)
    if ti.static(use_mp):   # mirrors as ghost agents in the lists
        mr, mS, mQ, mc, cnt2, mdiv = gather_mirrors(i, xi, cnt, m3, m1, mcs, mi, msrc, g, k, cw, nbr, gw, f3)
        cnt = cnt2
        div += mdiv
        rho += mr
        S += mS
        Q += mQ
        cb += mc * u[FLUID_U.mirror_friction] / u[FLUID_U.rest_density]
    rho += rb
    # the walls push back with WALL_MIRROR k_i and their share of the density change in the
    # solves is WALL_MIRROR g_b . v_i (see the module docstring): both use c g_b, kept in bnd
    gb *= WALL_MIRROR
    S += gb
    den = S.dot(S) + Q
    # an agent with (almost) no neighbours and no wall has no factor: den is ~(rho/h)^2 times
    # the neighbour count in a full neighbourhood
    alpha[i] = 1.0 / den if den > 1.0e-6 * rho * rho / k.h2 else 0.0
    f1[DENSITY, i] = rho
    nn[i] = cnt
    bnd[i] = vec4(gb[0], gb[1], gb[2], cb)
    if ti.static(divergence):
        # the divergence solve's warm start (see _iteration): the impulse of the last step for
        # the agents compressing now (D rho / Dt > 0, not at a free surface), none for the others
        k0 = 0.0
        if rho >= u[U.surface_density] * u[FLUID_U.rest_density] and div + gb.dot(f3[VEL, i]) > 0.0:
            k0 = warm * f1[kvrow, i] / dt
        kk[i] = k0
    acc = vec3(0.0)
    if ti.static(viscous):     # eq. 11 (with the walls' friction) and XSPH, rest volumes m_j / rho0
        rho0 = u[FLUID_U.rest_density]
        vi = f3[VEL, i]
        acc = (u[FLUID_U.viscosity] / rho0) * (av / rho0 - cb * vi)   # m_i m_j / rho0^2: symmetric, momentum kept
        w3[i] = (u[IMPLICIT_U.xsph] / rho0) * ax
    f3[ACC, i] = acc
    return cnt


@cached
@ti.kernel
def _begin_pass(f3: ND3, f1: ND1, n: ti.i32, cs: IDX, grid: GridND, u: UNI, nbr: NBR, nn: IDX, gw: GW,
                alpha: F1, bnd: B4, stats: STATS, viscous: ti.template(), w3: V3, serial: ti.template(),
                use_bp: ti.template(), b3: ND3, b1: ND1, bcs: IDX,
                use_mp: ti.template(), m3: ND3, m1: ND1, mcs: IDX,
                use_ww: ti.template(), sdf: SDF3, zt: ZTAB, mi: NDI, msrc: ti.i32,
                divergence: ti.template(), kk: F1, kvrow: ti.i32, dt: ti.f32, warm: ti.f32,
                by_cell: ti.template()) -> ti.i32:
    """rho_i (eq. 6 with the walls' share), the factor alpha_i, the neighbour lists with
    m_j grad W_ij, the walls' c g_b and friction; ``acc`` restarts with the viscous acceleration
    (eq. 11) and ``w3`` gets XSPH's velocity change (with ``viscous``). With ``divergence``, the
    divergence solve's warm start into ``kk`` from the row ``kvrow`` (the rate of compression is
    summed over the same neighbours: one pass less than a start of its own). Returns the largest
    neighbour count beyond the lists' width, or 0 (the lists then grow and the pass reruns).
    ``by_cell`` (the CPU, cells at least h): the first agent of each cell does the cell's agents
    in chunks of LANES that share its nine row ranges and test each candidate together
    (:func:`~isoflow.behaviors.solvers.incompressible.gather_chunk`: the same lists, the sums
    equal up to rounding; measured 0.8x the time of one agent a thread at 6.9k and 59k agents).
    Elsewhere one agent a thread, no reduction: in blocks of agents (one atomic a block) Taichi's
    CPU range-for gave this pass 1.5 ms more (measured)."""
    stats[0] = 0.0
    ti.loop_config(serialize=serial)
    for i in range(n):
        g = load_grid(grid)
        k = coeffs_from(u, FLUID_U.kernel)
        cw = cubic_from(u, IMPLICIT_U.cubic)
        first, last = i, i + 1
        most = 0
        if ti.static(by_cell):
            c, last = cell_group(cs, g, i, f3[POS, i])   # nothing to do unless i begins its cell
            if last > i and reach(k.h, g) == 1:
                B, E = cell_rows(cs, g, c, k.h)
                base = i
                while base < last:
                    rho, Sx, Sy, Sz, Q, cnt, avx, avy, avz, axx, axy, axz, dv = gather_chunk(
                        base, last, B, E, f3, f1, k, cw, nbr, gw, viscous, divergence)
                    for l in ti.static(range(LANES)):
                        a = base + l
                        if a < last:
                            got = _finish_agent(a, f3[POS, a], rho[l], vec3(Sx[l], Sy[l], Sz[l]), Q[l], cnt[l],
                                                vec3(avx[l], avy[l], avz[l]), vec3(axx[l], axy[l], axz[l]), dv[l],
                                                f3, f1, g, k, cw, u, nbr, nn, gw, alpha, bnd, viscous, w3,
                                                use_bp, b3, b1, bcs, use_mp, m3, m1, mcs, use_ww, sdf, zt, mi, msrc,
                                                divergence, kk, kvrow, dt, warm)
                            most = ti.max(most, got)
                    base += LANES
                last = i    # done
        for a in range(first, last):
            xa = f3[POS, a]
            rho, S, Q, cnt, av, ax, div = gather(a, xa, f3, f1, cs, g, k, cw, nbr, gw, True, viscous, divergence)
            got = _finish_agent(a, xa, rho, S, Q, cnt, av, ax, div, f3, f1, g, k, cw, u, nbr, nn, gw, alpha, bnd,
                                viscous, w3, use_bp, b3, b1, bcs, use_mp, m3, m1, mcs, use_ww, sdf, zt, mi, msrc,
                                divergence, kk, kvrow, dt, warm)
            most = ti.max(most, got)
        if most > nbr.shape[1]:      # an atomic only where a list overflows (rare; the lists then grow)
            ti.atomic_max(stats[0], ti.cast(most, ti.f32))
    return ti.cast(stats[0], ti.i32)


@ti.func
def _kick(f3: ti.template(), f1: ti.template(), n: ti.i32, nbr: ti.template(), nn: ti.template(),
          gw: ti.template(), bnd: ti.template(), kk: ti.template(), krow: ti.i32, dtp: ti.f32, dt: ti.f32,
          mirrors: ti.template(), serial: ti.template(), fresh: ti.template(), mi: ti.template(), msrc: ti.i32):
    """v_i -= dt [sum_j m_j (k_i + k_j) grad W_ij + c k_i g_b] (eqs. 12 and 14) for the pending
    changes k of the agents' pressures; the row ``krow`` sums them times ``dtp`` (1 for the
    density solve, dt for the divergence: what carries over to the next step's warm start), or
    with ``fresh`` (a solve's first kick) start it."""
    ti.loop_config(serialize=serial)
    for i in range(n):
        ki = kk[i]
        if ti.static(fresh):
            f1[krow, i] = ki * dtp
        else:
            f1[krow, i] += ki * dtp
        cnt = ti.min(nn[i], nbr.shape[1])
        b = bnd[i]
        a = ki * vec3(b[0], b[1], b[2])     # c k_i g_b (bnd holds c g_b)
        for t in range(cnt):
            j = nbr[i, t]
            if ti.static(mirrors):
                if j < 0:       # a mirror pushes with its agent's k
                    j = mi[msrc, -j - 1]
            a += (ki + kk[j]) * gw[i, t]
        f3[VEL, i] -= dt * a


@ti.func
def _residual(i: ti.i32, f3: ti.template(), f1: ti.template(), u: ti.template(), nbr: ti.template(),
              nn: ti.template(), gw: ti.template(), bnd: ti.template(), dt: ti.f32, density: ti.template(),
              mirrors: ti.template(), m3: ti.template(), mi: ti.template(), msrc: ti.i32):
    """Agent i's residual at the current velocities: the predicted compression rho* - rho0
    (``density``, eq. 10) or D rho / Dt dt (0 at a free surface)."""
    rho0 = u[FLUID_U.rest_density]
    vi = f3[VEL, i]
    cnt = ti.min(nn[i], nbr.shape[1])
    b = bnd[i]
    div = vi.dot(vec3(b[0], b[1], b[2]))
    for t in range(cnt):
        j = nbr[i, t]
        if ti.static(mirrors):
            vj = vec3(0.0)
            if j >= 0:
                vj = f3[VEL, j]
            else:           # a mirror: its agent's velocity, reflected in the wall
                _src, vj = ghost(j, f3, m3, mi, msrc)
            div += gw[i, t].dot(vi - vj)
        else:
            div += gw[i, t].dot(vi - f3[VEL, j])
    r = 0.0
    if ti.static(density):
        r = f1[DENSITY, i] + dt * div - rho0
    elif f1[DENSITY, i] >= u[U.surface_density] * rho0:
        r = div * dt
    return r


@cached
@ti.kernel
def _iteration(f3: ND3, f1: ND1, n: ti.i32, u: UNI, nbr: NBR, nn: IDX, gw: GW, alpha: F1, bnd: B4, kk: F1,
               krow: ti.i32, dt: ti.f32, dtp: ti.f32, density: ti.template(), start: ti.template(),
               warm: ti.f32, stats: STATS, block: ti.i32, mirrors: ti.template(), serial: ti.template(),
               fresh: ti.template(), m3: ND3, mi: NDI, msrc: ti.i32) -> ti.f32:
    """One Jacobi iteration of a solve, as one launch.

    With ``start`` (the density solve), the warm start: every agent gets ``warm`` times the
    previous step's pressure (the divergence solve's warm start is made by the begin pass, and
    its first iteration is ``fresh``: the kick restarts the row). Then the kick of the pending
    change of k (:func:`_kick`), then the residual r at the new velocities and the relaxed,
    projected Jacobi update of each agent's total k for the step:
    ``k_i <- max(k_i + omega r_i alpha_i / dt^2, 0)`` (eqs. 11 and 13, both r alpha / dt^2;
    the pressure may fall where an agent expands, never below zero), kept as the pending
    change for the next kick. Returns the sum of the positive residuals over the agents (the
    caller divides by n rho0)."""
    if ti.static(start):
        ti.loop_config(serialize=serial)
        for i in range(n):
            kk[i] = warm * f1[krow, i] / dtp
            f1[krow, i] = 0.0
    _kick(f3, f1, n, nbr, nn, gw, bnd, kk, krow, dtp, dt, mirrors, serial, fresh, mi, msrc)
    stats[1] = 0.0
    ti.loop_config(serialize=serial)
    for blk in range((n + block - 1) // block):
        omega = u[U.omega]
        tot = 0.0
        for i in range(blk * block, ti.min(n, (blk + 1) * block)):
            r = _residual(i, f3, f1, u, nbr, nn, gw, bnd, dt, density, mirrors, m3, mi, msrc)
            k_now = f1[krow, i] / dtp
            kk[i] = ti.max(k_now + omega * r * alpha[i] / (dt * dt), 0.0) - k_now
            tot += ti.max(r, 0.0)
        ti.atomic_add(stats[1], tot)
    return stats[1]


@cached
@ti.kernel
def _predict(f3: ND3, n: ti.i32, dt: ti.f32, gx: ti.f32, gy: ti.f32, gz: ti.f32, w3: V3, xsph: ti.template(),
             serial: ti.template()):
    """v* = v + dt (a + g) with the non-pressure accelerations of the step (and XSPH's change)."""
    g = vec3(gx, gy, gz)
    ti.loop_config(serialize=serial)
    for i in range(n):
        v = f3[VEL, i] + dt * (f3[ACC, i] + g)
        if ti.static(xsph):
            v += w3[i]
        f3[VEL, i] = v


@cached
@ti.kernel
def _drift(f3: ND3, f1: ND1, n: ti.i32, dt: ti.f32, gx: ti.f32, gy: ti.f32, gz: ti.f32, krow: ti.i32,
           kvrow: ti.i32, stats: STATS, serial: ti.template()) -> (ti.f32, ti.f32, ti.f32):
    """x += dt v; ages; the pressure row p = (k + k_v) rho^2 (the divergence solve's k_v carries
    part of the load at rest); stats (max |v|^2, max |a|^2 of the non-pressure accelerations,
    non-finite count)."""
    reset_stats(stats)
    ti.loop_config(serialize=serial)
    for blk in range((n + REDUCE_BLOCK - 1) // REDUCE_BLOCK):
        g = vec3(gx, gy, gz)
        vm, am, bad = 0.0, 0.0, 0.0
        for i in range(blk * REDUCE_BLOCK, ti.min(n, (blk + 1) * REDUCE_BLOCK)):
            v = f3[VEL, i]
            x = f3[POS, i] + dt * v
            f3[POS, i] = x
            f1[AGE, i] += dt
            rho = f1[DENSITY, i]
            f1[PRESSURE, i] = (f1[krow, i] + f1[kvrow, i] / dt) * rho * rho   # both solves' pushes
            a = f3[ACC, i] + g
            tv, ta, tb = stat_terms(x, v, a)
            vm, am, bad = ti.max(vm, tv), ti.max(am, ta), bad + tb
        flush_stats(stats, vm, am, bad)
    return stats[VMAX2], stats[AMAX2], stats[NONFINITE]


class DFSPH(ImplicitSolver):
    """Divergence-free SPH (Bender & Koschier 2015, 2017): incompressible water at CFL steps."""

    solver_name = "dfsph"
    adds = {ROW_KAPPA: (1, 0.0), ROW_KAPPA_V: (1, 0.0)}
    stats_doc = {**ImplicitSolver.stats_doc,
                 "divergence_iterations": "divergence-free solve iterations of the last substep",
                 "divergence_error": "its mean rate of compression times dt at the end, % of rho0",
                 "omega_backoffs": "times a solve of the last substep lowered omega (its residual grew)"}

    divergence = Param(True, doc="run the divergence-free solve (2017, section 4.1): no springiness")
    divergence_tolerance = Param(0.1, min=1e-4, max=10.0,
                                 doc="divergence solve: stop when the mean rate of compression times dt is "
                                     "below this (% of rho0)")
    max_divergence_iterations = Param(100, min=1, max=10000, doc="divergence solve: at most this many iterations")
    omega = Param(0.6, min=0.05, max=1.0,
                  doc="weight of the relaxed Jacobi update of the pressures (1: plain Jacobi, which can diverge "
                      "once pressures may fall); a solve whose residual grows lowers it for its remaining "
                      "iterations")
    warm_start = Param(True, doc="start each solve from the previous step's pressures (2017, section 4.3)")
    surface_density = Param(0.8, min=0.0, max=1.0,
                            doc="divergence solve: agents below this density (in rho0, walls included) are at a "
                                "free surface and left alone")

    _mirrors = False     # mirror particles take part (set by begin)
    #: the share of the previous step's pressures each solve starts from
    WARM_DENSITY = 0.9
    WARM_DIVERGENCE = 1.0
    #: the divergence solve iterates at least once after its warm start, as the authors' code does
    #: (measured: none when the warm start already meets the tolerance is 6-9% faster in the dam
    #: break, but its mean compression rises from 0.145% to 0.165%)
    MIN_DIVERGENCE_ITERATIONS = 1
    #: a solve whose residual climbs this far above its best (after two iterations) is diverging:
    #: omega is multiplied by BACKOFF for the rest of it, never below MIN_OMEGA
    BACKOFF_GROWTH = 1.25
    BACKOFF = 0.7
    MIN_OMEGA = 0.1

    def write_solver_uniforms(self, u) -> None:
        U.pack(u, self)

    # -- the substep ---------------------------------------------------------------
    def begin(self, dt: float) -> None:
        s = self.swarm
        if s.n == 0 or not self.enabled:
            self._stats = {"iterations": 0, "divergence_iterations": 0, "density_error": 0.0, "converged": True}
            return
        sp = s.space
        if sp is None:
            raise RuntimeError(f"fluid {self.param_prefix!r}: its swarm is in no space")
        slots = self._boundaries(dt)
        self._mirrors = bool(slots[4])        # the mirror slot is in use: its ghosts are in the lists
        self._ghosts = (slots[5], slots[11], slots[12])   # the mirrors, their agents' row, its index
        u = self.uniforms.sync()
        ws = self.ws
        ws.ensure(s.capacity)
        ser = serial(s.n)
        cs = sp.cell_start(s)
        while True:
            most = _begin_pass(s.f3, s.f1, s.n, cs, sp.grid, u, ws["nbr"], ws["nn"], ws["gw"], ws["alpha"],
                               ws["bnd"], ws.stats, self._viscous(), ws["v3"], ser, *slots,
                               bool(self.divergence), ws["k"], s.attrs[ROW_KAPPA_V].row, dt,
                               self.WARM_DIVERGENCE if self.warm_start else 0.0, grouped_by_cell())
            if most <= ws.cap:
                break
            ws.ensure(s.capacity, grow_to=most)
        self._stats = {"iterations": 0, "divergence_iterations": 0, "density_error": 0.0,
                       "divergence_error": 0.0, "converged": True, "omega_backoffs": 0}
        if self.divergence:
            it, err = self._solve(dt, density=False)
            self._stats["divergence_iterations"] = it
            self._stats["divergence_error"] = err

    def _viscous(self) -> bool:
        return self.viscosity > 0 or self.xsph > 0

    def apply(self, dt: float) -> None:
        """Nothing more: the non-pressure forces of the fluid itself (eq. 11 viscosity with the
        walls' friction, XSPH) are summed by the begin pass, which visits the same neighbours."""

    def finish(self, dt: float, g):
        s = self.swarm
        ws = self.ws
        if s.n == 0 or not ws.arrays:
            return 0.0, 0.0, 0.0
        ser = serial(s.n)
        _predict(s.f3, s.n, dt, *g, ws["v3"], self.xsph > 0, ser)
        it, err = self._solve(dt, density=True)
        self._stats["iterations"] = it
        self._stats["density_error"] = err
        return _drift(s.f3, s.f1, s.n, dt, *g, s.attrs[ROW_KAPPA].row, s.attrs[ROW_KAPPA_V].row, ws.stats, ser)

    def _solve(self, dt: float, density: bool):
        """Jacobi iterations of one solve; returns (iterations, mean residual in % of rho0)."""
        s = self.swarm
        ws = self.ws
        ser = serial(s.n)
        u = self.uniforms.sync()
        row = s.attrs[ROW_KAPPA if density else ROW_KAPPA_V].row
        if density:
            tol, lo, hi = self.tolerance, self.min_iterations, self.max_iterations
        else:
            tol, lo, hi = self.divergence_tolerance, self.MIN_DIVERGENCE_ITERATIONS, self.max_divergence_iterations
        lo = min(lo, hi)
        kk = ws["k"]
        # the warm-start rows keep what carries over between steps of another size: the pressure
        # itself (k) for the density solve (mostly hydrostatic), the impulse (k dt) for the divergence
        dtp = 1.0 if density else dt
        scale = 100.0 / (s.n * self.rest_density)
        warm = (self.WARM_DENSITY if density else self.WARM_DIVERGENCE) if self.warm_start else 0.0
        omega = float(self.omega)
        U.put(self.uniforms, omega=omega)     # an earlier solve may have backed it off
        u = self.uniforms.sync()              # (uploads only if it did)
        best = math.inf
        it = 0
        while True:
            err = _iteration(s.f3, s.f1, s.n, u, ws["nbr"], ws["nn"], ws["gw"], ws["alpha"], ws["bnd"], kk, row,
                             dt, dtp, density, density and it == 0, warm, ws.stats, heavy_block(), self._mirrors, ser,
                             not density and it == 0, *self._ghosts) * scale
            if (err <= tol and it >= lo) or it >= hi:
                break
            # relaxed Jacobi diverges where omega is too large for the system: its highest mode flips
            # sign every iteration and grows, so the residual climbs back above its best; then omega
            # backs off for the rest of this solve (see the omega Param)
            if err < best:
                best = err
            elif it >= 2 and err > self.BACKOFF_GROWTH * best and omega > self.MIN_OMEGA:
                omega = max(omega * self.BACKOFF, self.MIN_OMEGA)
                U.put(self.uniforms, omega=omega)
                u = self.uniforms.sync()
                self._stats["omega_backoffs"] += 1
                best = err
            it += 1
        if err > tol:
            self._stats["converged"] = False
            self.unconverged += 1
        return it, err


#: DFSPH's own uniforms: the free-surface density of the divergence solve (agents below it, in
#: rho0 with the walls, are left alone: a deficient neighbourhood makes D rho / Dt meaningless)
#: and the weight of the relaxed Jacobi update
U = UniformLayout(DFSPH, ["surface_density", "omega"], start=IMPLICIT_U.end, size=U_SIZE)
