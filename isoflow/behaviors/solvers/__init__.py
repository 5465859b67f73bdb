"""SPH pressure solvers, picked by name (``SOLVERS``), one module each named by its paper.

=========  ==============================================  ===================================
name       class                                            when to pick it
=========  ==============================================  ===================================
wcsph      :class:`isoflow.behaviors.fluid.Fluid`           the ISO report's explicit scheme;
                                                            cheap steps, springy (~1%) water
dfsph      :class:`.dfsph_bender2017.DFSPH`                 incompressible water at CFL steps
                                                            (Bender & Koschier 2015/2017)
pbf        :class:`.pbf_macklin2013.PBF`                    positions projected onto constant
                                                            density; stable at a frame's step
                                                            (Macklin & Müller 2013)
=========  ==============================================  ===================================

A fourth solver is one module with a :class:`~isoflow.behaviors.solver.FluidSolver`
subclass and one line below.
"""
from ..fluid import Fluid
from .dfsph_bender2017 import DFSPH
from .pbf_macklin2013 import PBF

SOLVERS = {
    "wcsph": Fluid,
    "dfsph": DFSPH,
    "pbf": PBF,
}


def solver_param(default: str = "dfsph"):
    """The sketch Param that picks a solver by name (declared here once for every water sketch)."""
    from ...params import Param
    return Param(default, choices=tuple(SOLVERS), rebuild=True,
                 doc="pressure solver: wcsph (explicit, the ISO report's), dfsph (Bender & Koschier 2017) "
                     "or pbf (Macklin & Müller 2013)")


def solver(name: str, **params):
    """The solver called ``name`` with ``params`` (keys it does not declare are dropped, so a
    sketch can pass every solver's values at once); an unknown name lists the valid ones."""
    from ...errors import ParamError
    from ...params import did_you_mean
    if name not in SOLVERS:
        raise ParamError(f"unknown fluid solver {name!r}; {did_you_mean(name, SOLVERS)}")
    cls = SOLVERS[name]
    decl = cls.params()
    return cls(**{k: v for k, v in params.items() if k in decl})


__all__ = ["SOLVERS", "solver", "solver_param", "Fluid", "DFSPH", "PBF"]
