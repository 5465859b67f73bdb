"""Interactions between swarms that share a grid space (ISO: parameters in several spaces).

A behavior of one swarm reads another swarm's rows through the space they share:
the other swarm is binned on the same grid, so its agents near ``x`` are found with
the same ``row_range`` pattern and its own ``cell_start``. Both swarms must be in
the same :class:`~isoflow.space.GridSpace` (``stage.swarm(..., space="water")``).

* :class:`CarriedByFluid` -- agents (fish) in an SPH fluid feel the fluid's
  velocity, interpolated at their positions with the poly6 kernel of the fluid
  (ISO report eqs. 5-6 and 13)::

      u(x) = sum_j m_j / rho_j  v_j  W_poly6(x - x_j, h)

  (optionally Shepard-normalised by ``sum_j m_j / rho_j W``), and relax toward it:
  ``a_i = drag (u(x_i) - v_i)``. The fluid is pushed back with the equal and
  opposite force ``-m_i a_i``, shared among the fluid agents around the fish in
  proportion to ``m_j / rho_j W_ij`` (weights summing to one), so the pair conserves
  linear momentum exactly (``reaction = 1``; 0 is a one-way coupling).
* :class:`AvoidSwarm` -- agents (birds) steer away from another swarm (a fluid
  surface, the drops of a splash): the gradient of the other swarm's SPH colour
  field ``c(x) = sum_j V_j W_poly6(x - x_j)`` (``V_j = m_j / rho_j``: about 1 inside
  a fluid, 1/2 at its surface, 0 outside) points into it, and
  ``a = -strength * h * (grad c(x) + grad c(x + v * lookahead))``: about ``strength``
  at a surface; the probe ahead makes agents turn before they reach it (deep
  inside a uniform fluid grad c vanishes).

The fluid's densities are those of its last density pass: this step's if the
fluid swarm was created before the swarm carrying the coupling (swarms step in
creation order), else the previous step's.
"""
import math

import taichi as ti

from .. import backend
from ..errors import ParamError
from ..kernels import coefficient_values, coeffs_from, poly6, poly6_grad
from ..params import Param
from ..space import GridND, cell_coord, load_grid, reach, row_range
from ..swarm import ACC, DENSITY, IDX, MASS, ND1, ND3, POS, VEL
from ..uniforms import Derived, UniformLayout, Uniforms
from .base import Behavior
from ..launch import cached

vec3 = ti.math.vec3
UNI = ti.types.ndarray(dtype=ti.f32, ndim=1)

# uniform blocks: kernel constants (6), then the coupling's values; laid out from the Params after the
# classes (CARRIED_U, AVOID_U)
U_LEN = 16


@ti.func
def _volume(other1: ti.template(), j: ti.i32, fixed: ti.f32) -> ti.f32:
    v = fixed
    if fixed <= 0.0:
        v = other1[MASS, j] / ti.max(other1[DENSITY, j], 1e-12)
    return v


@cached
@ti.kernel
def _carried(agents3: ND3, agents1: ND1, n_agents: ti.i32, other3: ND3, other1: ND1, other_cells: IDX, grid: GridND,
             u: UNI, serial: ti.template()):
    """The agents (``agents3``, ``agents1``: their vec3 and scalar rows) take the other swarm's
    interpolated velocity (``other3``, ``other1``, binned by ``other_cells``) and push it back."""
    ti.loop_config(serialize=serial)
    for i in range(n_agents):
        g = load_grid(grid)  # per agent, into registers (see fluid._density_pass)
        k = coeffs_from(u, CARRIED_U.kernel)
        drag, react, norm = u[CARRIED_U.drag], u[CARRIED_U.reaction], u[CARRIED_U.normalize]
        xi = agents3[POS, i]
        c = cell_coord(xi, g)
        R = reach(k.h, g)
        S = 0.0
        U = vec3(0.0)
        for dz, dy in ti.ndrange((-R, R + 1), (-R, R + 1)):
            b, e = row_range(other_cells, g, c, dy, dz, R)
            for j in range(b, e):
                d = xi - other3[POS, j]
                r2 = d.dot(d)
                if r2 < k.h2:
                    w = _volume(other1, j, 0.0) * poly6(r2, k)
                    S += w
                    U += w * other3[VEL, j]
        if S > 0.0:
            uf = U
            if norm != 0.0:
                uf = U / S
            ai = drag * (uf - agents3[VEL, i])
            agents3[ACC, i] += ai
            if react != 0.0:
                F = (react * agents1[MASS, i]) * ai
                for dz, dy in ti.ndrange((-R, R + 1), (-R, R + 1)):
                    b, e = row_range(other_cells, g, c, dy, dz, R)
                    for j in range(b, e):
                        d = xi - other3[POS, j]
                        r2 = d.dot(d)
                        if r2 < k.h2:
                            w = _volume(other1, j, 0.0) * poly6(r2, k) / S
                            ti.atomic_add(other3[ACC, j], (-w / other1[MASS, j]) * F)


@cached
@ti.kernel
def _avoid(agents3: ND3, n_agents: ti.i32, other3: ND3, other1: ND1, other_cells: IDX, grid: GridND, u: UNI,
           serial: ti.template()):
    """The agents steer down the gradient of the other swarm's colour field."""
    ti.loop_config(serialize=serial)
    for i in range(n_agents):
        g = load_grid(grid)  # per agent, into registers (see fluid._density_pass)
        k = coeffs_from(u, AVOID_U.kernel)
        fixed = u[AVOID_U.agent_volume]
        scale = -u[AVOID_U.strength] * k.h
        look = u[AVOID_U.lookahead]
        grad = vec3(0.0)
        npts = 2 if look * agents3[VEL, i].norm() > 1e-3 * k.h else 1   # at rest the probe is the agent
        for p in range(npts):
            xi = agents3[POS, i]
            if p == 1:
                xi += agents3[VEL, i] * look     # the probe ahead: feel a surface before crossing it
            c = cell_coord(xi, g)
            R = reach(k.h, g)
            for dz, dy in ti.ndrange((-R, R + 1), (-R, R + 1)):
                b, e = row_range(other_cells, g, c, dy, dz, R)
                for j in range(b, e):
                    d = xi - other3[POS, j]
                    r2 = d.dot(d)
                    if r2 < k.h2:
                        grad += _volume(other1, j, fixed) * poly6_grad(d, r2, k)
        agents3[ACC, i] += scale * grad


class _Coupling(Behavior):
    """Common part: the other swarm (object or name), the shared space, the smoothing length."""

    smoothing = Param(0.0, min=0.0, max=1e6, doc="kernel support h (0: the other swarm's fluid smoothing)")
    #: the subclass's uniform layout (CARRIED_U, AVOID_U below)
    layout: UniformLayout

    def __init__(self, other, name=None, enabled=True, **params):
        super().__init__(name, enabled, **params)
        self._other = other
        self.uniforms = Uniforms(U_LEN)

    @property
    def other(self):
        o = self._other
        if isinstance(o, str):
            if self.stage is None:
                raise ParamError(f"{self.param_prefix}: swarm {o!r} is given by name but there is no stage")
            o = self.stage[o]
        return o

    def h(self) -> float:
        if self.smoothing > 0:
            return self.smoothing
        from .solver import FluidSolver
        for b in self.other.behaviors:
            if isinstance(b, FluidSolver):
                return b.smoothing
        raise ParamError(f"{self.param_prefix}: swarm {self.other.name!r} has no Fluid behavior; "
                         f"give smoothing= explicitly")

    def neighbor_radius(self):
        try:
            return self.h()
        except ParamError:
            return None

    def _arrays(self):
        s, o = self.swarm, self.other
        if o is s:
            raise ParamError(f"{self.param_prefix}: a swarm cannot be coupled to itself")
        sp = s.space
        if sp is None or o.space is not sp:
            raise ParamError(f"{self.param_prefix}: swarms {s.name!r} and {o.name!r} must share one grid space "
                             f"(create both with stage.swarm(..., space=<the same name>))")
        self.layout.put(self.uniforms, kernel=coefficient_values(self.h()))
        return o, sp


class CarriedByFluid(_Coupling):
    """Agents carried by another swarm's SPH velocity field, pushing it back (equal and opposite)."""

    default_name = "carried"
    reads = ("pos", "vel", "mass")
    writes = ("acc",)
    drag = Param(4.0, min=0.0, max=1e6, doc="how fast agents take the fluid's velocity (1/s)")
    reaction = Param(1.0, min=0.0, max=1.0, doc="share of the equal and opposite push on the fluid (1: momentum conserved)")
    normalize = Param(False, doc="Shepard-normalise the interpolated velocity (full speed up to the free surface)")

    def dt_limit(self, vmax, amax):
        return 1.0 / self.drag if self.drag > 0 else math.inf

    def apply(self, dt):
        s = self.swarm
        if not s.n or self.drag == 0.0:
            return
        o, sp = self._arrays()
        if not o.n:
            return
        CARRIED_U.put(self.uniforms, drag=self.drag, reaction=self.reaction, normalize=self.normalize)
        # the reaction scatters with atomics onto the fluid: serial on the CPU keeps it reproducible
        serial = backend.on_cpu() if self.reaction > 0 else backend.serial(s.n, heavy=True)
        _carried(s.f3, s.f1, s.n, o.f3, o.f1, sp.cell_start(o), sp.grid, self.uniforms.sync(), serial)


class AvoidSwarm(_Coupling):
    """Steer away from another swarm: a = -strength * h * grad(colour field of the other swarm),
    at the agent and at a probe ahead of it."""

    default_name = "avoid"
    reads = ("pos",)
    writes = ("acc",)
    strength = Param(4.0, min=-1e6, max=1e6, doc="push at the other swarm's surface (units/s^2); negative attracts")
    agent_volume = Param(0.0, min=0.0, max=1e6, doc="volume of one other agent (0: its mass / density, as SPH)")
    lookahead = Param(0.2, min=0.0, max=100.0, doc="also feel the swarm at x + v * lookahead (s): turn before reaching it")

    def apply(self, dt):
        s = self.swarm
        if not s.n or self.strength == 0.0:
            return
        o, sp = self._arrays()
        if not o.n:
            return
        AVOID_U.put(self.uniforms, agent_volume=self.agent_volume, strength=self.strength, lookahead=self.lookahead)
        _avoid(s.f3, s.n, o.f3, o.f1, sp.cell_start(o), sp.grid, self.uniforms.sync(), backend.serial(s.n, heavy=True))


#: the couplings' uniform blocks (see :class:`isoflow.uniforms.UniformLayout`): the kernel constants of the
#: shared smoothing length, then the Params the kernels read
_KERNEL = Derived("kernel", 6, "h, h^2 and the constants of eqs. 13-15 (isoflow.kernels.coefficient_values)")
CARRIED_U = CarriedByFluid.layout = UniformLayout(CarriedByFluid, [_KERNEL, "drag", "reaction", "normalize"],
                                                  size=U_LEN)
AVOID_U = AvoidSwarm.layout = UniformLayout(AvoidSwarm, [_KERNEL, "agent_volume", "strength", "lookahead"],
                                            size=U_LEN)
