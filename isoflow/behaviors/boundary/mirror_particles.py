"""Mirror particles, virtual particles of type II (ISO report sections 2.1.3 and 4.1.3).

For every agent closer than the cut-off to a planar wall (within the wall's
rectangle, padded by the cut-off), a mirror particle is
placed symmetrically on the other side of the wall, with the agent's mass,
density and pressure and the opposite velocity (no-slip). An agent in a corner
of a box gets up to 3 mirrors, one per wall (section 4.1.3).

The ISO report could not make mirrors take part in the time step that created them
(section 4.1.3, "additional approximation errors"): ISO updated agent by agent.
Here one step is

1. after the drift, one kernel writes the mirrors of all agents at their new
   positions (slot ``3 i + k`` for wall k of agent i: deterministic), dead slots
   are dropped when the mirror swarm is binned in the fluid's space;
2. the density pass sums fluid and mirror neighbours (mirrors carry the mass);
3. the agents' new density and pressure are copied to their mirrors;
4. the force pass sums fluid and mirror neighbours with eq. 8 and eq. 11,

so every sum of the step sees the mirrors of that step.

A lone agent, or one at a free surface, has less than the rest density and so
no pressure (negative pressure is clamped): its mirror alone cannot push it
back. The ISO report used type I particles' repulsion beside the mirrors; here the
agent and its own mirror repel with eq. 7 (``repulsion``, ``contact``) once
they are closer than a spacing, that is once the agent is closer than half a
spacing to the wall.

Limits: mirrors need planar walls (boxes, the jar, planes); a curved or mesh
container raises an error pointing at wall weights or virtual particles. A
mirror only pushes once its agent is within a smoothing length of the wall and
the pair's pressure builds up, so very fast agents rely on the adaptive step
(every move below ``cfl * h``).
"""
import numpy as np
import taichi as ti

from ...errors import GeometryError
from ...params import Param
from ...swarm import ACC, AGE, DENSITY, ID, LIFETIME, MASS, ND1, ND3, NDI, POS, PRESSURE, VEL
from ..fluid import U as FLUID_U, Fluid, FluidBoundary
from .common import as_boundaries, fluid_of, fluid_spacing, geometry_of
from ...launch import cached

MAX_PLANES = 16
PLANES = ti.types.ndarray(dtype=ti.f32, ndim=2)


@ti.func
def _wall(planes: ti.template(), p: ti.i32, x: ti.math.vec3, pad: ti.f32):
    """Signed distance of ``x`` to wall ``p`` and whether the wall's rectangle (padded) covers it."""
    o = ti.math.vec3(planes[p, 0], planes[p, 1], planes[p, 2])
    nrm = ti.math.vec3(planes[p, 3], planes[p, 4], planes[p, 5])
    eu = ti.math.vec3(planes[p, 6], planes[p, 7], planes[p, 8])
    ev = ti.math.vec3(planes[p, 9], planes[p, 10], planes[p, 11])
    a = (x - o).dot(eu)
    b = (x - o).dot(ev)
    covered = planes[p, 12] - pad <= a <= planes[p, 14] + pad and planes[p, 13] - pad <= b <= planes[p, 15] + pad
    return (x - o).dot(nrm), nrm, covered


@cached
@ti.kernel
def _make_mirrors(f3: ND3, f1: ND1, n: ti.i32, planes: PLANES, nplanes: ti.i32, cutoff: ti.f32,
                  mirror3: ND3, mirror1: ND1, mirror_ids: NDI, src_row: ti.i32, per: ti.i32, no_slip: ti.i32,
                  serial: ti.template()):
    ti.loop_config(serialize=serial)
    for i in range(n):
        x = f3[POS, i]
        k = 0
        for p in range(nplanes):
            d, nrm, covered = _wall(planes, p, x, cutoff)
            if 0.0 <= d < cutoff and covered and k < per:
                slot = per * i + k
                mirror3[POS, slot] = x - 2.0 * d * nrm
                v = f3[VEL, i]
                mirror3[VEL, slot] = -v if no_slip else v - 2.0 * v.dot(nrm) * nrm
                mirror1[MASS, slot] = f1[MASS, i]
                mirror1[AGE, slot] = 0.0
                mirror1[LIFETIME, slot] = 1.0
                mirror_ids[src_row, slot] = i
                mirror_ids[ID, slot] = slot
                k += 1
        for q in range(k, per):
            slot = per * i + q
            mirror1[AGE, slot] = 0.0
            mirror1[LIFETIME, slot] = -1.0   # dead: dropped by the binning


@cached
@ti.kernel
def _mirror_repulsion(f3: ND3, n: ti.i32, planes: PLANES, nplanes: ti.i32, r0: ti.f32, D: ti.f32,
                      serial: ti.template()):
    """Eq. 7 between an agent and its own mirror (distance 2d), as an acceleration."""
    ti.loop_config(serialize=serial)
    for i in range(n):
        x = f3[POS, i]
        a = ti.math.vec3(0.0)
        for p in range(nplanes):
            d, nrm, covered = _wall(planes, p, x, 0.0)
            r = 2.0 * ti.max(d, 0.25 * r0)   # capped at r0/2 like the type I repulsion
            if 2.0 * d < r0 and covered:
                q2 = (r0 / r) * (r0 / r)
                q4 = q2 * q2
                a += D * (q4 * q4 * q4 - q4) / r * nrm
        f3[ACC, i] += a


@cached
@ti.kernel
def _project(f3: ND3, n: ti.i32, planes: PLANES, nplanes: ti.i32, dmin: ti.f32, depth: ti.f32,
             serial: ti.template()):
    """Collision response for the implicit solvers: an agent closer than ``dmin`` to a wall (or
    behind it, by less than ``depth``) is put back at ``dmin`` and loses its velocity into the wall."""
    ti.loop_config(serialize=serial)
    for i in range(n):
        x = f3[POS, i]
        v = f3[VEL, i]
        for p in range(nplanes):
            d, nrm, covered = _wall(planes, p, x, depth)   # padded: agents squeezed out at an edge
            if covered and -depth < d < dmin:
                x += (dmin - d) * nrm
                vn = v.dot(nrm)
                if vn < 0.0:
                    v -= vn * nrm
        f3[POS, i] = x
        f3[VEL, i] = v


@cached
@ti.kernel
def _copy_state(f1: ND1, mirror1: ND1, mirror_ids: NDI, src_row: ti.i32, n: ti.i32, serial: ti.template()):
    ti.loop_config(serialize=serial)
    for j in range(n):
        i = mirror_ids[src_row, j]
        mirror1[DENSITY, j] = f1[DENSITY, i]
        mirror1[PRESSURE, j] = f1[PRESSURE, i]


class MirrorParticles(FluidBoundary):
    """Type II virtual particles mirrored across planar walls, in the same time step."""

    default_name = "walls"
    follows_agents = True
    reads = ("pos", "vel", "mass", "density", "pressure")
    writes = ("density", "acc")

    cutoff = Param(1.0, min=0.05, max=4.0, doc="agents closer than cutoff x h to a wall get a mirror")
    per_agent = Param(3, min=1, max=6, doc="most mirrors per agent (3 in a box corner, section 4.1.3)")
    wall = Param("no_slip", choices=("no_slip", "free_slip"),
                 doc="mirror velocity: opposite (no-slip, the ISO report's) or reflected in the wall (free-slip)")
    repulsion = Param(0.01, min=0.0, max=100.0,
                      doc="least D of eq. 7 (agent-mirror), as a fraction of c^2; D >= |v|max^2 (0: off)")
    contact = Param(1.0, min=0.05, max=10.0,
                    doc="r0 of eq. 7 in fluid spacings: the agent-mirror distance where the repulsion starts")

    def __init__(self, geometry=None, name=None, enabled=True, **params):
        super().__init__(name, enabled, **params)
        self.geometry = as_boundaries(geometry)
        self.mirrors = None
        self._planes = None
        self._nplanes = 0

    def _geometry(self):
        return geometry_of(self)

    def _setup(self, fluid: Fluid) -> None:
        s = self.swarm
        want = s.capacity * self.per_agent
        if self.mirrors is not None and self.mirrors.capacity >= want:
            return
        geo = self._geometry()
        planes = geo.planes()
        if not planes:
            raise GeometryError(f"{self.param_prefix}: mirror particles need planar walls (box, jar, plane); "
                                f"these boundaries have none: use WallWeights or VirtualParticles")
        if len(planes) > MAX_PLANES:
            raise GeometryError(f"{self.param_prefix}: {len(planes)} planar walls; at most {MAX_PLANES}")
        arr = np.zeros((MAX_PLANES, 16), np.float32)
        for k, w in enumerate(planes):
            big = 3.0e38
            lo = [max(-big, float(c)) for c in w.lo]
            hi = [min(big, float(c)) for c in w.hi]
            arr[k] = [*w.point, *w.normal, *w.u, *w.v, lo[0], lo[1], hi[0], hi[1]]
        self._planes = ti.ndarray(ti.f32, arr.shape)
        self._planes.from_numpy(arr)
        self._nplanes = len(planes)
        st, sp = self.stage, s.space
        name = f"{s.name}_{self.name}"
        if self.mirrors is not None:
            st.remove_swarm(self.mirrors.name)
        st.remove_swarm(name)
        self.mirrors = st.swarm(name, want, space=sp, static=True)
        self.mirrors.add_param("source", 1, 0, dtype="int")
        self.mirrors.may_die = True
        if sp.bounds is None:
            lo, hi = geo.bounds()
            m = 2.0 * fluid.smoothing
            sp.set_bounds(np.asarray(lo) - m, np.asarray(hi) + m)
            sp.bin()

    def prepare(self, fluid: Fluid, dt: float) -> None:
        from ... import backend
        self._setup(fluid)
        s, m = self.swarm, self.mirrors
        per = self.per_agent
        row = m.attrs["source"].row
        m.resize(s.n * per)     # the kernel fills every slot; empty ones are dropped below
        _make_mirrors(s.f3, s.f1, s.n, self._planes, self._nplanes, self.cutoff * fluid.smoothing,
                      m.f3, m.f1, m.i1, row, per, int(self.wall == "no_slip"), backend.serial(s.n))
        m.space.bin_swarm(m)   # drops the empty slots, sorts mirrors by cell

    def after_density(self, fluid: Fluid) -> None:
        from ... import backend
        m = self.mirrors
        _copy_state(self.swarm.f1, m.f1, m.i1, m.attrs["source"].row, m.n, backend.serial(m.n))

    def fluid_slots(self, fluid: Fluid, dt: float) -> dict:
        m = self.mirrors
        FLUID_U.put(fluid.uniforms, mirror_friction=2.0 if self.wall == "no_slip" else 0.0)
        return {"mp": (True, m.f3, m.f1, m.space.cell_start(m)), "mp_source": (m.i1, m.attrs["source"].row)}

    def after_forces(self, fluid: Fluid, dt: float) -> None:
        from ... import backend
        if self.repulsion <= 0 or not fluid.explicit:   # implicit solvers: the wall is in the constraint
            return
        s = self.swarm
        D = max(self.repulsion * fluid.sound_speed() ** 2, self.stage.vmax(s.name) ** 2)
        _mirror_repulsion(s.f3, s.n, self._planes, self._nplanes, self.contact * fluid_spacing(fluid), D,
                          backend.serial(s.n))

    def after_step(self, dt: float) -> None:
        """Implicit solvers: a mirror's gradient vanishes as its agent reaches the wall (the two
        meet), so agents that come closer than a quarter spacing are put back (collision response,
        as in Macklin & Müller 2013's loop). The explicit solver has eq. 7's repulsion instead."""
        from ... import backend
        f = fluid_of(self.swarm)
        s = self.swarm
        if f is None or f.explicit or self._planes is None or s.n == 0:
            return
        sf = fluid_spacing(f)
        _project(s.f3, s.n, self._planes, self._nplanes, 0.25 * sf, f.smoothing, backend.serial(s.n))

    def length_scale(self):
        f = fluid_of(self.swarm)
        if f is None or self.swarm.n == 0 or self.repulsion <= 0 or not f.explicit:
            return None
        return 0.25 * self.contact * fluid_spacing(f)

    def detach(self) -> None:
        if self.mirrors is not None and self.stage is not None:
            self.stage.remove_swarm(self.mirrors.name)
            self.mirrors = None
        super().detach()
