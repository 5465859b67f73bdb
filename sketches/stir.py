"""Marbling: a little flock of stirrers whirls through a flow field and drags bands of ink into swirls.

The stirrers are a :class:`~isoflow.behaviors.Flock` chasing a "spoon" that
loops a figure of eight; :class:`~isoflow.behaviors.StirField` splats their
velocities into a 2D :class:`~isoflow.behaviors.VectorGrid` (with decay and
diffusion), and the ink -- 25,000 particles laid out in coloured bands, with
no neighbour search at all -- is carried by the same grid through a
:class:`~isoflow.behaviors.ForceField` in velocity mode. Seen from above with
an orthographic camera.
"""
import math

import numpy as np

from isoflow import Param, Sketch, behaviors as b
from isoflow.behaviors.field import VectorGrid
from isoflow.render.shading import PALETTE_NAMES, palette_np

LO, HI = (-2.0, -1.15), (2.0, 1.15)    # the tray (x-y plane)


class Stir(Sketch):
    """Marbling: a little flock of stirrers whirls through a flow field and drags bands of ink into swirls."""

    ink = Param(25000, min=1, max=1_000_000, doc="number of ink particles")
    stirrers = Param(40, min=1, max=5000, doc="number of stirring agents")
    bands = Param(7, min=1, max=100, doc="coloured bands of ink across the tray")
    palette = Param("sunset", choices=PALETTE_NAMES, doc="palette of the bands")
    stir = Param(6.0, min=0.0, max=1000.0, doc="how fast the field takes the stirrers' velocity (1/s)")
    decay = Param(0.4, min=0.0, max=100.0, doc="how fast the stirred flow fades (1/s)")
    diffusion = Param(0.03, min=0.0, max=10.0, doc="how far the stirred flow spreads (units^2/s)")
    carry = Param(3.0, min=0.0, max=100.0, doc="how fast the ink takes the field's velocity (1/s)")
    spoon_speed = Param(1.0, min=0.0, max=10.0, doc="loops of the spoon's figure of eight per 10 s")
    stirrer_speed = Param(1.2, min=0.01, max=20.0, doc="top speed of the stirrers (units/s)")
    stirrer_color = Param((0.1, 0.1, 0.12), min=0.0, max=1.0, doc="colour of the stirrers")

    defaults = {"render.shader": "constant", "render.background": (0.96, 0.94, 0.9), "render.ambient": 1.0,
                "render.specular": 0.0, "camera.projection": "orthographic", "camera.ortho_size": 2.4,
                "camera.position": (0.0, 0.0, 5.0), "camera.target": (0.0, 0.0, 0.0)}

    def setup(self):
        rng = np.random.default_rng(self.seed)
        self.grid = VectorGrid(np.zeros((81, 47, 3)), origin=(*LO, 0.0), cell=0.05)   # 4 x 2.3 units, 2D
        n = int(self.ink)
        self.dye = self.swarm("ink", n, space=None, size=0.012)
        xy = rng.uniform(LO, HI, (n, 2))
        band = np.floor((xy[:, 0] - LO[0]) / (HI[0] - LO[0]) * int(self.bands))
        colors = palette_np(self.palette, (band + 0.5) / int(self.bands))
        self.dye.add_points(np.column_stack([xy, rng.uniform(-0.01, 0.01, n)]), color=colors)
        self.dye.behave(b.ForceField(self.grid, mode="velocity", drag=self.carry))

        k = int(self.stirrers)
        self.spoons = self.swarm("stirrers", k, size=0.02)
        p = rng.normal(0.0, 0.1, (k, 3)) * (1.0, 1.0, 0.0)
        self.spoons.add_points(p + self.spoon_at(0.0), (float(self.stirrer_speed), 0.0, 0.0))
        self.flock = b.Flock(seek=1.0, seek_target=self.spoon_at(0.0), max_speed=self.stirrer_speed,
                             cruise_speed=0.8 * float(self.stirrer_speed), min_speed=0.3 * float(self.stirrer_speed),
                             separation_radius=0.06, alignment_radius=0.12, cohesion_radius=0.2, agility=3.0)
        self.spoons.behave(self.flock, b.StirField(self.grid, stir=self.stir, decay=self.decay,
                                                   diffusion=self.diffusion))

    def spoon_at(self, t):
        """The spoon's figure of eight across the tray."""
        w = 2.0 * math.pi * float(self.spoon_speed) / 10.0
        return (1.3 * math.sin(w * t), 0.6 * math.sin(2.0 * w * t), 0.0)

    def draw(self, frame):
        self.flock.seek_target = self.spoon_at(self.time)
        self.particles(self.dye)
        self.particles(self.spoons, color=self.stirrer_color)
