"""Each agent's own color (its color parameter), lit as a sphere."""
import taichi as ti

from isoflow.params import Param

params = {
    "brightness": Param(1.0, min=0.0, max=4.0, doc="multiplies the agent's color"),
}


@ti.func
def shade(p, u):
    return p.color * u.brightness
