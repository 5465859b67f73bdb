"""Collide: the simplest boundary, for any swarm (flocks, sparks, or a fluid's safety net).

After each step, an agent closer than ``margin`` to the boundary (phi < margin
on the signed distance grid) is moved back to phi = margin along the normal;
its velocity into the wall is reflected with ``restitution`` and its tangential
velocity scaled by ``1 - friction``. This is a constraint, not SPH: the ISO report's
three fluid methods are :mod:`virtual_particles`, :mod:`mirror_particles` and
:mod:`wall_weight`.
"""
import taichi as ti

from ...params import Param
from ...swarm import ND3, POS, VEL
from ...uniforms import Derived, UniformLayout, Uniforms
from ..base import Behavior
from ...geometry.device import SDF3, DistanceGrid, sdf_info, sdf_normal, sdf_value
from .common import as_boundaries, geometry_of
from ...launch import cached


@cached
@ti.kernel
def _collide(f3: ND3, n: ti.i32, sdf: SDF3, u: ti.types.ndarray(dtype=ti.f32, ndim=1), margin: ti.f32,
             restitution: ti.f32, friction: ti.f32, serial: ti.template()):
    sdf_grid = sdf_info(u, U.sdf)
    ti.loop_config(serialize=serial)
    for i in range(n):
        x = f3[POS, i]
        phi = sdf_value(sdf, sdf_grid, x)
        if phi < margin:
            nrm = sdf_normal(sdf, sdf_grid, x)
            x += (margin - phi) * nrm
            v = f3[VEL, i]
            vn = v.dot(nrm)
            vt = v - vn * nrm
            if vn < 0.0:
                vn = -restitution * vn
            f3[POS, i] = x
            f3[VEL, i] = vt * (1.0 - friction) + vn * nrm


class Collide(Behavior):
    """Keep agents inside containers / outside colliders by projection (a constraint)."""

    default_name = "collide"
    reads = ("pos", "vel")
    writes = ("pos", "vel")

    margin = Param(0.0, min=0.0, max=1e3, doc="distance kept from the wall (units)")
    restitution = Param(0.2, min=0.0, max=1.0, doc="fraction of the normal speed kept after a bounce")
    friction = Param(0.0, min=0.0, max=1.0, doc="fraction of the tangential speed lost at a bounce")
    cell = Param(0.05, min=1e-4, max=1e3, doc="cell of the signed distance grid (units)")

    def __init__(self, geometry=None, name=None, enabled=True, **params):
        super().__init__(name, enabled, **params)
        self.geometry = as_boundaries(geometry)
        self._sdf = None
        self._key = None
        self._u = Uniforms(U)

    def _geometry(self):
        return geometry_of(self)

    def after_step(self, dt: float) -> None:
        from ... import backend
        if self._key != self.cell:
            grid = DistanceGrid.of(self._geometry().sdf_grid(self.cell, margin=4 * self.cell))
            self._sdf = grid.device
            U.put(self._u, sdf=grid.info())
            self._key = self.cell
        s = self.swarm
        _collide(s.f3, s.n, self._sdf, self._u.sync(), self.margin, self.restitution, self.friction,
                 backend.serial(s.n))


#: Collide's uniform block: the distance grid's placement (its Params travel as kernel arguments)
U = UniformLayout(Collide, [Derived("sdf", 8, "signed distance grid: origin (3), cell, 1/cell, dims (3)")], size=8)
