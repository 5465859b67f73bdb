"""Screen-space ambient occlusion (``render.ao``): what stands on a floor darkens the floor around it.

One pass per pixel over the frame's depth (the packed depth+colour buffer, after the opaque
things and liquids are drawn and before anything blends): the view-space position and a
normal are rebuilt from the depth (of each pair of one-sided differences the smaller step,
as the liquid pass does), then 16 samples on a golden-angle spiral within ``render.ao_radius``
world units around the pixel (the spiral's offsets are constants, the whole spiral turned a
little per pixel) are tested against the tangent plane: a sample whose surface rises above
the plane, closer than the radius, occludes, weighted by its elevation and by
``1 - distance / radius``. A flat, open floor has no sample above its plane, so it keeps its
colour; the floor next to a sphere or a mesh does not. The resolve multiplies the opaque
colour by ``1 - render.ao * occlusion``.
"""
import math

import taichi as ti

from ..launch import cached
from .raster import BUF, F_H, F_K, F_ORTHO, F_W, FU, depth_of

vec3 = ti.math.vec3
F2 = ti.types.ndarray(dtype=ti.f32, ndim=2)
SAMPLES = 16
GOLDEN = math.pi * (3.0 - math.sqrt(5.0))
#: the spiral's samples in units of the radius: sample s at angle s GOLDEN, at sqrt((s + 0.5) / SAMPLES)
#: of the radius (even in area); each pixel turns the whole spiral by 0.7 (x 7 + y 13) % 4 radians
SPIRAL = [(math.cos(s * GOLDEN) * math.sqrt((s + 0.5) / SAMPLES), math.sin(s * GOLDEN) * math.sqrt((s + 0.5) / SAMPLES))
          for s in range(SAMPLES)]
TURNS = [(math.cos(0.7 * k), math.sin(0.7 * k)) for k in range(4)]


@ti.func
def _pos(inv_k, persp, cx, cy, x, y, z):
    """The view-space point of pixel (x, y) at depth z (``inv_k``: world units per pixel at depth 1)."""
    s = inv_k
    if persp:
        s = z * inv_k
    return vec3((x + 0.5 - cx) * s, (y + 0.5 - cy) * s, -z)


@cached
@ti.kernel
def ao_kernel(buf: BUF, occ: F2, fu: FU, radius: ti.f32, serial: ti.template()):
    W = ti.cast(fu[F_W], ti.i32)
    H = ti.cast(fu[F_H], ti.i32)
    k = fu[F_K]
    inv_k = 1.0 / k
    persp = fu[F_ORTHO] < 0.5
    cx, cy = 0.5 * fu[F_W], 0.5 * fu[F_H]
    r2 = radius * radius
    ti.loop_config(serialize=serial)
    for x, y in ti.ndrange(W, H):
        z = depth_of(buf, x, y)
        o = 0.0
        if z < 1.0e30:
            P = _pos(inv_k, persp, cx, cy, x, y, z)
            zr = depth_of(buf, ti.min(x + 1, W - 1), y)
            zl = depth_of(buf, ti.max(x - 1, 0), y)
            zu = depth_of(buf, x, ti.min(y + 1, H - 1))
            zd = depth_of(buf, x, ti.max(y - 1, 0))
            ddx = _pos(inv_k, persp, cx, cy, x + 1, y, zr) - P
            if ti.abs(zl - z) < ti.abs(zr - z):
                ddx = P - _pos(inv_k, persp, cx, cy, x - 1, y, zl)
            ddy = _pos(inv_k, persp, cx, cy, x, y + 1, zu) - P
            if ti.abs(zd - z) < ti.abs(zu - z):
                ddy = P - _pos(inv_k, persp, cx, cy, x, y - 1, zd)
            n = ddx.cross(ddy)
            if n.norm() > 0.0 and ti.abs(ddx.z) < 1.0e29 and ti.abs(ddy.z) < 1.0e29:
                n = n.normalized()
                V = vec3(0.0, 0.0, 1.0)
                if fu[F_ORTHO] < 0.5:
                    V = (-P).normalized()
                if n.dot(V) < 0.0:
                    n = -n
                rp = radius * k
                if fu[F_ORTHO] < 0.5:
                    rp = rp / z
                if rp >= 1.0:
                    turn = (x * 7 + y * 13) % 4         # a little rotation per pixel
                    ca, sa = TURNS[0][0], TURNS[0][1]
                    for k in ti.static(range(1, 4)):
                        if turn == k:
                            ca, sa = TURNS[k][0], TURNS[k][1]
                    ca *= rp
                    sa *= rp
                    for s in ti.static(range(SAMPLES)):    # the spiral's offsets are constants
                        ox, oy = SPIRAL[s][0], SPIRAL[s][1]
                        qx = ti.cast(ti.floor(x + 0.5 + ox * ca - oy * sa), ti.i32)
                        qy = ti.cast(ti.floor(y + 0.5 + ox * sa + oy * ca), ti.i32)
                        if 0 <= qx < W and 0 <= qy < H:
                            zq = depth_of(buf, qx, qy)
                            if zq < 1.0e30:
                                v = _pos(inv_k, persp, cx, cy, qx, qy, zq) - P
                                d2 = v.dot(v)
                                if d2 > 1.0e-18 and d2 < r2:
                                    dist = ti.sqrt(d2)
                                    e = n.dot(v) / dist - 0.1   # a small bias: a plane does not occlude itself
                                    if e > 0.0:
                                        o += e * (1.0 - dist / radius)
                    o = ti.min(1.0, 3.0 * o / SAMPLES)
        occ[x, y] = o
