"""Pressure through a palette: 0 at the middle, +-scale at the ends (negative = tension)."""
import taichi as ti

from isoflow.params import Param
from isoflow.render.shading import PALETTE_NAMES, palette

params = {
    "scale": Param(1000.0, min=1e-9, max=1e12, doc="pressure (Pa) shown at the palette's ends"),
    "palette": Param("coolwarm", choices=PALETTE_NAMES, doc="color palette"),
    "symmetric": Param(True, doc="true: -scale..scale over the palette; false: 0..scale"),
}


@ti.func
def shade(p, u):
    t = p.pressure / u.scale
    if u.symmetric:
        t = 0.5 + 0.5 * t
    return palette(t, u.palette)
