"""Helpers shared by the boundary methods."""
from ...errors import GeometryError


def as_boundaries(obj):
    """A Boundaries from a shape, a list of shapes (containers), a Boundaries, or None."""
    if obj is None:
        return None
    from ...geometry import Boundaries
    if isinstance(obj, Boundaries):
        return obj
    if isinstance(obj, (list, tuple)):
        return Boundaries(containers=list(obj))
    if hasattr(obj, "distance"):
        return Boundaries(containers=[obj])
    raise GeometryError(f"{obj!r} is not a shape or Boundaries")


def fluid_of(swarm):
    """The fluid solver behavior of ``swarm`` (any :class:`~isoflow.behaviors.solver.FluidSolver`;
    None if it has none)."""
    from ..solver import FluidSolver
    if swarm is None:
        return None
    for b in swarm.behaviors:
        if isinstance(b, FluidSolver):
            return b
    return None


def fluid_spacing(fluid) -> float:
    """The lattice spacing of a fluid's agents, estimated as (m / rho0)^(1/3)."""
    s = fluid.swarm
    if s.n == 0:
        return 0.5 * fluid.smoothing
    m = s.median_mass()
    return (m / fluid.rest_density) ** (1.0 / 3.0)


def geometry_of(behavior):
    """The boundaries a boundary behavior acts on: its own, or the sketch's containers."""
    if behavior.geometry is not None:
        return behavior.geometry
    st = behavior.stage
    geo = st.boundaries() if st is not None else None
    if geo is not None:
        return geo
    raise GeometryError(f"{behavior.param_prefix}: no geometry: give {type(behavior).__name__}(container) or "
                        f"add containers to the sketch with self.container(...)")
