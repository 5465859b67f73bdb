"""Forces that act on agents one by one: gravity, springs, ...

Each is a behavior with its Params declared once. Gravity is the same for every
agent, so it costs no kernel launch: the integrator adds it in its kicks.
"""
import taichi as ti

from ..params import Param
from ..swarm import ACC, ND3, POS
from .base import Behavior

vec3 = ti.math.vec3


class Gravity(Behavior):
    """Uniform gravity g (the seed's gravity force, rho g in eq. 2; as acceleration g)."""

    default_name = "gravity"
    writes = ("acc",)
    g = Param((0.0, -9.81, 0.0), doc="gravitational acceleration (m/s^2), y is up")

    def uniform_acceleration(self):
        return self.g


@ti.kernel
def _spring(f3: ND3, n: ti.i32, center: vec3, k: ti.f32):
    for i in range(n):
        f3[ACC, i] += -k * (f3[POS, i] - center)


class Spring(Behavior):
    """Harmonic pull toward a point: a = -stiffness (x - center) (a test bench for integrators)."""

    default_name = "spring"
    reads = ("pos",)
    writes = ("acc",)
    center = Param((0.0, 0.0, 0.0), doc="rest position")
    stiffness = Param(1.0, min=0.0, max=1e9, doc="omega^2 of the oscillator (1/s^2)")

    def length_scale(self):
        return None

    def dt_limit(self, vmax, amax):
        import math
        return 0.2 / math.sqrt(self.stiffness) if self.stiffness > 0 else math.inf

    def apply(self, dt):
        s = self.swarm
        _spring(s.f3, s.n, vec3(*self.center), self.stiffness)
