"""Curl-noise smoke: puffs rise from a chimney, curl in a divergence-free noise field and fade away.

An :class:`~isoflow.behaviors.Emitter` puffs particles with a lifetime; a
:class:`~isoflow.behaviors.ForceField` carries them with a curl-noise velocity
field (``VectorGrid.curl_noise``, divergence-free, so the smoke swirls without
clumping) that scrolls upward with time, so the eddies evolve; buoyancy lifts
them. The shader colours them by the fraction of their life gone
(``gradient`` with ``attribute = "life"``: bright when young, the background's
colour when they die) and ``draw()`` grows them as they age.
"""
import numpy as np

from isoflow import Param, Sketch, behaviors as b
from isoflow.behaviors.field import VectorGrid
from isoflow.geometry import Cylinder


class Smoke(Sketch):
    """Curl-noise smoke: puffs rise from a chimney, curl in a divergence-free noise field and fade away."""

    rate = Param(4000.0, min=0.0, max=1e6, doc="particles puffed per second")
    lifetime = Param(6.0, min=0.1, max=60.0, doc="seconds a particle lives (with 30% jitter)")
    turbulence = Param(0.7, min=0.0, max=20.0, doc="speed of the curl-noise eddies (units/s)")
    eddy_size = Param(1.0, min=0.05, max=10.0, doc="wavelength of the largest eddies (units)")
    jet = Param(1.0, min=0.0, max=20.0, doc="speed of the puffs leaving the chimney (the drag slows them)")
    buoyancy = Param(0.3, min=-10.0, max=10.0, doc="upward acceleration; with the field's drag: the rise speed")
    drag = Param(1.0, min=0.0, max=100.0, doc="how fast the smoke takes the field's velocity (1/s)")
    scroll = Param(0.3, min=-10.0, max=10.0, doc="the noise rises this fast (units/s): evolving eddies")
    wind = Param(0.15, min=-10.0, max=10.0, doc="sideways drift (units/s along x)")
    size_young = Param(0.008, min=0.0, max=1.0, doc="radius of a new puff")
    size_old = Param(0.025, min=0.0, max=1.0, doc="radius of a puff at the end of its life")
    warmup = Param(2.0, min=0.0, max=60.0, doc="seconds simulated before the first frame (the video starts smoking)")

    defaults = {"render.shader": "gradient", "shader.attribute": "life", "shader.palette": "grey",
                "shader.reverse": True, "shader.low": 0.0, "shader.high": 1.0,
                "render.background": (0.0, 0.0, 0.0), "render.ambient": 0.6, "render.specular": 0.0,
                "camera.position": (0.0, 1.8, 6.4), "camera.target": (0.0, 1.65, 0.0), "camera.fov": 40.0,
                "render.blend": "additive", "shader.opacity": 0.025,
                "render.point_scale": 3.0, "render.bloom": 1.0}

    def setup(self):
        life = float(self.lifetime)
        self.smoke = self.swarm("smoke", int(self.rate * life * 1.4) + 16, space=None)
        noise = VectorGrid.curl_noise(lo=(-2.0, -0.5, -2.0), hi=(2.0, 3.5, 2.0), cell=0.1,
                                      scale=float(self.eddy_size), octaves=2, amplitude=1.0, seed=self.seed,
                                      outside="repeat")
        self.field = b.ForceField(noise, mode="velocity", strength=self.turbulence, drag=self.drag)
        self.smoke.behave(
            b.Emitter(rate=self.rate, position=(0.0, 0.0, 0.0), direction=(0.0, 1.0, 0.0), nozzle_radius=0.08,
                      speed=self.jet, speed_jitter=0.2, spread=6.0, lifetime=self.lifetime, lifetime_jitter=0.3,
                      seed=self.seed),
            self.field,
            b.Gravity(g=(0.0, 0.0, 0.0)),    # buoyancy and wind: set in draw()
            b.Jitter(strength=0.05, seed=self.seed),
        )
        self.chimney = Cylinder(0.1, 0.4, center=(0.0, -0.2, 0.0)).render_mesh()

    def forces(self):
        """The noise scrolls up with time; buoyancy and wind (with the field's drag, an
        acceleration g drifts the smoke at g / drag)."""
        self.field.offset = (0.0, float(self.scroll) * self.time, 0.0)
        self.smoke.behaviors["gravity"].g = (float(self.wind) * float(self.drag), float(self.buoyancy), 0.0)

    def draw(self, frame):
        if frame == 0:   # warm up: the video starts with the chimney smoking
            for _ in range(round(float(self.warmup) * self.fps)):
                self.forces()
                self.stage.step(self.dt)
        self.forces()
        s = self.smoke
        if s.n:   # grow with age: radius from size_young to size_old over the lifetime
            life = np.clip(s.get("age") / s.get("lifetime"), 0.0, 1.0)
            s.set("size", self.size_young + (self.size_old - self.size_young) * np.sqrt(life))
        self.particles(s)
        self.mesh(*self.chimney, color=(0.25, 0.22, 0.2))
