"""Counter-based random numbers: a hash of (agent id, step, seed, stream).

Behaviors that need randomness (wander, jitter, emitters) never keep a random
state per agent or per thread. A random number is a pure function of

* the agent's ``id`` (stable across the sort that reorders agents every step),
* a step counter (the stage's substep count),
* the behavior's ``seed``,
* a small ``stream`` number (which of the agent's numbers this step it is),

hashed with the PCG-RXS-M-XS permutation of Jarzynski & Olano (2020, "Hash
Functions for GPU Rendering"). Results are therefore reproducible and
independent of thread scheduling, of the agents' order in memory and of the
backend. :func:`hash4_np` and :func:`uniform_np` are bit-exact numpy twins
for tests and Python-side use.
"""

import numpy as np
import taichi as ti

vec3 = ti.math.vec3

_M1 = 747796405
_A1 = 2891336453
_M2 = 277803737
_GOLD = 0x9E3779B9  # 2^32 / golden ratio: spreads successive counters


@ti.func
def pcg(v: ti.u32) -> ti.u32:
    """One round of the PCG-RXS-M-XS hash (32-bit in, 32-bit out)."""
    state = v * ti.u32(_M1) + ti.u32(_A1)
    word = ((state >> ((state >> ti.u32(28)) + ti.u32(4))) ^ state) * ti.u32(_M2)
    return (word >> ti.u32(22)) ^ word


@ti.func
def hash4(a: ti.i32, b: ti.i32, c: ti.i32, d: ti.i32) -> ti.u32:
    """A 32-bit hash of four integers (id, step, seed, stream)."""
    h = pcg(ti.cast(a, ti.u32) + ti.u32(_GOLD))
    h = pcg(h ^ ti.cast(b, ti.u32))
    h = pcg(h ^ ti.cast(c, ti.u32))
    return pcg(h ^ ti.cast(d, ti.u32))


@ti.func
def to01(h: ti.u32) -> ti.f32:
    """Uniform in [0, 1) from the top 24 bits of a hash."""
    return ti.cast(h >> ti.u32(8), ti.f32) * (1.0 / 16777216.0)


@ti.func
def uniform(a: ti.i32, b: ti.i32, c: ti.i32, d: ti.i32) -> ti.f32:
    """Uniform in [0, 1) for (id, step, seed, stream)."""
    return to01(hash4(a, b, c, d))


@ti.func
def normal2(a: ti.i32, b: ti.i32, c: ti.i32, d: ti.i32):
    """Two independent standard normals (Box-Muller) from streams 2d and 2d+1."""
    u1 = 1.0 - uniform(a, b, c, 2 * d)          # (0, 1]: log is finite
    u2 = uniform(a, b, c, 2 * d + 1)
    r = ti.sqrt(-2.0 * ti.log(u1))
    t = 6.283185307179586 * u2
    return r * ti.cos(t), r * ti.sin(t)


@ti.func
def normal3(a: ti.i32, b: ti.i32, c: ti.i32, d: ti.i32) -> vec3:
    """A vector of three standard normals (uses streams 4d .. 4d+3)."""
    x, y = normal2(a, b, c, 2 * d)
    z, _w = normal2(a, b, c, 2 * d + 1)
    return vec3(x, y, z)


@ti.func
def unit3(a: ti.i32, b: ti.i32, c: ti.i32, d: ti.i32) -> vec3:
    """A uniformly distributed unit vector (streams 2d, 2d+1)."""
    z = 2.0 * uniform(a, b, c, 2 * d) - 1.0
    t = 6.283185307179586 * uniform(a, b, c, 2 * d + 1)
    s = ti.sqrt(ti.max(0.0, 1.0 - z * z))
    return vec3(s * ti.cos(t), s * ti.sin(t), z)


@ti.func
def in_ball(a: ti.i32, b: ti.i32, c: ti.i32, d: ti.i32) -> vec3:
    """A uniform point in the unit ball (streams 3d .. 3d+2)."""
    return unit3(a, b, c, 3 * d) * ti.pow(uniform(a, b, c, 3 * d + 2), 1.0 / 3.0)


# -- numpy twins ---------------------------------------------------------------------
def _pcg_np(v: np.ndarray) -> np.ndarray:
    v = v.astype(np.uint32)
    with np.errstate(over="ignore"):
        state = v * np.uint32(_M1) + np.uint32(_A1)
        word = ((state >> ((state >> np.uint32(28)) + np.uint32(4))) ^ state) * np.uint32(_M2)
    return (word >> np.uint32(22)) ^ word


def hash4_np(a, b, c, d) -> np.ndarray:
    """Numpy twin of :func:`hash4` (arrays broadcast)."""
    u = lambda x: np.asarray(x, np.int64).astype(np.uint32)
    with np.errstate(over="ignore"):
        h = _pcg_np(u(a) + np.uint32(_GOLD))
    h = _pcg_np(h ^ u(b))
    h = _pcg_np(h ^ u(c))
    return _pcg_np(h ^ u(d))


def uniform_np(a, b, c, d) -> np.ndarray:
    """Numpy twin of :func:`uniform`."""
    return (hash4_np(a, b, c, d) >> np.uint32(8)).astype(np.float64) / 16777216.0


def seed_of(value) -> int:
    """A 31-bit integer seed from any int (Params are ints; hash big ones down)."""
    return int(value) & 0x7FFFFFFF


__all__ = ["pcg", "hash4", "to01", "uniform", "normal2", "normal3", "unit3", "in_ball",
           "hash4_np", "uniform_np", "seed_of"]
