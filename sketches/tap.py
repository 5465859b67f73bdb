"""A water tap fills the ISO report's jar (Jar(6, 3) scaled down): Emitter.tap, wall weights, SPH.

The ISO report's section 6.2 tap: lattice layers leave a nozzle above the jar, fall
under gravity and pile up as an SPH fluid (Tait equation) held by Harada's wall
weight functions. ``scale`` shrinks the ISO report's 6 x 3 jar; ``spacing`` sets the
particle size; ``flow`` and ``nozzle`` the count (5,000 after 10 s by default).
"""
from isoflow import Param, Sketch, behaviors as b
from isoflow.behaviors.solvers import solver, solver_param
from isoflow.behaviors.boundary import WallWeights
from isoflow.behaviors.fluid import block_mass
from isoflow.geometry import Jar


class Tap(Sketch):
    """A water tap fills the ISO report's jar (Jar(6, 3) scaled down): Emitter.tap, wall weights, SPH."""

    solver = solver_param("dfsph")

    scale = Param(0.08, min=0.02, max=1.0, doc="the ISO report's Jar(6, 3) scaled by this (0.08: 0.48 x 0.24)")
    spacing = Param(0.02, min=0.005, max=0.1, doc="particle spacing (smoothing length is twice it)")
    capacity = Param(12000, min=100, max=2_000_000, doc="most particles; the oldest are recycled beyond it")
    flow = Param(2.0, min=0.0, max=20.0, doc="speed of the water leaving the nozzle (units/s)")
    nozzle = Param(0.025, min=0.0, max=1.0, doc="nozzle radius")
    height = Param(0.1, min=0.0, max=2.0, doc="height of the nozzle above the jar's rim")
    stiffness = Param(30000.0, min=100.0, max=1e7, doc="Tait B of eq. 10 (higher: less compressible, slower)")
    viscosity = Param(4.0, min=0.0, max=1000.0, doc="viscosity mu of eq. 11")

    defaults = {"render.shader": "velocity", "shader.max_speed": 3.0, "shader.palette": "ocean",
                "shader.gamma": 0.4, "render.background": (0.03, 0.035, 0.05), "render.ambient": 0.45,
                "camera.position": (0.88, 0.52, 0.98), "camera.target": (0.24, 0.11, 0.24),
                "camera.fov": 40.0}
    defaults = {**defaults, "render.style": "liquid"}   # the sphere look: preset tap_spheres

    def setup(self):
        s = float(self.spacing)
        h = 2.0 * s
        self.jar = self.container(Jar(6, 3, scale=float(self.scale)))
        lx, lz = self.jar.length
        top = self.jar.height + float(self.height)
        self.water = self.swarm("water", int(self.capacity), rest_density=1000.0, size=0.55 * s)
        self.water.behave(
            b.Emitter.tap(position=(0.5 * lx, top, 0.5 * lz), direction=(0.0, -1.0, 0.0), nozzle_radius=self.nozzle,
                          speed=self.flow, spacing=s, mass=block_mass(1000.0, s, h)),
            solver(str(self.solver), smoothing=h, rest_density=1000.0, stiffness=self.stiffness, viscosity=self.viscosity),
            b.Gravity(),
            WallWeights(self.jar, spacing=s),
        )

    def draw(self, frame):
        self.particles(self.water)
        self.draw_boundaries(alpha=0.18)
