"""The fluid protocol: what every SPH pressure solver offers to boundaries, couplings and the stage.

A pressure solver is a behavior (:class:`FluidSolver`) on a swarm. Three are
registered in :mod:`isoflow.behaviors.solvers` and picked by name:

* ``wcsph`` (:class:`isoflow.behaviors.fluid.Fluid`): explicit weakly
  compressible SPH, the ISO report's scheme (Müller et al. 2003, an equation of
  state, leap-frog steps bounded by the sound speed);
* ``dfsph`` (:class:`isoflow.behaviors.solvers.dfsph_bender2017.DFSPH`):
  divergence-free SPH, Bender & Koschier 2015/2017;
* ``pbf`` (:class:`isoflow.behaviors.solvers.pbf_macklin2013.PBF`): position
  based fluids, Macklin & Müller 2013.

Boundaries and couplings talk only to this protocol, never to a concrete class:
``smoothing`` (h), ``rest_density`` (rho0), ``viscosity`` (mu of the report's
eq. 11), ``sound_speed()`` (a wave speed for repulsion scales), ``uniforms``
(the block the boundary methods write their values into, laid out in
:mod:`isoflow.behaviors.fluid`), ``explicit`` (True when boundary forces
are explicit accelerations, the report's eq. 7 repulsion and mirrored pressure;
False for the implicit solvers, where walls enter the density constraint).

A solver that owns its substep (``owns_step = True``) replaces the stage's
integrator for its swarm. The stage then calls, each substep::

    predict(dt, g)     before binning (PBF: x* = x + dt (v + dt a))
    -- every space bins its swarms --
    begin(dt)          after binning, before the behaviors' forces (DFSPH: densities, factors,
                       the divergence-free solve)
    -- every behavior's apply(dt) (the solver's own adds its non-pressure forces) --
    finish(dt, g)      instead of the integrator's post pass; returns the stats
                       (max |v|^2, max |a|^2, non-finite count)

and the ``after_step`` hooks (constraints such as eq. 18's push-back) run after it.
"""
from __future__ import annotations

import math

from ..params import Param
from .base import Behavior


class FluidSolver(Behavior):
    """Base of the SPH pressure solvers: the Params every solver shares, declared once."""

    default_name = "fluid"
    #: the solver's name in :data:`isoflow.behaviors.solvers.SOLVERS`
    solver_name = ""
    #: True: boundary methods act through explicit accelerations (eq. 7, mirrored pressure)
    explicit = True
    #: True: :meth:`predict`, :meth:`begin` and :meth:`finish` replace the stage's integrator
    owns_step = False

    smoothing = Param(0.1, min=1e-4, max=1e3, doc="smoothing length h, the kernels' support (section 3.2.4)")
    rest_density = Param(1000.0, min=1e-9, max=1e9, doc="rest density rho0 of eqs. 9 and 10")
    viscosity = Param(3.5, min=0.0, max=1e9, doc="viscosity coefficient mu of eq. 11")

    def neighbor_radius(self):
        return self.smoothing

    def sound_speed(self) -> float:
        """A wave speed (m/s) for scales such as eq. 7's repulsion; incompressible solvers have
        no sound speed and give the speed of a gravity wave one smoothing length deep."""
        return math.sqrt(9.81 * self.smoothing)

    @property
    def boundaries(self) -> list:
        """The enabled boundary behaviors of this swarm: they take part in the solver's passes."""
        from .fluid import FluidBoundary
        return [b for b in self.swarm.behaviors.active() if isinstance(b, FluidBoundary)]

    # -- solver-owned substep (see the module docstring) ----------------------------
    def predict(self, dt: float, g) -> None:
        pass

    def begin(self, dt: float) -> None:
        pass

    def finish(self, dt: float, g):
        raise NotImplementedError

    def solver_stats(self) -> dict:
        """Figures of the last substep for the live panel and the bench (iterations, density error)."""
        return {}
