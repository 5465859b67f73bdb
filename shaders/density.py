"""Compression: density relative to the rest density, (rho / rho0 - 1) mapped through a palette."""
import taichi as ti

from isoflow.params import Param
from isoflow.render.shading import PALETTE_NAMES, palette

params = {
    "rest_density": Param(0.0, min=0.0, max=1e9, doc="rest density rho0; 0 = the fluid's (Swarm.reference_density)"),
    "range": Param(0.05, min=1e-6, max=100.0,
                   doc="relative compression shown at the palette's ends: t = 0.5 + (rho/rho0 - 1) / (2 range)"),
    "palette": Param("coolwarm", choices=PALETTE_NAMES, doc="color palette (diverging ones suit this)"),
}


@ti.func
def shade(p, u):
    rho0 = u.rest_density if u.rest_density > 0.0 else p.rest_density
    rel = p.density / ti.max(rho0, 1e-12) - 1.0
    return palette(0.5 + 0.5 * rel / u.range, u.palette)
