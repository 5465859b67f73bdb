"""isoflow: swarms and SPH fluids as Taichi kernel passes, for sketches, presets and video.

The Interactive Swarm Orchestra's concepts (ISO report section 1.1.1), data-parallel:
a :class:`Swarm` is a set of Taichi arrays, an agent an index into them, a
parameter a named row, a behavior a kernel pass over the whole swarm, a space a
grid that bins swarms for neighbour search.
"""
import os as _os

# quiet Taichi's banner at import (ENABLE_TAICHI_HEADER_PRINT=1 shows it again)
_os.environ.setdefault("ENABLE_TAICHI_HEADER_PRINT", "0")

from .backend import init  # noqa: E402
from .errors import (GeometryError, IsoflowError, ParamError, PresetError, RenderError, SimulationBlowUp,
                     SketchError)
from .params import Param, link
from .space import GridSpace
from .stage import Stage
from .sketch import Sketch
from .swarm import Swarm
from . import behaviors

__version__ = "0.1.0"

__all__ = ["init", "Param", "link", "Sketch", "Stage", "Swarm", "GridSpace", "behaviors", "IsoflowError", "ParamError",
           "PresetError", "SketchError", "GeometryError", "RenderError", "SimulationBlowUp"]
