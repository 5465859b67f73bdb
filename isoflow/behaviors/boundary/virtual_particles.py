"""Virtual particles of type I (ISO report section 2.1.3, eq. 7).

Fixed particles sampled on the boundary surface (trimesh for meshes) form a
static swarm in the fluid's space. They take part in the fluid's sums:

* density: ``rho_i += sum_b m_b W_poly6``. The ISO report: "in order to correctly
  calculate the density of the real particles at the boundary, several layers
  of virtual particles type I have to be initialized". The layers continue the
  fluid's lattice behind the wall: layers ``s_b`` apart from depth ``s/2`` to
  beyond ``h`` (a fluid lattice rests with its first layer ``s/2`` in front of
  the wall), each agent with the volume of a fluid agent, ``m_b = m_fluid
  (s_b / s)^3`` for a boundary spacing ``s_b``. A fluid lattice resting on a
  flat wall then sees a complete kernel sum: its first layer has the rest
  density instead of about half of it. (A single sheet normalised by Akinci et
  al.'s volume ``1 / sum_b W`` was tried first: it over-counts the wall,
  1.77 rho0 in the box's corners, and the Tait pressure exploded);
* pressure: the symmetric eq. 8 with the agent's own pressure mirrored onto the
  boundary particle (``pressure = "mirror"``), or with zero wall pressure;
* viscosity: eq. 11 with the wall at rest, scaled by ``friction``: the wall
  drags the fluid and takes energy out of it, which is what stops the ISO report's
  drops from bouncing on the jar's floor for ever (section 5.1.1);
* the repulsion of eq. 7, of Lennard-Jones form with exponents 12 and 4::

      f_ij = D ((r0 / r)^12 - (r0 / r)^4) x_ij / r^2   for r <= r0,

  as an acceleration, with ``D = max(repulsion * c^2, |v|max^2)``: the ISO report
  takes D "of the same scale as the square of the largest velocity" and its
  behavior kept the agents' maximal velocity for it (section 4.1.3); here
  |v|max is the swarm's, measured every step, and c the fluid's sound speed
  gives a floor. An agent coming in at |v| then stops at r ~ 0.85 r0: the
  barrier D (r0/r)^10 / 10 exceeds |v|^2 / 2. The force is capped at
  r = r0 / 2 (explicit steps cannot resolve r^-13 closer than that), and
  ``r0`` a fraction of
  the fluid's spacing (the ISO report: "close to the initial particle spacing";
  default one spacing: the distance from a resting fluid's first layer to the
  first boundary layer, so the repulsion is zero at rest and acts as soon as
  an agent presses on the wall).

The boundary is sampled at half the fluid spacing by default: measured on a
settled 10-layer water column (tests/test_boundary.py), a wall sampled at the
fluid spacing left the mid-depth pressure 11% above rho0 g (H - y) and the
column ringing; at half the spacing 8%, and its kinetic energy 15 times lower.
With r0 at the resting distance instead of one spacing, a drop falling 1 m
into the jar pushed 2 of 1,728 agents through the wall.

Limits: the ISO report's leaks came from steps longer than the cut-off (section 5.1.1);
here the adaptive step keeps every move below ``cfl * r0 / 4`` (a length scale
of the step) and below ``cfl * sqrt(r0 / (4 |a|max))``, so the repulsion is
always felt and resolved; fast agents near walls make the steps short. A boundary sampled coarser than ``r0`` has gaps: keep ``spacing``
at or below the fluid spacing.
"""
import math

import numpy as np

from ...errors import GeometryError
from ...params import Param
from ..fluid import U as FLUID_U, Fluid, FluidBoundary
from .common import as_boundaries, fluid_of, fluid_spacing, geometry_of


class VirtualParticles(FluidBoundary):
    """Boundary particles of type I with the repulsion of eq. 7 (ISO report section 2.1.3)."""

    default_name = "walls"
    reads = ("pos", "vel", "density", "pressure")
    writes = ("density", "acc")

    spacing = Param(0.0, min=0.0, max=1e3, doc="distance between boundary particles; 0: half the fluid spacing")
    layers = Param(0, min=0, max=8, doc="layers of boundary particles behind the surface; 0: ceil(h / spacing)")
    repulsion = Param(0.01, min=0.0, max=100.0,
                      doc="least D of eq. 7 as a fraction of c^2 (c: sound speed); D >= |v|max^2 always")
    cutoff = Param(1.0, min=0.05, max=10.0, doc="r0 of eq. 7 in fluid spacings")
    pressure = Param("mirror", choices=("mirror", "zero"),
                     doc="boundary particles carry the agent's pressure (mirror) or none (zero)")
    friction = Param(1.0, min=0.0, max=100.0, doc="scale of the wall's viscous drag (eq. 11 with v_b = 0)")

    def __init__(self, geometry=None, name=None, enabled=True, **params):
        super().__init__(name, enabled, **params)
        self.geometry = as_boundaries(geometry)
        self.particles = None       # the static boundary swarm
        self._built_for = None

    def _geometry(self):
        return geometry_of(self)

    def boundary_spacing(self, fluid: Fluid) -> float:
        return self.spacing if self.spacing > 0 else 0.5 * fluid_spacing(fluid)

    def r0(self, fluid: Fluid) -> float:
        return self.cutoff * fluid_spacing(fluid)

    def layer_count(self, fluid: Fluid) -> int:
        if self.layers > 0:
            return self.layers
        sb = self.boundary_spacing(fluid)
        return max(1, math.ceil((fluid.smoothing - 0.5 * fluid_spacing(fluid)) / sb - 0.05) + 1)

    def length_scale(self):
        f = fluid_of(self.swarm)
        if f is None or self.swarm.n == 0 or not f.explicit:   # implicit solvers: no eq. 7 repulsion
            return None
        return 0.25 * self.r0(f)

    def _build(self, fluid: Fluid) -> None:
        s = self.boundary_spacing(fluid)
        sf = fluid_spacing(fluid)
        layers = self.layer_count(fluid)
        m_fluid = self.swarm.median_mass() if self.swarm.n else fluid.rest_density * sf ** 3
        key = (round(s, 9), layers, round(m_fluid, 12))
        if key == self._built_for:
            return
        geo = self._geometry()
        # layers at s/2, s/2 + s_b, ... behind the wall: a fluid lattice resting half a fluid spacing
        # in front of it is one fluid spacing from the first layer, where eq. 7 starts
        pts, _ = geo.sample_surface(s, layers=layers, offset=0.5 * sf)
        if len(pts) == 0:
            raise GeometryError(f"{self.param_prefix}: the boundary surface gave no particles at spacing {s:g}")
        st, sp = self.stage, self.swarm.space
        name = f"{self.swarm.name}_{self.name}"
        if self.particles is not None:
            st.remove_swarm(self.particles.name)
        st.remove_swarm(name)
        self.particles = st.swarm(name, len(pts), space=sp, static=True, color=(0.6, 0.6, 0.65), size=0.5 * s)
        self.particles.add_points(pts, mass=m_fluid * (s / sf) ** 3)
        if sp.bounds is None:
            lo, hi = geo.bounds()
            m = 2.0 * fluid.smoothing
            sp.set_bounds(np.asarray(lo) - m, np.asarray(hi) + m)
        sp.bin()
        self._built_for = key

    def prepare(self, fluid: Fluid, dt: float) -> None:
        self._build(fluid)

    def fluid_slots(self, fluid: Fluid, dt: float) -> dict:
        b = self.particles
        D = max(self.repulsion * fluid.sound_speed() ** 2, self.stage.vmax(self.swarm.name) ** 2)
        FLUID_U.put(fluid.uniforms, virtual_strength=D, virtual_r0=self.r0(fluid), virtual_repulsion=1,
                    virtual_mirror_pressure=int(self.pressure == "mirror"), virtual_friction=self.friction)
        if not fluid.explicit:
            FLUID_U.put(fluid.uniforms, virtual_density_scale=self.density_scale(fluid))
        return {"bp": (True, b.f3, b.f1, b.space.cell_start(b))}

    def density_scale(self, fluid) -> float:
        """For the implicit solvers: the factor on the boundary particles' share that gives an
        agent of a fluid lattice resting on a flat wall (half a fluid spacing from it) exactly
        rho0 with the solver's kernel (``fluid.kernel_np``). The layers, from half a fluid
        spacing behind the wall at the boundary spacing, leave the slab next to the wall
        empty and sample the coarse kernel (h = 2 spacings) otherwise than the fluid lattice:
        measured, they give 43% of the missing share with the cubic kernel, and a solver that
        drives the density to rho0 exactly then pulls the first layer half a spacing into the
        wall. The explicit solver keeps the unscaled particles (its pressure is clamped and
        the repulsion of eq. 7 holds the layer)."""
        sf = fluid_spacing(fluid)
        sb = self.boundary_spacing(fluid)
        layers = self.layer_count(fluid)
        key = (round(sf, 12), round(sb, 12), layers, round(fluid.smoothing, 12), type(fluid).__name__)
        if getattr(self, "_scale_key", None) != key:
            h = fluid.smoothing
            m = int(math.ceil(h / sf)) + 1
            ax = sf * np.arange(-m, m + 1)
            fl = np.array([[x, 0.5 * sf + k * sf, z] for x in ax for z in ax for k in range(m + 1)])
            mb = int(math.ceil(h / sb)) + 1
            axb = sb * np.arange(-mb, mb + 1)
            bl = np.array([[x, -0.5 * sf - k * sb, z] for x in axb for z in axb for k in range(layers)])
            full = np.array([[x, 0.5 * sf + k * sf, z] for x in ax for z in ax for k in range(-m - 1, m + 1)])
            a = np.array([0.0, 0.5 * sf, 0.0])
            W = fluid.kernel_np
            rest = W(np.linalg.norm(full - a, axis=1)).sum()       # per unit fluid mass
            own = W(np.linalg.norm(fl - a, axis=1)).sum()
            wall = (sb / sf) ** 3 * W(np.linalg.norm(bl - a, axis=1)).sum()
            self._scale = float((rest - own) / wall) if wall > 0 else 1.0
            self._scale_key = key
        return self._scale

    def detach(self) -> None:
        if self.particles is not None and self.stage is not None:
            self.stage.remove_swarm(self.particles.name)
            self.particles = None
        super().detach()
