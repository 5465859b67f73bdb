"""Flocking: Reynolds' boids (1987) and steering behaviors (1999), data-parallel.

One :class:`Flock` behavior holds every rule, evaluated in **one** kernel pass
over the swarm that visits each agent's neighbours once through the grid space
(the ``row_range`` pattern of :mod:`isoflow.space`, never all pairs):

=============  ==================================================================
rule           steering acceleration (each truncated to ``max_force``, then weighted)
=============  ==================================================================
separation     Reynolds 1999's repulsion from neighbours closer than
               ``separation_radius``: ``g r_s sum_j (x_i - x_j) / |x_i - x_j|^2``
               with ``g = agility * max_speed`` (one neighbour at ``r_s`` gives g)
alignment      ``agility * (d - v_i)`` with d the neighbours' mean velocity
               direction (within ``alignment_radius``) at the agent's own speed:
               it turns the agent, cruise sets the speed
cohesion       flock centring (Reynolds 1987): ``g (c_i - x_i) / r_c``, toward the
               centroid ``c_i`` of the neighbours within ``r_c = cohesion_radius``
cruise         speed control: ``agility * (cruise_speed - |v|)`` along the heading
seek / flee    desired velocity toward / away from a point at ``max_speed``
               (flee only within ``flee_radius``)
arrive         seek that slows down inside ``arrive_radius``
wander         seek a point on a sphere ahead of the agent that random-walks
               (Reynolds 1999; the sphere point is a swarm row ``wander``,
               advanced in ``after_step`` by :mod:`isoflow.rng`)
containment    back inside the world box (``world = "box"``) and/or away from
               the solids of a signed distance field (:meth:`Flock.set_sdf`),
               probed ``lookahead`` seconds ahead (obstacle avoidance)
=============  ==================================================================

The 1999 steering behaviors steer toward a desired velocity ``d``: Reynolds'
``truncate(d - v, max_force)``, written as a rate, ``truncate(agility * (d - v),
max_force)``, so that it does not depend on the step size (Reynolds' per-frame
form is ``agility = 1/dt``). Separation and cohesion are forces instead (a
desired velocity minus v would brake every bird that steers sideways: flocks
crawl at min_speed), and cruise keeps the speed. The steering of each rule is
multiplied by its weight and **added to the acceleration row ``acc``**:
steering is a force per unit mass, composes with gravity, force fields and the
fluid, and is integrated by the stage's integrator like any force. Speed limits
are not forces: ``after_step`` clamps every agent's speed into
``[min_speed, max_speed]`` after the integrator's kick.

Neighbours must be inside the field of view: a cone of full angle ``fov``
degrees around the agent's velocity (agents at rest see all around).

Containment has priority: its urgency ``q`` in [0, 1] (how deep the probe
``x + v * lookahead`` is in the ``margin`` band of a wall or solid) fades every
other rule by ``1 - q``. It *turns* agents (a lateral acceleration toward the
heading ``h + 2 q n``, n the wall's inward normal taken at the agent) rather than
braking them, which ``min_speed`` would undo; head-on agents turn to a side of
their own. With an SDF and ``hard_wall``, an agent that still ends a step inside
a solid is projected back onto its surface (its inward velocity removed).

Worlds (``world``): ``open`` (no bounds), ``box`` (a soft box: steering back
from within ``margin`` of the walls of ``bounds_lo .. bounds_hi``) or
``wrap`` (periodic box: positions are wrapped in ``after_step`` and the
neighbour search **is** periodic: an agent within the largest radius of a face
also searches around its periodic images, so the flock has no seams; the box
must be at least twice the largest radius on every axis). The grid space need
not know the box (its grid clamps; the images are searched explicitly), but a
wrap world gives the box as bounds to a space that has none and bins the flock
alone, which saves the per-step bounding box.

Agents whose ``size`` is 0 get ``size``; with ``color_by`` the color row
follows the speed or the heading (shaders read both rows).
"""
import math

import numpy as np
import taichi as ti

from .. import backend
from ..errors import ParamError
from ..params import Param
from ..space import (GRID_LEN, LANES, GridND, cell_coord, cell_group, cell_rows, chunk_lanes, grouped_by_cell, load_grid,
                     reach, row_range, vecL)
from ..swarm import ACC, COLOR, ID, IDX, ND1, ND3, NDI, POS, SIZE, VEL
from ..uniforms import Derived, UniformLayout, Uniforms
from .. import rng
from .base import Behavior
from ..geometry.device import SDF3, DistanceGrid, sdf_direction, sdf_info, sdf_normal, sdf_value
from .fluid import UNI
from ..launch import cached

vec3 = ti.math.vec3

# -- uniform block: its layout ``U`` is generated from the Params after the class Flock

WORLDS = ("open", "box", "wrap")
COLOR_BY = ("none", "speed", "heading")


@ti.func
def truncate(v: vec3, m: ti.f32) -> vec3:
    """v shortened to length m if longer (Reynolds' truncate)."""
    out = v
    l2 = v.dot(v)
    if l2 > m * m:
        out = v * (m / ti.sqrt(l2))
    return out


@ti.func
def steer(desired: vec3, v: vec3, agility: ti.f32, fmax: ti.f32) -> vec3:
    """Steering acceleration toward a desired velocity."""
    return truncate(agility * (desired - v), fmax)


@ti.func
def toward(d: vec3, speed: ti.f32) -> vec3:
    """d scaled to length ``speed`` (zero if d is zero)."""
    out = vec3(0.0)
    l2 = d.dot(d)
    if l2 > 1e-24:
        out = d * (speed / ti.sqrt(l2))
    return out


@ti.func
def _u3(u: ti.template(), at: ti.template()) -> vec3:
    return vec3(u[at], u[at + 1], u[at + 2])


@ti.func
def contain_steer(v: vec3, n: vec3, q: ti.f32, vmin: ti.f32, vmax: ti.f32, agility: ti.f32, fmax: ti.f32,
                  side: vec3) -> vec3:
    """Steering away from a wall of inward normal n with urgency q in [0, 1].

    The desired heading is ``h + 2 q n`` (heading in, leaning toward the agent's own
    ``side``, a per-agent random unit vector made perpendicular to h, so that head-on agents
    turn too). A moving agent *turns* toward it: lateral acceleration
    ``agility * |v| * angle`` (an angular rate, smooth as the angle closes: no bang-bang),
    and slows down by at most ``q/2`` of its speed while heading in, never below
    ``min_speed``; braking alone cannot save an agent that ``min_speed`` keeps going. An
    agent at rest is pushed out along n. The sum is truncated to ``max_force``.
    """
    sp = v.norm()
    a = vec3(0.0)
    if sp < 1e-3:
        a = truncate(agility * (n * (q * vmax) - v), fmax)
    else:
        h = v / sp
        hn = h.dot(n)
        sperp = side - side.dot(h) * h
        d = h + (2.0 * q) * n + (0.3 * q * ti.max(0.0, -hn)) * sperp
        dl = d.norm()
        if dl > 1e-9:
            d /= dl
            lat = d - d.dot(h) * h
            ll = lat.norm()
            if ll > 1e-9:
                ang = ti.atan2(ll, d.dot(h))
                a += (lat / ll) * ti.min(fmax, agility * sp * ang)
        target = ti.max(vmin, sp * (1.0 - 0.5 * q * ti.max(0.0, -hn)))
        a += h * (agility * ti.min(target - sp, 0.0))
        a = truncate(a, fmax)
    return a


@ti.func
def box_push(x: vec3, lo: vec3, hi: vec3, margin: ti.f32) -> vec3:
    """Sum over axes of the (positive) depth into the margin band of the box walls, in margins."""
    p = vec3(0.0)
    for d in ti.static(range(3)):
        if x[d] < lo[d] + margin:
            p[d] += (lo[d] + margin - x[d]) / margin
        if x[d] > hi[d] - margin:
            p[d] -= (x[d] - hi[d] + margin) / margin
    return p


@ti.func
def _heading(v: vec3, cosf: ti.f32):
    """Speed, heading (x if at rest) and whether the agent sees all around (at rest, or fov 360)."""
    sp = v.norm()
    hd = vec3(1.0, 0.0, 0.0)
    if sp > 1e-6:
        hd = v / sp
    return sp, hd, sp <= 1e-6 or cosf <= -1.0


@ti.func
def _image_sums(i: ti.i32, xi: vec3, hd: vec3, see_all: ti.i32, skip_main: ti.template(), f3: ti.template(),
                cs: ti.template(), g: ti.template(), u: ti.template()):
    """The neighbour sums of agent i (separation, alignment, cohesion and their counts) over
    the grid rows around it and, in a wrap world, around its periodic images within the
    largest radius of a face; with ``skip_main`` the images only (the cell-grouped pass did
    the agent itself).

    Branch-free: whether a candidate is a neighbour is a coin toss for the branch predictor;
    masks and an unconditional (streaming) velocity load cost less than the mispredictions."""
    sep_r2 = u[U.separation_radius] * u[U.separation_radius]
    ali_r2 = u[U.alignment_radius] * u[U.alignment_radius]
    coh_r2 = u[U.cohesion_radius] * u[U.cohesion_radius]
    rmax = u[U.reach]
    cosf = u[U.cos_fov]
    cos2 = cosf * cosf
    world = ti.cast(u[U.world], ti.i32)
    lo = _u3(u, U.bounds_lo)
    hi = _u3(u, U.bounds_hi)
    L = hi - lo
    nsh = 27 if world == 2 else 1
    sep = vec3(0.0)
    ali = vec3(0.0)
    coh = vec3(0.0)
    nsep, nali, ncoh = 0.0, 0.0, 0.0
    if rmax > 0.0:
        for s in range(nsh):
            sh = vec3(0.0)
            ok = True
            main = nsh == 1 or s == 13
            if ti.static(skip_main):
                ok = not main
            if nsh == 27:
                for d in ti.static(range(3)):
                    o = (s // (3 ** d)) % 3 - 1
                    if o == 1:
                        ok = ok and xi[d] < lo[d] + rmax
                        sh[d] = L[d]
                    elif o == -1:
                        ok = ok and xi[d] > hi[d] - rmax
                        sh[d] = -L[d]
            me = i if main else -1
            if ok:
                xq = xi + sh
                c = cell_coord(xq, g)
                R = reach(rmax, g)
                for dz, dy in ti.ndrange((-R, R + 1), (-R, R + 1)):
                    b, e = row_range(cs, g, c, dy, dz, R)
                    for j in range(b, e):
                        dv = f3[POS, j] - xq
                        vj = f3[VEL, j]
                        r2 = dv.dot(dv)
                        dh = dv.dot(hd)
                        # in the cone: dh >= cosf * |dv|, without the square root
                        wide = (dh >= 0.0) | (dh * dh <= cos2 * r2)      # cosf < 0 (fov > 180)
                        narrow = (dh >= 0.0) & (dh * dh >= cos2 * r2)    # cosf >= 0
                        vis = ti.select(see_all | ti.select(cosf < 0.0, wide, narrow), 1.0, 0.0)
                        vis = ti.select(j == me, 0.0, vis)                # not itself
                        ms = ti.select((r2 < sep_r2) & (r2 > 1e-20), vis, 0.0)
                        ma = ti.select(r2 < ali_r2, vis, 0.0)
                        mc = ti.select(r2 < coh_r2, vis, 0.0)
                        sep -= (ms / (r2 + 1e-30)) * dv
                        ali += ma * vj
                        coh += mc * dv
                        nsep += ms
                        nali += ma
                        ncoh += mc
    return sep, ali, coh, nsep, nali, ncoh


@ti.func
def _chunk_sums(base: ti.i32, last: ti.i32, B: ti.template(), E: ti.template(), f3: ti.template(),
                u: ti.template()):
    """:func:`_image_sums` (the agents themselves, not their periodic images) for up to LANES
    agents of one cell at once, one lane each, over the cell's nine rows: each candidate is
    loaded once and tested against every lane. Rows 0-2 separation, 3-5 alignment, 6-8
    cohesion, 9-11 their counts; one column per lane."""
    sep_r2 = u[U.separation_radius] * u[U.separation_radius]
    ali_r2 = u[U.alignment_radius] * u[U.alignment_radius]
    coh_r2 = u[U.cohesion_radius] * u[U.cohesion_radius]
    cosf = u[U.cos_fov]
    cos2 = cosf * cosf
    X, Y, Z = chunk_lanes(base, last, f3, POS, 1.0e10)
    HX, HY, HZ = vecL(1.0), vecL(0.0), vecL(0.0)
    see = ti.Vector([0] * LANES, ti.i32)
    me = ti.Vector([-1] * LANES, ti.i32)
    for l in ti.static(range(LANES)):
        if base + l < last:
            _sp, hd, see_all = _heading(f3[VEL, base + l], cosf)
            HX[l], HY[l], HZ[l] = hd[0], hd[1], hd[2]
            see[l] = ti.cast(see_all, ti.i32)
            me[l] = base + l
    sx, sy, sz = vecL(0.0), vecL(0.0), vecL(0.0)
    ax, ay, az = vecL(0.0), vecL(0.0), vecL(0.0)
    cx, cy, cz = vecL(0.0), vecL(0.0), vecL(0.0)
    nsep, nali, ncoh = vecL(0.0), vecL(0.0), vecL(0.0)
    for r in ti.static(range(9)):
        for j in range(B[r], E[r]):
            pj = f3[POS, j]
            vj = f3[VEL, j]
            dx, dy, dz = pj[0] - X, pj[1] - Y, pj[2] - Z
            r2 = dx * dx + dy * dy + dz * dz
            dh = dx * HX + dy * HY + dz * HZ
            wide = (dh >= 0.0) | (dh * dh <= cos2 * r2)
            narrow = (dh >= 0.0) & (dh * dh >= cos2 * r2)
            cone = narrow
            if cosf < 0.0:
                cone = wide
            vis = ti.select((see != 0) | cone, 1.0, 0.0)
            vis = ti.select(me == j, 0.0, vis)
            ms = ti.select((r2 < sep_r2) & (r2 > 1e-20), vis, 0.0)
            ma = ti.select(r2 < ali_r2, vis, 0.0)
            mc = ti.select(r2 < coh_r2, vis, 0.0)
            w = ms / (r2 + 1e-30)
            sx -= w * dx
            sy -= w * dy
            sz -= w * dz
            ax += ma * vj[0]
            ay += ma * vj[1]
            az += ma * vj[2]
            cx += mc * dx
            cy += mc * dy
            cz += mc * dz
            nsep += ms
            nali += ma
            ncoh += mc
    return ti.Matrix.rows([sx, sy, sz, ax, ay, az, cx, cy, cz, nsep, nali, ncoh])


@cached
@ti.kernel
def _steer_pass(f3: ND3, i1: NDI, n: ti.i32, cs: IDX, grid: GridND, u: UNI, sdf: SDF3, wander_row: ti.i32,
                seed: ti.i32, serial: ti.template(), by_cell: ti.template()):
    """Steering of every rule into acc: a pure function of the state (priming is harmless).

    ``by_cell`` (the CPU): the first agent of each cell does the cell's agents, in chunks that
    share the cell's rows (:func:`_chunk_sums`), then each agent's periodic images alone.
    Elsewhere each agent searches its own rows. The same sums up to float rounding."""
    ti.loop_config(serialize=serial)
    for i in range(n):
        # constants read per agent stay in registers (see fluid._density_pass)
        g = load_grid(grid)
        rmax = u[U.reach]
        first, last = i, i + 1
        if ti.static(by_cell):
            if rmax > 0.0:
                c, last = cell_group(cs, g, i, f3[POS, i])   # nothing to do unless i begins its cell
                if last > i and reach(rmax, g) == 1:
                    B, E = cell_rows(cs, g, c, rmax)
                    base = i
                    while base < last:
                        S = _chunk_sums(base, last, B, E, f3, u)
                        for l in range(LANES):
                            a = base + l
                            if a < last:
                                xa, va = f3[POS, a], f3[VEL, a]
                                sp, hd, see_all = _heading(va, u[U.cos_fov])
                                sep, ali, coh = vec3(S[0, l], S[1, l], S[2, l]), vec3(S[3, l], S[4, l], S[5, l]), \
                                    vec3(S[6, l], S[7, l], S[8, l])
                                nsep, nali, ncoh = S[9, l], S[10, l], S[11, l]
                                if u[U.world] == 2.0:   # wrap: the periodic images near the faces
                                    s2, a2, c2, ns2, na2, nc2 = _image_sums(a, xa, hd, see_all, True, f3, cs,
                                                                            g, u)
                                    sep += s2
                                    ali += a2
                                    coh += c2
                                    nsep += ns2
                                    nali += na2
                                    ncoh += nc2
                                _steer_agent(a, xa, va, sp, hd, sep, ali, coh, nsep, nali, ncoh, f3, i1, u,
                                             sdf, wander_row, seed)
                        base += LANES
                    last = i    # done
        for a in range(first, last):
            xa, va = f3[POS, a], f3[VEL, a]
            sp, hd, see_all = _heading(va, u[U.cos_fov])
            sep, ali, coh, nsep, nali, ncoh = _image_sums(a, xa, hd, see_all, False, f3, cs, g, u)
            _steer_agent(a, xa, va, sp, hd, sep, ali, coh, nsep, nali, ncoh, f3, i1, u, sdf, wander_row, seed)


@ti.func
def _steer_agent(i: ti.i32, xi: vec3, vi: vec3, sp: ti.f32, hd: vec3, sep: vec3, ali: vec3, coh: vec3,
                 nsep: ti.f32, nali: ti.f32, ncoh: ti.f32, f3: ti.template(), i1: ti.template(),
                 u: ti.template(), sdf: ti.template(), wander_row: ti.i32, seed: ti.i32):
    """Every rule's steering of agent i from its neighbour sums, added to its acc row."""
    sdf_grid = sdf_info(u, U.sdf)
    vmax, fmax, agil = u[U.max_speed], u[U.max_force], u[U.agility]
    vmin = u[U.min_speed]
    world = ti.cast(u[U.world], ti.i32)
    lo = _u3(u, U.bounds_lo)
    hi = _u3(u, U.bounds_hi)
    # containment first: its urgency q fades the other rules out (priority blending)
    ac = vec3(0.0)
    urgency = 0.0
    probe = xi + vi * u[U.lookahead]
    margin = u[U.margin]
    # urgency from the probe ahead, direction from where the agent is (a normal taken at
    # the probe turns with the heading beyond convex corners and makes agents flip-flop)
    if world == 1 and u[U.contain] != 0.0:
        p = box_push(probe, lo, hi, margin)
        pl = p.norm()
        if pl > 0.0:
            q = ti.min(pl, 1.0)
            urgency = q
            pn = box_push(xi, lo, hi, margin + u[U.lookahead] * sp)
            nrm = p / pl
            if pn.norm() > 0.0:
                nrm = pn.normalized()
            side = rng.unit3(i1[ID, i], 0, seed, 7)
            ac += u[U.contain] * contain_steer(vi, nrm, q, vmin, vmax, agil, fmax, side)
    if u[U.has_sdf] != 0.0 and u[U.avoid] != 0.0:
        phi = sdf_value(sdf, sdf_grid, probe)
        if phi < margin:
            nrm = sdf_direction(sdf, sdf_grid, xi, ti.max(0.5 * sdf_grid.cell, 0.25 * margin))
            q = ti.min(1.0, (margin - phi) / margin)
            urgency = ti.max(urgency, q)
            side = rng.unit3(i1[ID, i], 0, seed, 7)
            ac += u[U.avoid] * contain_steer(vi, nrm, q, vmin, vmax, agil, fmax, side)
    a = vec3(0.0)
    # separation and cohesion are forces (Reynolds 1999 repulsion, 1987 flock centring),
    # not velocity differences: they turn a flock without braking it
    gain = agil * vmax
    if nsep > 0.0:
        a += u[U.separation] * truncate((gain * u[U.separation_radius]) * sep, fmax)
    if nali > 0.0:  # turn to the neighbours' mean heading, at the agent's own speed
        a += u[U.alignment] * steer(toward(ali, sp), vi, agil, fmax)
    if ncoh > 0.0:
        a += u[U.cohesion] * truncate((gain / ti.max(u[U.cohesion_radius], 1e-9) / ncoh) * coh, fmax)
    # seek, flee, arrive
    if u[U.seek] != 0.0:
        a += u[U.seek] * steer(toward(_u3(u, U.seek_target) - xi, vmax), vi, agil, fmax)
    if u[U.flee] != 0.0:
        e = xi - _u3(u, U.flee_target)
        if e.dot(e) < u[U.flee_radius] * u[U.flee_radius]:
            a += u[U.flee] * steer(toward(e, vmax), vi, agil, fmax)
    if u[U.arrive] != 0.0:
        e = _u3(u, U.arrive_target) - xi
        dist = e.norm()
        ramp = vmax * ti.min(1.0, dist / ti.max(u[U.arrive_radius], 1e-9))
        a += u[U.arrive] * steer(toward(e, ramp), vi, agil, fmax)
    # cruise: keep flying at cruise_speed along the heading (speed control)
    if u[U.cruise] != 0.0 and sp > 1e-6:
        a += u[U.cruise] * truncate(agil * (u[U.cruise_speed] - sp) * hd, fmax)
    # wander: toward a point on a sphere ahead (the point random-walks in after_step)
    if u[U.wander] != 0.0:
        w = f3[wander_row, i]
        if w.dot(w) < 0.5:  # not started yet: a random point of the sphere
            w = rng.unit3(i1[ID, i], 0, seed, 2)
        target = hd * u[U.wander_distance] + w * u[U.wander_radius]
        a += u[U.wander] * steer(toward(target, vmax), vi, agil, fmax)
    a = ac + (1.0 - urgency) * a
    f3[ACC, i] += a


@cached
@ti.kernel
def _finish_pass(f3: ND3, f1: ND1, i1: NDI, n: ti.i32, u: UNI, sdf: SDF3, wander_row: ti.i32, step: ti.i32,
                 seed: ti.i32, dt: ti.f32, serial: ti.template()):
    """After the integrator: speed clamp, periodic wrap, hard SDF wall, size and color, and
    the wander point's random walk on its unit sphere (a hash of id, step and seed)."""
    sdf_grid = sdf_info(u, U.sdf)
    vmax, vmin = u[U.max_speed], u[U.min_speed]
    world = ti.cast(u[U.world], ti.i32)
    lo = _u3(u, U.bounds_lo)
    hi = _u3(u, U.bounds_hi)
    L = hi - lo
    hard = u[U.has_sdf] != 0.0 and u[U.hard_wall] != 0.0
    size = u[U.size]
    color_mode = ti.cast(u[U.color_by], ti.i32)
    color_slow = _u3(u, U.color_slow)
    color_fast = _u3(u, U.color_fast)
    wander = u[U.wander] != 0.0
    step_len = u[U.wander_jitter] * ti.sqrt(dt)
    ti.loop_config(serialize=serial)
    for i in range(n):
        x = f3[POS, i]
        v = f3[VEL, i]
        if hard:
            phi = sdf_value(sdf, sdf_grid, x)
            if phi < 0.0:
                nrm = sdf_normal(sdf, sdf_grid, x)
                x -= phi * nrm
                vn = v.dot(nrm)
                if vn < 0.0:
                    v -= vn * nrm
        sp = v.norm()
        if sp > vmax:
            v *= vmax / sp
        elif 0.0 < sp < vmin:
            v *= vmin / sp
        if world == 2:
            for d in ti.static(range(3)):
                if x[d] < lo[d] or x[d] >= hi[d]:
                    x[d] = lo[d] + (x[d] - lo[d]) - L[d] * ti.floor((x[d] - lo[d]) / L[d])
                    if x[d] >= hi[d]:  # rounding
                        x[d] = lo[d]
        f3[POS, i] = x
        f3[VEL, i] = v
        if wander:
            w = f3[wander_row, i]
            if w.dot(w) < 0.5:
                w = rng.unit3(i1[ID, i], 0, seed, 2)
            w += step_len * rng.normal3(i1[ID, i], step, seed, 0)
            if w.dot(w) < 1e-12:
                w = rng.unit3(i1[ID, i], step, seed, 2)
            f3[wander_row, i] = w.normalized()
        if size > 0.0 and f1[SIZE, i] <= 0.0:
            f1[SIZE, i] = size
        if color_mode == 1:
            t = ti.min(1.0, v.norm() / ti.max(vmax, 1e-9))
            f3[COLOR, i] = color_slow + (color_fast - color_slow) * t
        elif color_mode == 2:
            sp2 = v.norm()
            if sp2 > 1e-9:
                f3[COLOR, i] = 0.5 + 0.5 * v / sp2


# -- signed distance fields ----------------------------------------------------------
def box_distance(lo, hi, origin, cell: float, dims) -> np.ndarray:
    """Numpy phi of the inside of a box (positive inside, exact signed distance), on grid nodes."""
    lo, hi = np.asarray(lo, np.float64), np.asarray(hi, np.float64)
    axes = [origin[d] + cell * np.arange(dims[d]) for d in range(3)]
    p = np.stack(np.meshgrid(*axes, indexing="ij"), -1)
    c, e = 0.5 * (lo + hi), 0.5 * (hi - lo)
    q = np.abs(p - c) - e
    outside = np.linalg.norm(np.maximum(q, 0.0), axis=-1)
    inside = np.minimum(q.max(-1), 0.0)
    return (-(outside + inside)).astype(np.float32)


_DUMMY_SDF: dict = {}


def _dummy_sdf():
    if "sdf" not in _DUMMY_SDF:
        _DUMMY_SDF["sdf"] = ti.ndarray(ti.f32, (2, 2, 2))
    return _DUMMY_SDF["sdf"]


class Flock(Behavior):
    """Reynolds flocking and steering (separation, alignment, cohesion, seek, flee, arrive,
    wander, containment), one grid-neighbour pass per step; steering goes into ``acc``."""

    default_name = "flock"
    reads = ("pos", "vel", "id")
    writes = ("acc", "vel", "pos", "size", "color")
    adds = {"wander": (3, (0.0, 0.0, 0.0))}

    # Reynolds 1987
    separation = Param(2.5, min=0.0, max=100.0, doc="weight of separation (steer away from close neighbours)")
    separation_radius = Param(0.075, min=0.0, max=1e3, doc="neighbours closer than this push away")
    alignment = Param(1.0, min=0.0, max=100.0, doc="weight of alignment (match neighbours' mean velocity)")
    alignment_radius = Param(0.12, min=0.0, max=1e3, doc="neighbours within this are matched in velocity")
    cohesion = Param(0.8, min=0.0, max=100.0, doc="weight of cohesion (steer to neighbours' centroid)")
    cohesion_radius = Param(0.15, min=0.0, max=1e3, doc="neighbours within this attract to their centroid")
    fov = Param(270.0, min=0.0, max=360.0, doc="field of view: full cone angle (degrees) around the velocity")
    # steering limits
    max_speed = Param(1.0, min=0.0, max=1e5, doc="top speed (units/s): desired speed of every rule, clamped after each step")
    min_speed = Param(0.3, min=0.0, max=1e5, doc="birds never hover: speeds below this are raised after each step (0: off)")
    cruise = Param(1.0, min=0.0, max=100.0, doc="weight of cruising: steer the speed toward cruise_speed")
    cruise_speed = Param(0.8, min=0.0, max=1e5, doc="preferred speed (units/s): birds fly at it when the rules agree")
    max_force = Param(2.0, min=0.0, max=1e6, doc="largest steering acceleration of one rule (units/s^2)")
    agility = Param(4.0, min=0.0, max=1e4, doc="steering rate (1/s): acceleration = agility * (desired - velocity)")
    # Reynolds 1999 steering behaviors
    seek = Param(0.0, min=-100.0, max=100.0, doc="weight of seeking seek_target")
    seek_target = Param((0.0, 0.0, 0.0), doc="point to seek (live: mouse.drive(flock, 'seek_target'))")
    flee = Param(0.0, min=0.0, max=100.0, doc="weight of fleeing flee_target")
    flee_target = Param((0.0, 0.0, 0.0), doc="point to flee from (a predator, the mouse)")
    flee_radius = Param(0.5, min=0.0, max=1e6, doc="flee only within this distance of flee_target")
    arrive = Param(0.0, min=0.0, max=100.0, doc="weight of arriving at arrive_target (seek that slows down)")
    arrive_target = Param((0.0, 0.0, 0.0), doc="point to arrive at")
    arrive_radius = Param(0.5, min=1e-6, max=1e6, doc="slowing distance of arrive: speed ramps down inside it")
    wander = Param(0.0, min=0.0, max=100.0, doc="weight of wander (random, smooth changes of heading)")
    wander_distance = Param(0.2, min=0.0, max=1e3, doc="distance of the wander sphere ahead of the agent")
    wander_radius = Param(0.1, min=0.0, max=1e3, doc="radius of the wander sphere")
    wander_jitter = Param(1.0, min=0.0, max=1e3, doc="random walk of the wander point on its unit sphere (1/sqrt(s))")
    seed = Param(0, min=0, max=2 ** 31 - 1, doc="random seed of wander (same seed, same flight)")
    # worlds and obstacles
    world = Param("open", choices=WORLDS, doc="open; box: soft walls at the bounds; wrap: periodic bounds")
    bounds_lo = Param((-1.0, -1.0, -1.0), doc="low corner of the world box (box and wrap worlds)")
    bounds_hi = Param((1.0, 1.0, 1.0), doc="high corner of the world box (box and wrap worlds)")
    contain = Param(2.0, min=0.0, max=100.0, doc="weight of steering back from the box walls")
    margin = Param(0.2, min=1e-6, max=1e3, doc="walls and obstacles are felt within this distance of the probe")
    lookahead = Param(0.3, min=0.0, max=100.0, doc="obstacles are probed this many seconds ahead (x + v * lookahead)")
    avoid = Param(2.0, min=0.0, max=100.0, doc="weight of steering away from the distance field's walls and solids")
    hard_wall = Param(True, doc="project agents that still end up inside a solid (phi < 0) back onto its surface")
    # looks
    size = Param(0.015, min=0.0, max=1e3, doc="render size given to agents whose size is 0")
    color_by = Param("none", choices=COLOR_BY, doc="color row from speed (color_slow..color_fast) or heading; none keeps it")
    color_slow = Param((0.15, 0.2, 0.35), min=0.0, max=100.0, doc="color at rest (color_by = speed)")
    color_fast = Param((0.9, 0.85, 0.7), min=0.0, max=100.0, doc="color at max_speed (color_by = speed)")

    def __init__(self, name=None, enabled=True, *, sdf=None, **params):
        super().__init__(name, enabled, **params)
        self.uniforms = Uniforms(U)
        self._dirty = True
        self._listeners.append(lambda _n, _v: self._mark())
        self.sdf: DistanceGrid | None = None
        self._steps = 0
        self._space_bounds = None     # bounds this flock gave its space (wrap worlds)
        if sdf is not None:
            self.set_sdf(sdf)

    def _mark(self):
        self._dirty = True

    def set_sdf(self, sdf, cell: float | None = None, bounds=None, margin: float = 0.1) -> None:
        """Avoid the solids of a signed distance field (positive in free space); None removes it.

        ``sdf``: a :class:`DistanceGrid`, ``(phi, origin, cell)``, an ``SDFGrid``, a
        ``Boundaries`` or a shape of :mod:`isoflow.geometry` (sampled on a grid of
        ``cell``; see :meth:`DistanceGrid.of`).
        """
        self.sdf = None if sdf is None else DistanceGrid.of(sdf, cell=cell, bounds=bounds, margin=margin)
        self._dirty = True

    # -- the stage's questions --------------------------------------------------
    def _radii(self):
        r = [(self.separation, self.separation_radius), (self.alignment, self.alignment_radius),
             (self.cohesion, self.cohesion_radius)]
        return [rad for w, rad in r if w > 0 and rad > 0]

    def neighbor_radius(self):
        r = self._radii()
        return max(r) if r else None

    def length_scale(self):
        return self.separation_radius if self.separation > 0 and self.separation_radius > 0 else None

    def dt_limit(self, vmax, amax):
        return 0.5 / self.agility if self.agility > 0 else math.inf

    # -- uniforms ----------------------------------------------------------------
    def _write_uniforms(self) -> None:
        r = self._radii()
        lo, hi = self.bounds_lo, self.bounds_hi
        if self.world != "open" and any(h <= l for l, h in zip(lo, hi)):
            raise ParamError(f"{self.param_prefix}: bounds_lo {lo} .. bounds_hi {hi} must have hi > lo on every axis")
        if self.world == "wrap" and r and min(h - l for l, h in zip(lo, hi)) < 2.0 * max(r):
            raise ParamError(f"{self.param_prefix}: a wrap world must be at least twice the largest neighbour "
                             f"radius ({max(r):g}) on every axis; got bounds {lo} .. {hi}")
        U.pack(self.uniforms, self, cos_fov=math.cos(math.radians(0.5 * self.fov)) if self.fov < 360.0 else -2.0,
               reach=max(r) if r else 0.0, has_sdf=self.sdf is not None)
        if self.sdf is not None:
            U.put(self.uniforms, sdf=self.sdf.info())
        self._dirty = False

    def _fit_space(self, sp) -> None:
        """A wrap world fixes the grid of a space of its own (no per-step bounding box).

        Only when the space has no bounds of its own and bins this swarm alone; undone
        when the world stops wrapping. Takes effect from the next binning.
        """
        box = (tuple(self.bounds_lo), tuple(self.bounds_hi))
        mine = self._space_bounds is not None and sp.bounds == self._space_bounds
        if self.world == "wrap" and (sp.bounds is None or mine) and sp.swarms == [self.swarm]:
            if sp.bounds != box:
                sp.set_bounds(*box)
                self._space_bounds = sp.bounds
        elif mine:
            sp.bounds = None
            self._space_bounds = None

    def _sdf_array(self):
        return self.sdf.device if self.sdf is not None else _dummy_sdf()

    def _step_counter(self) -> int:
        st = self.stage
        return st.substeps if st is not None else self._steps

    # -- hooks ---------------------------------------------------------------------
    def apply(self, dt: float) -> None:
        s = self.swarm
        if s.n == 0:
            return
        sp = s.space
        if sp is None and self.neighbor_radius() is not None:
            raise ParamError(f"flock {self.param_prefix!r}: swarm {s.name!r} is in no space; "
                             f"create it with stage.swarm(..., space='space')")
        if self._dirty:
            self._write_uniforms()
        u = self.uniforms.sync()
        if sp is None:  # no neighbour rules: any grid works, nothing is searched
            cs, grid = _dummy_grid()
        else:
            self._fit_space(sp)
            cs, grid = sp.cell_start(s), sp.grid
        _steer_pass(s.f3, s.i1, s.n, cs, grid, u, self._sdf_array(), s.attrs["wander"].row,
                    rng.seed_of(self.seed), backend.serial(s.n, heavy=True), grouped_by_cell())

    def after_step(self, dt: float) -> None:
        s = self.swarm
        if s.n == 0:
            return
        if self._dirty:
            self._write_uniforms()
        _finish_pass(s.f3, s.f1, s.i1, s.n, self.uniforms.sync(), self._sdf_array(), s.attrs["wander"].row,
                     self._step_counter(), rng.seed_of(self.seed), float(dt), backend.serial(s.n))
        self._steps += 1


#: The flock's uniform block (see :class:`isoflow.uniforms.UniformLayout`); kernels read ``u[U.max_speed]``.
#: ``seed`` and ``fov`` are not in it: the random seed is a kernel argument, the field of view arrives as ``cos_fov``.
U = UniformLayout(Flock, [
    "separation_radius", "alignment_radius", "cohesion_radius", "separation", "alignment", "cohesion",
    "max_speed", "min_speed", "max_force", "agility",
    Derived("cos_fov", 1, "cosine of half the field of view (-2: all around)"),
    Derived("reach", 1, "the largest radius of a rule with a weight (0: no neighbour rule)"),
    "seek_target", "seek", "flee_target", "flee", "flee_radius", "arrive_target", "arrive", "arrive_radius",
    "wander", "wander_distance", "wander_radius", "wander_jitter",
    "world", "bounds_lo", "bounds_hi", "contain", "margin", "avoid", "lookahead",
    Derived("has_sdf", 1, "1 when a distance field is set (set_sdf)"), "hard_wall",
    "size", "color_by", "color_slow", "color_fast", "cruise", "cruise_speed",
    Derived("sdf", 8, "signed distance grid: origin (3), cell, 1/cell, dims (3) (isoflow.sdf.sdf_info)",
            writer="Flock.set_sdf"),
], size=64)


_DUMMY_GRID: dict = {}


def _dummy_grid():
    if not _DUMMY_GRID:
        g = ti.ndarray(ti.f32, GRID_LEN)    # one cell of 1e30, x not subdivided
        g.from_numpy(np.array([0, 0, 0, 1e30, 1e-30, 1, 1, 1, 1, 1], np.float32))
        cs = ti.ndarray(ti.i32, 3)
        cs.from_numpy(np.zeros(3, np.int32))
        _DUMMY_GRID["v"] = (cs, g)
    return _DUMMY_GRID["v"]
