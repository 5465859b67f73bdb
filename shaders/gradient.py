"""A named palette over a chosen attribute (speed, density, pressure, age, height, depth, ...) between low and high."""
import taichi as ti

from isoflow.params import Param
from isoflow.render.shading import PALETTE_NAMES, palette, rgba

ATTRIBUTES = ("speed", "density", "pressure", "age", "life", "height", "x", "z", "depth", "mass", "id")

params = {
    "attribute": Param("height", choices=ATTRIBUTES,
                       doc="what to color by; life = age / lifetime, id = creation order"),
    "low": Param(0.0, min=-1e12, max=1e12, doc="attribute value shown as the palette's start"),
    "high": Param(1.0, min=-1e12, max=1e12, doc="attribute value shown as the palette's end"),
    "palette": Param("viridis", choices=PALETTE_NAMES, doc="color palette"),
    "reverse": Param(False, doc="run the palette backwards"),
    "opacity": Param(1.0, min=0.0, max=1.0, doc="alpha of each agent in the alpha and additive blend modes"),
}


@ti.func
def shade(p, u):
    a = u.attribute
    v = 0.0
    if a == 0:
        v = p.speed
    elif a == 1:
        v = p.density
    elif a == 2:
        v = p.pressure
    elif a == 3:
        v = p.age
    elif a == 4:
        v = p.age / ti.max(p.lifetime, 1e-9) if p.lifetime < 1e30 else 0.0
    elif a == 5:
        v = p.pos.y
    elif a == 6:
        v = p.pos.x
    elif a == 7:
        v = p.pos.z
    elif a == 8:
        v = p.depth
    elif a == 9:
        v = p.mass
    else:
        v = ti.cast(p.id, ti.f32)
    t = (v - u.low) / (u.high - u.low) if u.high != u.low else 0.5
    if u.reverse:
        t = 1.0 - t
    return rgba(palette(t, u.palette), u.opacity)
