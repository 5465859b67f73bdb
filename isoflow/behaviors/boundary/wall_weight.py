"""Wall weight functions: Harada, Koshizuka & Kawaguchi 2007 (ISO report section 6.1, eqs. 16-19).

The boundary is a signed distance field (section 6.1.1): phi(x) > 0 in the
fluid's free space, the wall normal n = grad phi / |grad phi|. No boundary
particles exist at run time. A layer of wall particles placed on a lattice
behind a plane wall (figure 6) is summed *once*, for the current smoothing
length, as functions of the distance d to the wall, and tabulated:

* ``Z_rho(d) = sum_w V_w W_poly6`` : the wall's part of the density (eq. 16),
  ``rho_i += rho0 Z_rho(phi_i)``; it fills the kernel deficiency at the wall so
  the first fluid layer has the rest density instead of about half of it;
* ``Z_visc(d) = sum_w V_w lap W_visc`` : wall friction (eq. 17),
  ``a_i += -(mu / rho_i) friction Z_visc(phi_i) v_i`` (the wall is at rest);
* ``Z_grad(d) = |sum_w V_w grad W_spiky . n|`` : the wall's part of the symmetric
  pressure force with the agent's own pressure mirrored onto the wall particles,
  ``a_i += 2 (p_i / rho_i^2) rho0 Z_grad(phi_i) n``; it balances the pressure of
  the fluid above a floor (hydrostatics);
* eq. 18, the pressure term of the ISO report: an agent closer than ``d`` to the wall
  is pushed back by the penetration, ``f_i = m_i (d - phi_i) n / dt^2``. This
  "force" is a position correction in disguise (it scales with 1/dt^2, so it
  cannot enter the adaptive step's acceleration bound without driving dt to
  zero): integrated over the step it moves the agent by ``(d - phi_i) n`` and
  adds ``(d - phi_i) n / dt`` to its velocity, which is how it is applied,
  after the integration (``after_step``). An agent that came in at ``|v_n|``
  during the step leaves with ``v_n + (d - phi)/dt ~ 0``: the impact is
  inelastic, nothing bounces. The velocity change is applied only to velocity
  *into* the wall, and never more than it: the interpolated field reads less
  than the true distance at edges and corners (half of it on a 90 degree edge),
  and the literal eq. 18 then kicked resting agents out of a jar's corners at
  12 m/s.

``V_w`` is the volume that an agent of the fluid lattice has (``m / rho0`` with
the mass calibrated by :func:`isoflow.behaviors.fluid.block_mass`), so a fluid
lattice resting on the wall at half a spacing sees the complete kernel sum.
Tables are linear in d (64 samples over [0, h]) and interpolated linearly at run
time; the distance field is a grid (cell h/2 by default) sampled trilinearly.

Limits: the field is only as sharp as its grid (corners are rounded by about
one cell); walls thinner than a cell are not seen; an agent that moves more
than ``d`` + h in one step can cross a thin wall -- the adaptive step keeps
moves below ``cfl * h`` and eq. 18's distance is a length scale of the step.
"""
import math

import numpy as np
import taichi as ti

from ...params import Param
from ...swarm import ND3, POS, VEL
from ...geometry.device import SDF3, DistanceGrid, sdf_info, sdf_normal, sdf_value
from ..fluid import U as FLUID_U, UNI, Fluid, FluidBoundary
from .common import as_boundaries, fluid_of, fluid_spacing, geometry_of
from ...launch import cached

NZ = 64


@cached
@ti.kernel
def _push_back(f3: ND3, n: ti.i32, sdf: SDF3, u: UNI, d: ti.f32, inv_dt: ti.f32, serial: ti.template()):
    """Eq. 18 integrated over the step: x += (d - phi) n, and the velocity into the wall, at
    most (d - phi) / dt, is taken away (never added: see the module docstring)."""
    sdf_grid = sdf_info(u, FLUID_U.sdf)
    ti.loop_config(serialize=serial)
    for i in range(n):
        x = f3[POS, i]
        phi = sdf_value(sdf, sdf_grid, x)
        if phi < d:
            nrm = sdf_normal(sdf, sdf_grid, x)
            f3[POS, i] = x + (d - phi) * nrm
            v = f3[VEL, i]
            vn = v.dot(nrm)
            if vn < 0.0:
                f3[VEL, i] = v - ti.max(vn, -(d - phi) * inv_dt) * nrm


def wall_tables(h: float, spacing: float, nz: int = NZ) -> np.ndarray:
    """Z_rho, Z_grad, Z_visc, Z_cubic, Z_cgrad (rows) at d = linspace(0, h, nz) for a plane wall
    (figure 6).

    Z_cubic and Z_cgrad = |sum_w V_w grad W_cubic . n| are the implicit solvers' (DFSPH, PBF)
    density share of the wall and its gradient, with their kernel (the cubic spline scaled to
    the poly6 lattice sum, :func:`isoflow.kernels.cubic_lattice_scale`).

    Wall particles on the lattice of the fluid, behind the plane: normal
    offsets -(s/2 + k s), lateral offsets (a s, b s) aligned with the agent.
    """
    from .. import fluid as fl
    s = float(spacing)
    V = 1.0 / fl.lattice_density(s, h, 1.0)
    m = int(math.ceil(h / s)) + 1
    lat = s * np.arange(-m, m + 1)
    ax, az = np.meshgrid(lat, lat, indexing="ij")
    ax, az = ax.ravel(), az.ravel()
    layers = -(0.5 * s + s * np.arange(int(math.ceil(h / s)) + 1))
    d = np.linspace(0.0, h, nz)
    from ...kernels import cubic_dw_np, cubic_lattice_scale, cubic_np
    sigma = cubic_lattice_scale(s, h)
    out = np.zeros((5, nz))
    c_poly = 315.0 / (64.0 * math.pi * h ** 9)
    c_spiky = 15.0 / (math.pi * h ** 6)
    c_lap = 45.0 / (math.pi * h ** 6)
    for k, di in enumerate(d):
        dy = di - layers[:, None]                       # agent minus wall particle, normal part (> 0)
        r2 = ax[None, :] ** 2 + az[None, :] ** 2 + dy ** 2
        r = np.sqrt(r2)
        inside = r < h
        w = np.where(inside, c_poly * (h * h - r2) ** 3, 0.0)
        with np.errstate(divide="ignore", invalid="ignore"):
            gn = np.where(inside & (r > 0), -3.0 * c_spiky * (h - r) ** 2 / r * dy, 0.0)
        lap = np.where(inside, c_lap * (h - r), 0.0)
        with np.errstate(divide="ignore", invalid="ignore"):
            gc = np.where(inside & (r > 0), cubic_dw_np(r, h) / r * dy, 0.0)   # grad W_cubic . n
        out[0, k] = V * w.sum()
        out[1, k] = -V * gn.sum()   # the gradient points into the wall (-n): store its size
        out[2, k] = V * lap.sum()
        out[3, k] = V * sigma * cubic_np(r, h).sum()   # Z_cubic: the implicit solvers' Z_rho
        out[4, k] = -V * sigma * gc.sum()              # its gradient's size (d/dd Z_cubic = -Z_cgrad)
    out[:, -1] = 0.0
    return out.astype(np.float32)


class WallWeights(FluidBoundary):
    """Harada 2007 wall weight functions (ISO report eqs. 16-19) on a signed distance field."""

    default_name = "walls"
    reads = ("pos", "vel", "density", "pressure")
    writes = ("density", "acc")

    spacing = Param(0.0, min=0.0, max=1e3,
                    doc="fluid lattice spacing of the wall particles (figure 6); 0: (m/rho0)^(1/3)")
    wall_distance = Param(0.5, min=0.0, max=10.0,
                          doc="d of eq. 18 in spacings: closer agents are pushed back by (d - phi) n / dt^2")
    push = Param(True, doc="apply eq. 18's push-back (the ISO report's wall pressure term)")
    pressure_term = Param(True, doc="wall part of the symmetric pressure force with mirrored pressure")
    friction = Param(1.0, min=0.0, max=100.0, doc="scale of the wall viscosity term Z_visc of eq. 17")
    sdf_cell = Param(0.5, min=0.05, max=4.0, doc="distance grid cell in units of the smoothing length")

    def __init__(self, geometry=None, name=None, enabled=True, **params):
        super().__init__(name, enabled, **params)
        self.geometry = as_boundaries(geometry)
        self._tables = None
        self._table_key = None
        self._sdf = None
        self._sdf_key = None
        self.grid = None

    def on_attach(self) -> None:
        if self.geometry is None and self.stage is not None:
            pass  # the sketch's containers are used at the first step

    def _geometry(self):
        return geometry_of(self)

    def _spacing(self, fluid: Fluid) -> float:
        return self.spacing if self.spacing > 0 else fluid_spacing(fluid)

    def length_scale(self):
        f = fluid_of(self.swarm)
        if f is None or not f.explicit:   # implicit solvers: the wall is in the density constraint
            return None
        return max(self.wall_distance * self._spacing(f), 0.25 * f.smoothing)

    def distance_field(self, fluid: Fluid):
        """The SDF grid (built once per cell size), uploaded as an ndarray."""
        cell = self.sdf_cell * fluid.smoothing
        key = (round(cell, 9),)
        if key != self._sdf_key:
            geo = self._geometry()
            self.grid = DistanceGrid.of(geo.sdf_grid(cell, margin=2.0 * fluid.smoothing))
            self._sdf = self.grid.device
            self._sdf_key = key
            sp = self.swarm.space
            if sp is not None and sp.bounds is None:
                lo, hi = geo.bounds()
                m = 2.0 * fluid.smoothing
                sp.set_bounds(np.asarray(lo) - m, np.asarray(hi) + m)
        return self._sdf

    def tables(self, fluid: Fluid):
        h, s = fluid.smoothing, self._spacing(fluid)
        key = (round(h, 9), round(s, 9))
        if key != self._table_key:
            zt = wall_tables(h, s)
            self._tables = ti.ndarray(ti.f32, zt.shape)
            self._tables.from_numpy(zt)
            self._table_key = key
        return self._tables

    def fluid_slots(self, fluid: Fluid, dt: float) -> dict:
        sdf = self.distance_field(fluid)
        zt = self.tables(fluid)
        h, s = fluid.smoothing, self._spacing(fluid)
        u = fluid.uniforms
        FLUID_U.put(u, wall_table_range=h, wall_table_inv_step=(NZ - 1) / h, wall_table_samples=NZ,
                    wall_push_distance=self.wall_distance * s, wall_push=int(self.push),
                    wall_pressure_term=int(self.pressure_term), wall_friction=self.friction, sdf=self.grid.info())
        return {"ww": (True, sdf, zt)}

    def after_step(self, dt: float) -> None:
        from ... import backend
        f = fluid_of(self.swarm)
        if not self.push or f is None or self._sdf is None or self.swarm.n == 0:
            return
        s = self.swarm
        # the implicit solvers keep agents at the rest distance through the density constraint; for
        # them eq. 18 is collision response only, at half the distance (at the full distance it
        # fights the constraint: the first layer rests there, and measured in the dam break the
        # mean compression doubled)
        d = self.wall_distance * self._spacing(f) * (1.0 if f.explicit else 0.5)
        _push_back(s.f3, s.n, self._sdf, f.uniforms.sync(), d, 1.0 / dt, backend.serial(s.n))

    def wall_density_fraction(self, fluid: Fluid, d: float) -> float:
        """Z_rho at distance ``d`` (for docs and tests)."""
        zt = wall_tables(fluid.smoothing, self._spacing(fluid))
        dd = np.linspace(0.0, fluid.smoothing, NZ)
        return float(np.interp(d, dd, zt[0]))
