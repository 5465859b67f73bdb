"""Boundaries of the fluid (ISO report sections 2.1.3, 4.1.3, 5.1.1, 6.1).

* the shapes they act on live in :mod:`isoflow.geometry` (exact signed distances,
  the free-space field ``phi``, its SDF grid with a disk cache, planar walls,
  surface samples); they are re-exported here, so ``from isoflow.behaviors.boundary
  import Jar, WallWeights`` keeps working;
* :class:`VirtualParticles`: boundary particles of type I with eq. 7's repulsion;
* :class:`MirrorParticles`: type II mirror particles, in the same time step;
* :class:`WallWeights`: Harada 2007 wall weight functions (eqs. 16-19);
* :class:`Collide`: a projection constraint for any swarm.

``METHODS`` maps the names a preset uses to the three fluid methods.
"""
from ...geometry import (Boundaries, Bowl, Box, Cylinder, Jar, Mesh, Plane, SDFGrid, Shape, Sphere, Wall, cache_dir,
                         leaked, rotation_matrix)
from .collide import Collide
from .mirror_particles import MirrorParticles
from .virtual_particles import VirtualParticles
from .wall_weight import WallWeights

METHODS = {"wall_weights": WallWeights, "virtual_particles": VirtualParticles, "mirror_particles": MirrorParticles}

__all__ = ["Shape", "Box", "Jar", "Cylinder", "Sphere", "Bowl", "Plane", "Mesh", "Wall", "Boundaries", "SDFGrid",
           "rotation_matrix", "cache_dir", "leaked", "WallWeights", "VirtualParticles", "MirrorParticles", "Collide",
           "METHODS"]
