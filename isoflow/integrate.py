"""Time integration (ISO report section 3.3) and the adaptive time step (section 4.1.4).

Two integrators, both one force evaluation per step:

``leapfrog`` (second order, the ISO report's scheme written at integer times)::

    x_{n+1} = x_n + v_n dt + a_n dt^2 / 2
    v_{n+1} = v_n + (a_n + a_{n+1}) dt / 2

  run as kick-drift-kick: ``v += a dt/2; x += v dt`` (:func:`leapfrog_pre`),
  forces at x_{n+1}, then ``v += a dt/2`` (:func:`leapfrog_post`). Forces that
  depend on velocity (viscosity) see the half-step velocity, as usual in SPH.

``symplectic_euler`` (first order): forces at x_n, ``v += a dt; x += v dt``.

The post passes return ``(max |v|^2, max |a|^2, non-finite count)`` for the
adaptive step and the blow-up check. The adaptive step
(``sim.timestep = "adaptive"``) splits each frame into equal substeps no longer than

* ``sim.dt`` (the largest step allowed),
* ``cfl * L / |v|max`` and ``cfl * sqrt(L / |a|max)`` for every length scale L a
  behavior declares (smoothing length, wall distance, repulsion cut-off),
* every behavior's own bound (sound speed ``cfl h / (c + |v|max)`` and the
  viscous bound ``0.125 h^2 / nu`` of Morris et al. for the fluid).
"""
import taichi as ti

from .backend import REDUCE_BLOCK
from .swarm import ND1, ND3, POS, VEL, ACC, AGE
from .launch import cached

vec3 = ti.math.vec3
STATS = ti.types.ndarray(dtype=ti.f32, ndim=1)
#: stats slots: max |v|^2, max |a|^2, count of non-finite agents
VMAX2, AMAX2, NONFINITE = 0, 1, 2


@ti.func
def _finite3(v: vec3) -> ti.i32:
    ok = 1
    for d in ti.static(range(3)):
        if not (ti.abs(v[d]) < 3.0e38):  # False for NaN and inf
            ok = 0
    return ok


@ti.func
def reset_stats(stats: ti.template()):
    stats[VMAX2] = 0.0
    stats[AMAX2] = 0.0
    stats[NONFINITE] = 0.0


@ti.func
def stat_terms(x: vec3, v: vec3, a: vec3):
    """This agent's (|v|^2, |a|^2, non-finite) terms of the stats."""
    vm, am, bad = 0.0, 0.0, 0.0
    if _finite3(x) and _finite3(v) and _finite3(a):
        vm = v.dot(v)
        am = a.dot(a)
    else:
        bad = 1.0
    return vm, am, bad


@ti.func
def flush_stats(stats: ti.template(), vm: ti.f32, am: ti.f32, bad: ti.f32):
    ti.atomic_max(stats[VMAX2], vm)
    ti.atomic_max(stats[AMAX2], am)
    if bad > 0.0:
        ti.atomic_add(stats[NONFINITE], bad)


@cached
@ti.kernel
def leapfrog_pre(f3: ND3, n: ti.i32, dt: ti.f32, gx: ti.f32, gy: ti.f32, gz: ti.f32, serial: ti.template()):
    """First half kick and drift; leaves ``acc`` zeroed for the behaviors to fill."""
    g = vec3(gx, gy, gz)
    ti.loop_config(serialize=serial)
    for i in range(n):
        v = f3[VEL, i] + (f3[ACC, i] + g) * (0.5 * dt)
        f3[VEL, i] = v
        f3[POS, i] += v * dt
        f3[ACC, i] = vec3(0.0)


@cached
@ti.kernel
def leapfrog_post(f3: ND3, f1: ND1, n: ti.i32, dt: ti.f32, gx: ti.f32, gy: ti.f32, gz: ti.f32,
                  stats: STATS, serial: ti.template()) -> (ti.f32, ti.f32, ti.f32):
    """Second half kick; keeps ``acc`` for the next step's first kick; ages agents."""
    reset_stats(stats)
    ti.loop_config(serialize=serial)
    for blk in range((n + REDUCE_BLOCK - 1) // REDUCE_BLOCK):
        g = vec3(gx, gy, gz)
        vm, am, bad = 0.0, 0.0, 0.0
        for i in range(blk * REDUCE_BLOCK, ti.min(n, (blk + 1) * REDUCE_BLOCK)):
            a = f3[ACC, i] + g
            v = f3[VEL, i] + a * (0.5 * dt)
            f3[VEL, i] = v
            f1[AGE, i] += dt
            tv, ta, tb = stat_terms(f3[POS, i], v, a)
            vm, am, bad = ti.max(vm, tv), ti.max(am, ta), bad + tb
        flush_stats(stats, vm, am, bad)
    return stats[VMAX2], stats[AMAX2], stats[NONFINITE]


@cached
@ti.kernel
def symplectic_euler_post(f3: ND3, f1: ND1, n: ti.i32, dt: ti.f32, gx: ti.f32, gy: ti.f32, gz: ti.f32,
                          stats: STATS, serial: ti.template()) -> (ti.f32, ti.f32, ti.f32):
    """v += a dt; x += v dt; clears ``acc``; ages agents."""
    reset_stats(stats)
    ti.loop_config(serialize=serial)
    for blk in range((n + REDUCE_BLOCK - 1) // REDUCE_BLOCK):
        g = vec3(gx, gy, gz)
        vm, am, bad = 0.0, 0.0, 0.0
        for i in range(blk * REDUCE_BLOCK, ti.min(n, (blk + 1) * REDUCE_BLOCK)):
            a = f3[ACC, i] + g
            v = f3[VEL, i] + a * dt
            x = f3[POS, i] + v * dt
            f3[VEL, i] = v
            f3[POS, i] = x
            f3[ACC, i] = vec3(0.0)
            f1[AGE, i] += dt
            tv, ta, tb = stat_terms(x, v, a)
            vm, am, bad = ti.max(vm, tv), ti.max(am, ta), bad + tb
        flush_stats(stats, vm, am, bad)
    return stats[VMAX2], stats[AMAX2], stats[NONFINITE]


@cached
@ti.kernel
def measure(f3: ND3, n: ti.i32, gx: ti.f32, gy: ti.f32, gz: ti.f32, stats: STATS,
            serial: ti.template()) -> (ti.f32, ti.f32, ti.f32):
    """Stats of the current state without stepping (before the first step)."""
    reset_stats(stats)
    ti.loop_config(serialize=serial)
    for blk in range((n + REDUCE_BLOCK - 1) // REDUCE_BLOCK):
        g = vec3(gx, gy, gz)
        vm, am, bad = 0.0, 0.0, 0.0
        for i in range(blk * REDUCE_BLOCK, ti.min(n, (blk + 1) * REDUCE_BLOCK)):
            tv, ta, tb = stat_terms(f3[POS, i], f3[VEL, i], f3[ACC, i] + g)
            vm, am, bad = ti.max(vm, tv), ti.max(am, ta), bad + tb
        flush_stats(stats, vm, am, bad)
    return stats[VMAX2], stats[AMAX2], stats[NONFINITE]


@cached
@ti.kernel
def zero_acc(f3: ND3, n: ti.i32, serial: ti.template()):
    ti.loop_config(serialize=serial)
    for i in range(n):
        f3[ACC, i] = vec3(0.0)
