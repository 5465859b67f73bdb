"""A tap pours water into the mesh bowl (assets/bowl.obj) standing in a box, with wall weights.

The collider is the repo's solid bowl mesh (``assets/bowl.obj``, see
``assets/make_assets.py``), scaled by 0.5 and set on the floor of a closed
box: a cavity of radius 0.45 m whose bottom is at y = 0.025 m and rim at
y = 0.475 m. The boundary is Harada's wall weight functions (ISO report section 6.1)
on the signed distance field of box and mesh together (the mesh's grid is
cached on disk, so only the first run pays for it). A tap above the bowl and a
little off its axis (:meth:`Emitter.tap`, a lattice stream at rest density)
pours ``count`` agents at 2 m/s (about 1700 a second); the jet lands beside
the cavity's lowest point, spreads up the curved wall and the water settles,
0.26 m deep, within a second after the tap runs dry (at 3 s).

Metres and water: rest density 1000, h = 2 spacings, agents of
``block_mass(1000, s, h)``, Tait stiffness 20000 and viscosity 5 -- the values
tests/test_boundary.py holds the bowl with. ``count`` is the resolution knob
for tests (the tap stops when the swarm is full); ``spacing`` sets the detail.
"""
from pathlib import Path

import numpy as np

from isoflow import Param, Sketch, behaviors as b
from isoflow.behaviors.solvers import solver, solver_param
from isoflow.behaviors.boundary import WallWeights
from isoflow.behaviors.fluid import block_mass
from isoflow.geometry import Box, Mesh

ROOT = Path(__file__).resolve().parents[1]
BOWL = ROOT / "assets" / "bowl.obj"
SCALE = 0.5                    # bowl.obj: outer radius 1, inner 0.9, foot at y = 0.05, cavity centre (0, 1, 0)
LIFT = -0.05 * SCALE           # stands the foot on the floor y = 0
CAVITY_CENTRE = np.array([0.0, 1.0 * SCALE + LIFT, 0.0])
CAVITY_RADIUS = 0.9 * SCALE


class Bowl(Sketch):
    """A tap pours water into the mesh bowl (assets/bowl.obj) standing in a box, with wall weights."""

    solver = solver_param("dfsph")

    count = Param(5000, min=1, max=1_000_000, rebuild=True, doc="agents the tap pours (then it stops)")
    spacing = Param(0.025, min=0.005, max=0.2, rebuild=True, doc="particle spacing s (m); h = 2 s")
    flow_speed = Param(2.0, min=0.1, max=10.0, doc="speed of the tap's jet (m/s)")
    gravity = Param(9.81, min=0.0, max=50.0, rebuild=True, doc="downward gravity (m/s^2)")
    stiffness = Param(20000.0, min=1.0, max=1e9, doc="Tait B of eq. 10 (Pa)")
    viscosity = Param(5.0, min=0.0, max=1e4, doc="viscosity mu of eq. 11 (Pa s)")

    defaults = {"render.seconds": 10.0, "render.shader": "gradient", "shader.attribute": "speed",
                "shader.palette": "ocean", "shader.low": -2.0, "shader.high": 4.0,
                "render.background": (0.82, 0.85, 0.9),
                "camera.position": (1.05, 1.1, 1.3), "camera.target": (0.0, 0.36, 0.0), "camera.fov": 40.0}
    defaults = {**defaults, "render.style": "liquid"}   # the sphere look: preset bowl_spheres

    def setup(self):
        s = float(self.spacing)
        h = 2.0 * s
        self.box = self.container(Box(size=(1.6, 1.6, 1.6), center=(0.0, 0.8, 0.0)))
        self.bowl = self.collider(Mesh(BOWL, translate=(0.0, LIFT, 0.0), scale=SCALE))
        self.fluid = self.swarm("fluid", capacity=int(self.count), color=(0.35, 0.65, 1.0), size=0.6 * s)
        self.tap = b.Emitter.tap(position=(0.1, 0.85, 0.05), direction=(-0.15, -1.0, 0.0), nozzle_radius=0.06,
                                 speed=self.flow_speed, spacing=s, mass=block_mass(1000.0, s, h), recycle=False)
        self.fluid.behave(
            self.tap,
            solver(str(self.solver), smoothing=h, rest_density=1000.0, stiffness=self.stiffness, viscosity=self.viscosity),
            b.Gravity(g=(0.0, -float(self.gravity), 0.0)),
            WallWeights(self.boundaries()),
        )

    def in_bowl(self) -> int:
        """Agents resting in the cavity (below the rim, inside the inner sphere)."""
        p = self.fluid.positions
        inside = np.linalg.norm(p - CAVITY_CENTRE, axis=1) < CAVITY_RADIUS + 0.5 * float(self.spacing)
        return int(np.count_nonzero(inside & (p[:, 1] < CAVITY_CENTRE[1])))

    def draw(self, frame):
        self.particles(self.fluid)
        v, f = self.bowl.render_mesh()
        self.mesh(v, f, color=(0.93, 0.88, 0.8), mode="solid")
        self.mesh(*floor(self.box), color=(0.62, 0.66, 0.72), mode="solid")
        self.lines(nozzle(self.tap), color=(0.3, 0.3, 0.35), width=4.0, strip=False)


def floor(box):
    """The box's floor as two triangles (its walls stay invisible: the camera looks in over them)."""
    (x0, y0, z0), (x1, _, z1) = box.bounds()
    v = np.array([[x0, y0, z0], [x1, y0, z0], [x1, y0, z1], [x0, y0, z1]])
    return v, np.array([[0, 2, 1], [0, 3, 2]])


def nozzle(tap) -> np.ndarray:
    """A short pipe behind the tap's disc, as segments."""
    p = np.asarray(tap.position, float)
    d = np.asarray(tap.direction, float)
    d /= np.linalg.norm(d)
    return np.array([p, p - 0.25 * d])
