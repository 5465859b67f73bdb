"""Geometry: shapes and meshes with exact signed distances, their free-space field and its grid.

Used alike by sketches (``self.container(Jar(6, 3))``), the fluid's boundary methods
(:mod:`isoflow.behaviors.boundary`), :class:`~isoflow.behaviors.boundary.Collide` and the
flock's avoidance. Pure numpy on the host, except :mod:`.device`, which samples a grid in
Taichi kernels. The conventions (sign, placement, scale) are in :mod:`.shapes`.

* :mod:`.shapes`: the primitives (:class:`Box`, :class:`Jar`, :class:`Cylinder`,
  :class:`Sphere`, :class:`Bowl`, :class:`Plane`), planar walls (:class:`Wall`),
  placement (:func:`rotation_matrix`) and surface samples;
* :mod:`.mesh`: triangle meshes (:class:`Mesh`): exact distance, ray parity, grid SDF;
* :mod:`.sdf_grid`: the field on a grid (:class:`SDFGrid`) and the disk cache of mesh
  grids (:func:`cache_dir`);
* :mod:`.boundaries`: containers and colliders composed into ``phi`` (:class:`Boundaries`,
  :func:`leaked`);
* :mod:`.device`: the distance grid on the device (:class:`DistanceGrid`) and the
  ``@ti.func`` samplers the kernels call (``sdf_value``, ``sdf_normal``, ...).
"""
from .boundaries import Boundaries, leaked
from .device import DistanceGrid
from .mesh import Mesh
from .sdf_grid import SDFGrid, cache_dir
from .shapes import Bowl, Box, Cylinder, Jar, Plane, Shape, Sphere, Wall, rotation_matrix

__all__ = ["Shape", "Box", "Jar", "Cylinder", "Sphere", "Bowl", "Plane", "Mesh", "Wall", "Boundaries", "SDFGrid",
           "DistanceGrid", "rotation_matrix", "cache_dir", "leaked"]
