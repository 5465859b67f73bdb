"""Two cubic drops of 6x6x6 agents collide (the ISO report's demo, figures 3-5).

The appendix's drops (CubeLength 2, GridSpace 3, mass 0.1, positions and
velocities) with a smoothing length of two spacings: the ISO report's own choice,
1/GridSpace - 0.01, leaves every agent without neighbours until the drops
meet, and then the two lattices slide through each other. With neighbours the
rest density is the lattice's initial density (section 4.1.4) and the ISO report's
balance (section 5.2.1) holds: pressure strong against viscosity, the drops
splash (figure 5, presets/two_drops_splash.toml); pressure 1000 times lower
and viscosity higher, they stick together (figure 4, two_drops_stick.toml).
The ISO report's absolute numbers (k = 0.1013, mu = 1.5) belong to its sparser
discretisation; ``--set smoothing=0.97`` brings it back.
"""
from isoflow import Param, Sketch, behaviors as b
from isoflow.behaviors.solvers import solver, solver_param
from isoflow.behaviors.fluid import lattice_density
from isoflow.kernels import poly6_at_zero

# The appendix's values (section 7.1.1): CubeLength 2, GridSpace 3 agents per unit length,
# mass 0.1, the drops' initial positions and velocities.
CUBE, GRID_SPACE, MASS = 2.0, 3, 0.1


class TwoDrops(Sketch):
    """Two cubic drops of 6x6x6 agents collide (the ISO report's demo, figures 3-5)."""

    solver = solver_param("wcsph")

    stiffness = Param(2.0, min=1e-6, max=1000.0,
                      doc="pressure stiffness k of eq. 9 (the ISO report's 'initial pressure'; 1000x lower: figure 4)")
    viscosity = Param(0.3, min=0.0, max=100.0, doc="viscosity mu of eq. 11")
    gravity = Param(0.0, min=0.0, max=20.0, doc="downward gravity (the drops meet in free space by default)")
    smoothing = Param(2.0, min=0.5, max=4.0,
                      doc="smoothing length in spacings; the ISO report's 1/GridSpace - 0.01 is 0.97 (no neighbours)")

    defaults = {"render.seconds": 12.0, "render.shader": "velocity", "shader.max_speed": 0.5, "sim.speed": 1.5,
                "camera.position": (6.6, 2.6, 2.75), "camera.target": (1.2, 0.6, 2.75), "camera.fov": 45.0,
                "render.background": (0.04, 0.05, 0.08)}
    defaults = {**defaults, "render.style": "liquid"}   # the sphere look: --set render.style=spheres

    def setup(self):
        spacing = 1.0 / GRID_SPACE
        h = float(self.smoothing) * spacing
        # rest density = the initial density inside the lattice (section 4.1.4: "or by ensuring that
        # the reference density equals the initial density"); with h < spacing it is m W(0), the ISO report's
        rho0 = lattice_density(spacing, h, MASS) if h > spacing else MASS * poly6_at_zero(h)
        self.fluid = self.swarm("fluid", capacity=2 * 6 ** 3, color=(0.35, 0.65, 1.0), size=0.12)
        self.fluid.add_block(origin=(0.3, 0.0, 3.5), size=CUBE, spacing=spacing,
                             velocity=(-0.05, -0.05, -0.2), mass=MASS)
        self.fluid.add_block(origin=(0.1, -0.5, 0.0), size=CUBE, spacing=spacing,
                             velocity=(0.0, 0.08, 0.4), mass=MASS)
        # negative pressure is kept: the drops' surfaces pull together like liquid drops
        self.fluid.behave(
            solver(str(self.solver), smoothing=h, rest_density=rho0, eos="linear", stiffness=self.stiffness,
                    viscosity=self.viscosity, clamp_pressure=False),
            b.Gravity(g=(0.0, -float(self.gravity), 0.0)),
        )

    def draw(self, frame):
        self.particles(self.fluid)
