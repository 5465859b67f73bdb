"""The ISO report's jar: its two drops fall into JarLength 6 x JarHeight 3 under gravity (appendix 7.1).

The scene of the ISO report's main program (appendix 7.1.1, with ``Jar = 1``): the
open jar of floor 6 x 6 and height 3, and the two cubic drops of CubeLength 2
at the appendix's positions and velocities, now under gravity. The boundary is
the issue-4 method an artist picks by name (``boundary = "wall_weights"``,
``"virtual_particles"`` or ``"mirror_particles"``, ISO report sections 2.1.3, 5.1.1
and 6.1; presets ``jar_<method>.toml``).

Axes. The ISO report's z is the jar's height (its drops "approach each other in
z-direction", figure 3) and isoflow's y is up, so the ISO report's (x, y, z) is
isoflow's (x, z, y), positions and velocities alike: drop 1 starts at
(0.3, 3.5, 0.0), above the rim, falling at 0.2; drop 2 stands on the floor at
(0.1, 0.0, -0.5) rising at 0.4. With the jar's corner at the appendix's
GroundLeftCorner (0, 0, 0) drop 2 would start a quarter outside the wall
z = 0 (its z runs from -0.5 to 1.5), so the *jar is moved* instead: corner
(-2, 0, -2), which puts both drops near the middle of the floor
(x -2..4, z -2..4). The drops' corners keep the ISO report's numbers.

Units and resolution. Metres, seconds and water (rest density 1000): the
agents carry ``block_mass(1000, s, h)`` with h = 2 s, so a drop's lattice has
exactly the rest density (the ISO report's mass 0.1 belongs to its own units; only
m / rho0 enters the motion). ``grid_space`` is the appendix's GridSpace,
agents per unit length: 2 (2 GridSpace)^3 agents. At the ISO report's 3 the 16 m^3
of water, spread over the 36 m^2 floor (0.44 m deep), would be one layer of
agents; the default 8 (8192 agents) rests in three. Drop 2 starts half a
spacing above the floor (its lowest agents one spacing up): a lattice on the
floor would begin inside the virtual particles' repulsion range.

Tuning. The drops hit the floor at about 8 m/s, so the Tait stiffness is 10
times the value tests/test_boundary.py holds a 1 m drop with (sound speed
37 m/s; the densest agent 20 % above rho0 at the impact, 1 % at rest). The
viscosity is high (mu = 120, nu = 0.12 m^2/s): a three-layer sheet is a hard
case for SPH; at mu = 50 virtual particles leave it jittering (kinetic energy
per unit mass twice 1e-3 g H after 10 s) and wall weights hover at that bound,
while at 120 all three methods settle in about 4 s, no agent through a wall. A
splash over the rim (virtual particles line the walls only up to JarHeight;
wall weights and mirrors treat the walls as endless, like ``Jar``'s distance
field) falls outside and dies 1 m below the floor.
"""
import numpy as np

from isoflow import Param, Sketch, behaviors as b
from isoflow.behaviors.solvers import solver, solver_param
from isoflow.behaviors.boundary import METHODS
from isoflow.behaviors.fluid import block_mass
from isoflow.geometry import Boundaries, Jar

# appendix 7.1.1
JAR_LENGTH, JAR_HEIGHT = 6.0, 3.0
CUBE_LENGTH = 2.0
#: the drops' corners and velocities in the ISO report's axes (x, y, z), z up
SEED_DROPS = (((0.3, 0.0, 3.5), (-0.05, -0.05, -0.2)),
              ((0.1, -0.5, 0.0), (0.0, 0.08, 0.4)))
#: the jar's ground corner, moved from the ISO report's (0, 0, 0) so that both drops start inside
CORNER = (-2.0, 0.0, -2.0)


def seed_axes(v):
    """The ISO report's (x, y, z), z up, as isoflow's (x, z, y), y up."""
    x, y, z = v
    return (float(x), float(z), float(y))


class JarScene(Sketch):
    """The ISO report's jar: its two drops fall into JarLength 6 x JarHeight 3 under gravity (appendix 7.1)."""

    solver = solver_param("wcsph")

    boundary = Param("wall_weights", choices=tuple(METHODS), rebuild=True,
                     doc="boundary method: wall_weights (ISO report 6.1), virtual_particles or mirror_particles (2.1.3)")
    grid_space = Param(8, min=1, max=24, rebuild=True,
                       doc="agents per unit length (the appendix's GridSpace, 3 there): 2 (2 grid_space)^3 agents")
    gravity = Param(9.81, min=0.0, max=50.0, rebuild=True, doc="downward gravity (m/s^2)")
    stiffness = Param(200000.0, min=1.0, max=1e9, doc="Tait B of eq. 10 (Pa): sound speed sqrt(7 B / 1000)")
    viscosity = Param(120.0, min=0.0, max=1e4, doc="viscosity mu of eq. 11 (Pa s; rho0 = 1000: nu = mu / 1000 m^2/s)")

    defaults = {"render.seconds": 10.0, "render.shader": "gradient", "shader.attribute": "speed",
                "shader.palette": "ocean", "shader.low": -4.0, "shader.high": 8.0,
                "render.background": (0.82, 0.85, 0.9),
                "camera.position": (7.6, 6.4, 9.2), "camera.target": (1.0, 1.7, 1.0), "camera.fov": 45.0}
    defaults = {**defaults, "render.style": "liquid"}   # the sphere look: preset jar_spheres

    def setup(self):
        s = 1.0 / int(self.grid_space)
        h = 2.0 * s
        self.spacing = s
        self.jar = self.container(Jar(JAR_LENGTH, JAR_HEIGHT, corner=CORNER))
        per_drop = int(round(CUBE_LENGTH / s)) ** 3
        self.fluid = self.swarm("fluid", capacity=2 * per_drop, color=(0.35, 0.65, 1.0), size=0.6 * s)
        m = block_mass(1000.0, s, h)
        for corner, vel in SEED_DROPS:
            x, y, z = seed_axes(corner)
            # half a spacing of clearance: a lattice on the floor would start inside the virtual
            # particles' repulsion range (r0 = one spacing from boundary particles s/4 deep)
            self.fluid.add_block(origin=(x, max(y, 0.5 * s), z), size=CUBE_LENGTH, spacing=s,
                                 velocity=seed_axes(vel), mass=m)
        self.fluid.behave(
            solver(str(self.solver), smoothing=h, rest_density=1000.0, stiffness=self.stiffness, viscosity=self.viscosity),
            b.Gravity(g=(0.0, -float(self.gravity), 0.0)),
            METHODS[str(self.boundary)](self.jar),
            # agents that splashed over the rim and fell past the outside of the jar (virtual
            # particles only line the walls up to JarHeight) die 1 m below the floor
            b.KillVolume(shape="halfspace", point=(0.0, -1.0, 0.0), normal=(0.0, 1.0, 0.0)),
        )

    def leaked(self, depth: float = 0.5) -> int:
        """Agents deeper than ``depth`` spacings inside the jar's walls (tests/test_boundary.py's criterion)."""
        return Boundaries([self.jar]).leaked(self.fluid.positions, depth * self.spacing)

    def draw(self, frame):
        self.particles(self.fluid)
        self.draw_boundaries(color=(0.6, 0.65, 0.75), alpha=0.15)
        self.lines(jar_edges(self.jar), color=(0.25, 0.3, 0.4), width=1.5, strip=False)


def jar_edges(jar) -> np.ndarray:
    """The jar's 12 edges as segment pairs (the rim drawn like the floor)."""
    (x0, y0, z0), (x1, y1, z1) = jar.bounds()
    c = np.array([[x, y, z] for y in (y0, y1) for x, z in ((x0, z0), (x1, z0), (x1, z1), (x0, z1))])
    pairs = [(0, 1), (1, 2), (2, 3), (3, 0), (4, 5), (5, 6), (6, 7), (7, 4), (0, 4), (1, 5), (2, 6), (3, 7)]
    return np.concatenate([c[[a, b_]] for a, b_ in pairs])
