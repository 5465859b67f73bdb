"""Geometry: shapes and meshes with exact signed distances, their free-space field and its grid.

Used alike by sketches (``self.container(Jar(6, 3))``), the fluid's boundary methods
(:mod:`isoflow.behaviors.boundary`), :class:`~isoflow.behaviors.boundary.Collide` and the
flock's avoidance. Pure numpy on the host, except :mod:`.device`, which samples a grid in
Taichi kernels.

* :mod:`.shapes`: the primitives (:class:`Box`, :class:`Jar`, :class:`Cylinder`,
  :class:`Sphere`, :class:`Bowl`, :class:`Plane`), planar walls (:class:`Wall`),
  placement (:func:`rotation_matrix`) and surface samples;
* :mod:`.device`: the distance grid on the device (:class:`DistanceGrid`) and the
  ``@ti.func`` samplers the kernels call (``sdf_value``, ``sdf_normal``, ...).
"""
from .device import DistanceGrid
from .shapes import (Boundaries, Bowl, Box, Cylinder, Jar, Mesh, Plane, SDFGrid, Shape, Sphere, Wall, cache_dir,
                     leaked, rotation_matrix)

__all__ = ["Shape", "Box", "Jar", "Cylinder", "Sphere", "Bowl", "Plane", "Mesh", "Wall", "Boundaries", "SDFGrid",
           "DistanceGrid", "rotation_matrix", "cache_dir", "leaked"]
