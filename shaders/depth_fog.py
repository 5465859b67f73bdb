"""The agent's color fading into a fog color with distance from the camera (exponential fog)."""
import taichi as ti

from isoflow.params import Param

params = {
    "fog_color": Param((0.04, 0.045, 0.06), min=0.0, max=1.0, doc="color far agents fade into (match render.background)"),
    "start": Param(1.0, min=0.0, max=1e6, doc="view depth (units) where the fog begins"),
    "density": Param(0.5, min=0.0, max=1e3, doc="fog per unit beyond start: visibility = exp(-density (depth - start))"),
}


@ti.func
def shade(p, u):
    vis = ti.exp(-u.density * ti.max(p.depth - u.start, 0.0))
    return p.color * vis + u.fog_color * (1.0 - vis)
