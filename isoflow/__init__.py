"""isoflow: swarms and SPH fluids as Taichi kernel passes, for sketches, presets and video.

The Interactive Swarm Orchestra's concepts (seed section 1.1.1), data-parallel:
a :class:`Swarm` is a set of Taichi arrays, an agent an index into them, a
parameter a named row, a behavior a kernel pass over the whole swarm, a space a
grid that bins swarms for neighbour search.
"""
from .backend import init
from .errors import (GeometryError, IsoflowError, ParamError, PresetError, RenderError, SimulationBlowUp,
                     SketchError)
from .params import Param
from .space import GridSpace
from .stage import Stage
from .sketch import Sketch
from .swarm import Swarm
from . import behaviors

__version__ = "0.1.0"

__all__ = ["init", "Param", "Sketch", "Stage", "Swarm", "GridSpace", "behaviors", "IsoflowError", "ParamError",
           "PresetError", "SketchError", "GeometryError", "RenderError", "SimulationBlowUp"]
