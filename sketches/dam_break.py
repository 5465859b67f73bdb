"""Dam break: a water column of width a and height 2a collapses along a tank 5a long.

The classic test of free-surface SPH (Martin & Moyce 1952; Monaghan 1994): a
column of water, width a and height 2a, stands against the left end of an
open tank, fills the tank's depth, and is let go at t = 0. The front runs
along the floor, hits the far wall 4 a on, climbs it, falls back as a
plunging wave and sloshes until the water rests 0.4 a deep. The boundary is
the issue-4 method picked by name (``boundary``: wall_weights,
virtual_particles or mirror_particles; ISO report sections 2.1.3, 5.1.1, 6.1).

Metres and water (rest density 1000, h = 2 spacings, agents of
``block_mass(1000, s, h)``). ``resolution`` is the number of agents across a;
the column has res x 2 res x (res depth / a - 1) agents
(4 x 8 x 1 = 32 at resolution 4, 3 584 at the default 16). The Tait
stiffness gives a sound speed of 26 m/s, six times Ritter's bound on the
front's speed, 2 sqrt(2 g a) (4.4 m/s at a = 0.25 m). Viscosity 5 with the
walls' friction at 0.1 (``wall_friction``): in a tank 0.5 a deep (across
the view) every agent is within two smoothing lengths of a side wall, and the default
wall drag of wall weights and virtual particles (friction 1) turns the water
into syrup (the front needs 1 s to reach 3 a). Mirror particles are no-slip
(a mirror carries the opposite velocity): their preset lowers the viscosity
to 2. At viscosity 1 the explicit step's acoustic noise is no longer damped:
the water keeps a random 0.8 m/s and never comes to rest.

The lattice starts one spacing (not the usual half) from the walls: the
wall-weight field is trilinear on a grid and half the true distance in a
concave edge, so agents half a spacing from two walls are pushed out of the
corner at the first step; a spacing of clearance also keeps them out of the
virtual particles' repulsion range.
"""
import numpy as np

from isoflow import Param, Sketch, behaviors as b
from isoflow.behaviors.boundary import METHODS, VirtualParticles
from isoflow.behaviors.fluid import block_mass
from isoflow.behaviors.solvers import solver, solver_param
from isoflow.geometry import Boundaries, Jar


class DamBreak(Sketch):
    """Dam break: a water column of width a and height 2a collapses along a tank 5a long."""

    solver = solver_param("dfsph")
    boundary = Param("wall_weights", choices=tuple(METHODS), rebuild=True,
                     doc="boundary method: wall_weights (ISO report 6.1), virtual_particles or mirror_particles (2.1.3)")
    resolution = Param(16, min=4, max=128, rebuild=True, doc="agents across the column's width a")
    a = Param(0.25, min=0.01, max=100.0, rebuild=True, doc="column width a (m); its height is 2a")
    tank_length = Param(5.0, min=5.0, max=20.0, rebuild=True, doc="tank length in units of a (at least 5)")
    depth = Param(0.5, min=0.1, max=4.0, rebuild=True,
                  doc="tank (and column) depth across the view, in units of a (at least 2 spacings)")
    tank_height = Param(3.0, min=2.0, max=10.0, rebuild=True,
                        doc="wall height in units of a (drawn; virtual particles line the walls up to it)")
    gravity = Param(9.81, min=0.0, max=50.0, rebuild=True, doc="downward gravity (m/s^2)")
    stiffness = Param(100000.0, min=1.0, max=1e9, doc="Tait B of eq. 10 (Pa): sound speed sqrt(7 B / 1000)")
    viscosity = Param(5.0, min=0.0, max=1e4, doc="viscosity mu of eq. 11 (Pa s; rho0 = 1000)")
    wall_friction = Param(0.1, min=0.0, max=100.0,
                          doc="wall drag of wall_weights and virtual_particles (their friction; mirrors are no-slip)")
    boundary_spacing = Param(0.5, min=0.25, max=1.0, rebuild=True,
                             doc="virtual_particles only: boundary particle spacing in fluid spacings (1: 8x fewer)")

    defaults = {"render.seconds": 10.0, "render.shader": "gradient", "shader.attribute": "speed",
                "shader.palette": "ocean", "shader.low": -1.5, "shader.high": 3.0,
                "render.background": (0.82, 0.85, 0.9),
                "camera.position": (1.15, 0.8, 1.62), "camera.target": (0.62, 0.33, 0.06), "camera.fov": 40.0}
    defaults = {**defaults, "render.style": "liquid"}   # the sphere look: preset dam_break_spheres

    def setup(self):
        a = float(self.a)
        s = a / int(self.resolution)
        h = 2.0 * s
        self.spacing = s
        depth = max(float(self.depth) * a, 2.0 * s)   # at least one row of agents, a spacing from each wall
        self.tank = self.container(Jar((float(self.tank_length) * a, depth), float(self.tank_height) * a))
        # one spacing from the walls (see the docstring): x from s to a, y from s to 2a, z from s to depth - s
        nz = max(1, int(round(depth / s)) - 1)
        z0 = 0.5 * (depth - nz * s)
        size = (a, 2.0 * a, nz * s)
        self.fluid = self.swarm("fluid", capacity=lattice_count(size, s), color=(0.35, 0.65, 1.0), size=0.6 * s)
        self.fluid.add_block(origin=(0.5 * s, 0.5 * s, z0), size=size, spacing=s, mass=block_mass(1000.0, s, h))
        self.fluid.behave(
            solver(str(self.solver), smoothing=h, rest_density=1000.0, stiffness=self.stiffness,
                   viscosity=self.viscosity),
            b.Gravity(g=(0.0, -float(self.gravity), 0.0)),
            self.walls(),
            # a splash over the rim (virtual particles end at tank_height) falls outside: it dies 1 a below the floor
            b.KillVolume(shape="halfspace", point=(0.0, -a, 0.0), normal=(0.0, 1.0, 0.0)),
        )

    def walls(self):
        """The boundary behavior picked by ``boundary``, with the sketch's wall friction where it has one."""
        method = METHODS[str(self.boundary)]
        kw = {"friction": self.wall_friction} if "friction" in method.params() else {}
        if method is VirtualParticles:
            kw["spacing"] = float(self.boundary_spacing) * self.spacing
        return method(self.tank, **kw)

    def leaked(self, depth: float = 0.5) -> int:
        """Agents deeper than ``depth`` spacings inside the tank's walls."""
        return Boundaries([self.tank]).leaked(self.fluid.positions, depth * self.spacing)

    def front(self) -> float:
        """The surge front: the largest x of the agents on the floor (within 2 spacings), in units of a."""
        p = self.fluid.positions
        low = p[p[:, 1] < 2.0 * self.spacing]
        return float(low[:, 0].max()) / float(self.a) if len(low) else 0.0

    def draw(self, frame):
        self.particles(self.fluid)
        self.draw_boundaries(color=(0.6, 0.65, 0.75), alpha=0.15)
        self.lines(box_edges(self.tank), color=(0.25, 0.3, 0.4), width=1.5, strip=False)


def lattice_count(size, s) -> int:
    """Agents add_block puts in a box of ``size`` at spacing ``s``."""
    return int(np.prod([max(int(np.floor(L / s + 1e-6)), 1) for L in size]))


def box_edges(shape) -> np.ndarray:
    """The 12 edges of a shape's bounding box as segment pairs."""
    (x0, y0, z0), (x1, y1, z1) = shape.bounds()
    c = np.array([[x, y, z] for y in (y0, y1) for x, z in ((x0, z0), (x1, z0), (x1, z1), (x0, z1))])
    pairs = [(0, 1), (1, 2), (2, 3), (3, 0), (4, 5), (5, 6), (6, 7), (7, 4), (0, 4), (1, 5), (2, 6), (3, 7)]
    return np.concatenate([c[[i, j]] for i, j in pairs])
