"""Speed |v| through a palette: slow agents at the palette's start, max_speed and faster at its end."""
import taichi as ti

from isoflow.params import Param
from isoflow.render.shading import PALETTE_NAMES, palette

params = {
    "max_speed": Param(2.0, min=1e-6, max=1e6, doc="speed (units/s) shown as the palette's end"),
    "min_speed": Param(0.0, min=0.0, max=1e6, doc="speed (units/s) shown as the palette's start"),
    "palette": Param("viridis", choices=PALETTE_NAMES, doc="color palette"),
    "gamma": Param(1.0, min=0.05, max=20.0, doc="t = ((|v| - min) / (max - min)) ** gamma; < 1 brightens slow agents"),
}


@ti.func
def shade(p, u):
    t = (p.speed - u.min_speed) / ti.max(u.max_speed - u.min_speed, 1e-9)
    t = ti.math.clamp(t, 0.0, 1.0) ** u.gamma
    return palette(t, u.palette)
