"""A school of fish in a sloshing tank: carried by the SPH water, pushing it back as they swim.

The water is an SPH fluid in a box tank (wall weights); the tank is rocked by
tilting gravity back and forth (``slosh`` degrees, ``period`` seconds: near the
tank's first sloshing mode the waves build up). The fish are a
:class:`~isoflow.behaviors.Flock` that stays below the surface, and
:class:`~isoflow.behaviors.CarriedByFluid` drags them with the water's
velocity and pushes the water back with the equal and opposite force
(``reaction``): the swimming school stirs the water around it. The water is
drawn as a liquid surface (``render.style``), the fish as lit spheres (their own
``style="spheres"``) seen through it, refracted and tinted; ``--set
render.style=spheres`` brings back the water as small dots coloured by speed.
"""
import math

import numpy as np

from isoflow import Param, Sketch, behaviors as b
from isoflow.behaviors.solvers import solver, solver_param
from isoflow.behaviors.boundary import WallWeights
from isoflow.behaviors.fluid import block_mass
from isoflow.geometry import Box

TANK = (1.2, 0.5, 0.24)   # tank size; its floor is at y = 0, centred on x = z = 0


class FishInWater(Sketch):
    """A school of fish in a sloshing tank: carried by the SPH water, pushing it back as they swim."""

    solver = solver_param("dfsph")

    spacing = Param(0.03, min=0.01, max=0.1, doc="water particle spacing (about 3,200 particles at 0.03)")
    depth = Param(0.32, min=0.1, max=0.45, doc="water depth at rest")
    fish = Param(400, min=1, max=20_000, doc="number of fish")
    slosh = Param(4.0, min=0.0, max=30.0, doc="how far gravity tilts back and forth (degrees)")
    period = Param(1.5, min=0.2, max=20.0, doc="period of the rocking (s); about 1.5 s is the tank's resonance")
    drag = Param(3.0, min=0.0, max=100.0, doc="how fast the fish take the water's velocity (1/s)")
    reaction = Param(1.0, min=0.0, max=1.0, doc="share of the push the fish give back to the water")
    fish_mass = Param(0.08, min=1e-4, max=10.0, doc="mass of a fish (a water particle is about 0.027)")
    swim_speed = Param(0.35, min=0.0, max=5.0, doc="the school's cruising speed (units/s)")
    stiffness = Param(15000.0, min=100.0, max=1e7, doc="Tait B of eq. 10")
    viscosity = Param(3.0, min=0.0, max=1000.0, doc="viscosity mu of eq. 11")

    defaults = {"render.shader": "velocity", "shader.max_speed": 0.8, "shader.palette": "ocean",
                "shader.min_speed": 0.0, "render.background": (0.02, 0.03, 0.05), "render.ambient": 0.5,
                "camera.position": (0.25, 0.5, 1.45), "camera.target": (0.0, 0.2, 0.0), "camera.fov": 40.0,
                "render.style": "liquid", "render.liquid_depth": 16.0}   # the school shows through the water

    def setup(self):
        s = float(self.spacing)
        h = 2.0 * s
        lx, ly, lz = TANK
        self.tank = self.container(Box(TANK, center=(0.0, 0.5 * ly, 0.0)))
        block = (lx, float(self.depth), lz)
        self.water = self.swarm("water", int(np.prod(np.floor(np.divide(block, s) + 1e-6))), size=0.5 * s)
        self.water.add_block(origin=(-0.5 * lx, 0.0, -0.5 * lz), size=block, spacing=s, mass=block_mass(1000.0, s, h))
        self.gravity = b.Gravity()
        self.water.behave(solver(str(self.solver), smoothing=h, stiffness=self.stiffness, viscosity=self.viscosity),
                          self.gravity, WallWeights(self.tank, spacing=s))

        rng = np.random.default_rng(self.seed)
        n = int(self.fish)
        self.school = self.swarm("fish", n, color=(1.0, 0.55, 0.15), size=0.011)
        pos = rng.normal((0.0, 0.5 * float(self.depth), 0.0), (0.12, 0.04, 0.05), (n, 3))
        self.school.add_points(pos, (float(self.swim_speed), 0.0, 0.0), mass=self.fish_mass)
        lo = (-0.5 * lx + 0.05, 0.05, -0.5 * lz + 0.05)
        hi = (0.5 * lx - 0.05, float(self.depth) - 0.06, 0.5 * lz - 0.05)
        # flock radii no larger than the water's smoothing length: the shared grid's cells are as
        # large as the largest neighbour radius of any swarm in it (larger cells: slower water)
        self.school.behave(
            b.Flock(separation_radius=0.03, alignment_radius=0.05, cohesion_radius=0.06, separation=2.0,
                    cruise_speed=self.swim_speed, max_speed=2.0 * float(self.swim_speed),
                    min_speed=0.3 * float(self.swim_speed), world="box", bounds_lo=lo, bounds_hi=hi, margin=0.1,
                    wander=0.5, wander_distance=0.1, wander_radius=0.05, color_by="speed",
                    color_slow=(0.9, 0.35, 0.1), color_fast=(1.0, 0.9, 0.4)),
            b.CarriedByFluid(self.water, drag=self.drag, reaction=self.reaction, normalize=True),
        )

    def draw(self, frame):
        tilt = math.radians(float(self.slosh)) * math.sin(2.0 * math.pi * self.time / float(self.period))
        self.gravity.g = (9.81 * math.sin(tilt), -9.81 * math.cos(tilt), 0.0)
        self.particles(self.water, radius_scale=0.4)
        self.particles(self.school, shader="constant", style="spheres")
        self.draw_boundaries(alpha=0.12)
