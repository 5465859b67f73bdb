"""Forces that act on agents one by one: gravity, springs, drag, attractors, jitter, limits.

Each is a behavior with its Params declared once. Forces are accelerations (force
per unit mass) added to the ``acc`` row, so they compose with each other, with
flocking and with the fluid. Gravity is the same for every agent, so it costs no
kernel launch: the integrator adds it in its kicks. :class:`SpeedLimit` and
:class:`Damping` are not forces: they act on velocities after the integrator's
kick (``after_step``). Every pass is one light kernel launch with scalar
arguments (no structs, no recompiles when a value changes).
"""
import math

import taichi as ti

from .. import backend, rng
from ..errors import ParamError
from ..params import Param
from ..swarm import ACC, ID, ND3, NDI, POS, VEL
from .base import Behavior
from ..launch import cached

vec3 = ti.math.vec3


class Gravity(Behavior):
    """Uniform gravity g (the ISO report's gravity force, rho g in eq. 2; as acceleration g)."""

    default_name = "gravity"
    writes = ("acc",)
    g = Param((0.0, -9.81, 0.0), doc="gravitational acceleration (m/s^2), y is up")

    def uniform_acceleration(self):
        return self.g


@cached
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


# -- drag, attractors, jitter, speed limit, damping ------------------------------------


@cached
@ti.kernel
def _drag(f3: ND3, n: ti.i32, lin: ti.f32, quad: ti.f32, wx: ti.f32, wy: ti.f32, wz: ti.f32,
          serial: ti.template()):
    w = vec3(wx, wy, wz)
    ti.loop_config(serialize=serial)
    for i in range(n):
        rel = f3[VEL, i] - w
        f3[ACC, i] -= (lin + quad * rel.norm()) * rel


class Drag(Behavior):
    """Drag through a medium moving at ``wind``: a = -(linear + quadratic |v - wind|) (v - wind)."""

    default_name = "drag"
    reads = ("vel",)
    writes = ("acc",)
    linear = Param(0.5, min=0.0, max=1e6, doc="linear (Stokes) drag rate (1/s)")
    quadratic = Param(0.0, min=0.0, max=1e6, doc="quadratic (Newton) drag coefficient (1/unit)")
    wind = Param((0.0, 0.0, 0.0), doc="velocity of the medium (units/s): agents drift with it")

    def dt_limit(self, vmax, amax):
        rate = self.linear + self.quadratic * (vmax + math.sqrt(sum(c * c for c in self.wind)))
        return 1.0 / rate if rate > 0 else math.inf

    def apply(self, dt):
        s = self.swarm
        if s.n and (self.linear or self.quadratic):
            _drag(s.f3, s.n, self.linear, self.quadratic, *self.wind, backend.serial(s.n))


FALLOFFS = ("constant", "linear", "smooth", "inverse_square")


@cached
@ti.kernel
def _attract(f3: ND3, n: ti.i32, px: ti.f32, py: ti.f32, pz: ti.f32, strength: ti.f32, radius: ti.f32,
             falloff: ti.i32, soft: ti.f32, serial: ti.template()):
    p = vec3(px, py, pz)
    ti.loop_config(serialize=serial)
    for i in range(n):
        e = p - f3[POS, i]
        r = e.norm()
        if r > 1e-9 and (radius <= 0.0 or r < radius):
            q = r / radius if radius > 0.0 else 0.0
            f = 1.0
            if falloff == 1:
                f = 1.0 - q
            elif falloff == 2:
                f = (1.0 - q * q) * (1.0 - q * q)
            elif falloff == 3:
                f = soft * soft / (r * r + soft * soft)
            f3[ACC, i] += (strength * f / r) * e


class Attractor(Behavior):
    """Pull toward ``point`` (``self.mouse.drive(attractor, "point")`` in a sketch's setup() moves it
    with the mouse in ``isoflow run``): a = strength * falloff(r / reach) * unit(point - x).

    ``reach`` 0 means everywhere (falloffs constant or inverse_square). Falloffs:
    constant; linear ``1 - q``; smooth ``(1 - q^2)^2``; inverse_square
    ``softening^2 / (r^2 + softening^2)`` (gravity-like beyond the softening core).
    A negative strength repels (see :class:`Repulsor`).
    """

    default_name = "attractor"
    reads = ("pos",)
    writes = ("acc",)
    sign = 1.0
    point = Param((0.0, 0.0, 0.0), doc="the attracting point (live: mouse.drive(attractor, 'point'))")
    strength = Param(2.0, min=-1e6, max=1e6, doc="acceleration at the point (units/s^2); negative repels")
    reach = Param(1.0, min=0.0, max=1e6, doc="no effect beyond this distance (0: reaches everywhere)")
    falloff = Param("smooth", choices=FALLOFFS, doc="how the pull fades with distance: constant, linear, smooth, inverse_square")
    softening = Param(0.1, min=1e-6, max=1e6, doc="core radius of the inverse_square falloff")

    def apply(self, dt):
        s = self.swarm
        if not s.n or self.strength == 0.0:
            return
        if self.reach == 0.0 and self.falloff in ("linear", "smooth"):
            raise ParamError(f"{self.param_prefix}: falloff {self.falloff!r} needs a reach > 0")
        _attract(s.f3, s.n, *self.point, self.sign * self.strength, self.reach, FALLOFFS.index(self.falloff),
                 self.softening, backend.serial(s.n))


class Repulsor(Attractor):
    """Push away from ``point``: an :class:`Attractor` whose positive strength repels."""

    default_name = "repulsor"
    sign = -1.0
    strength = Param(4.0, min=-1e6, max=1e6, doc="acceleration at the point, away from it (units/s^2)")
    reach = Param(0.5, min=0.0, max=1e6, doc="no effect beyond this distance (0: reaches everywhere)")


@cached
@ti.kernel
def _jitter(f3: ND3, i1: NDI, n: ti.i32, amp: ti.f32, ax: ti.f32, ay: ti.f32, az: ti.f32, step: ti.i32,
            seed: ti.i32, serial: ti.template()):
    mask = vec3(ax, ay, az)
    ti.loop_config(serialize=serial)
    for i in range(n):
        f3[ACC, i] += amp * mask * rng.normal3(i1[ID, i], step, seed, 0)


class Jitter(Behavior):
    """Random kicks (the ISO report's randomize behavior): a Brownian random walk of the velocity.

    Each step adds ``strength / sqrt(dt) * N(0, 1)`` per axis to the acceleration,
    so that the velocity's random walk (standard deviation ``strength * sqrt(t)``) does
    not depend on the step size. The numbers are a hash of (agent id, step, seed)
    (:mod:`isoflow.rng`): the same seed gives the same run, whatever the thread count
    or the agents' order in memory.
    """

    default_name = "jitter"
    reads = ("id",)
    writes = ("acc",)
    strength = Param(0.2, min=0.0, max=1e6, doc="velocity random walk (units/s per sqrt(s))")
    axes = Param((1.0, 1.0, 1.0), min=0.0, max=1.0, doc="per-axis mask (e.g. (1, 1, 0): in the x-y plane)")
    seed = Param(0, min=0, max=2 ** 31 - 1, doc="random seed (same seed, same run)")

    def __init__(self, name=None, enabled=True, **params):
        super().__init__(name, enabled, **params)
        self._steps = 0

    def apply(self, dt):
        s = self.swarm
        if not s.n or self.strength == 0.0 or dt <= 0:
            return
        step = s.stage.substeps if s.stage is not None else self._steps
        self._steps += 1
        _jitter(s.f3, s.i1, s.n, self.strength / math.sqrt(dt), *self.axes, step, rng.seed_of(self.seed),
                backend.serial(s.n))


@cached
@ti.kernel
def _limit_speed(f3: ND3, n: ti.i32, vmax: ti.f32, vmin: ti.f32, serial: ti.template()):
    ti.loop_config(serialize=serial)
    for i in range(n):
        v = f3[VEL, i]
        sp = v.norm()
        if sp > vmax:
            f3[VEL, i] = v * (vmax / sp)
        elif 0.0 < sp < vmin:
            f3[VEL, i] = v * (vmin / sp)


class SpeedLimit(Behavior):
    """Clamp every agent's speed into [min_speed, max_speed] after each step (not a force)."""

    default_name = "speed_limit"
    reads = ("vel",)
    writes = ("vel",)
    max_speed = Param(2.0, min=0.0, max=1e9, doc="speeds above this are cut to it (units/s)")
    min_speed = Param(0.0, min=0.0, max=1e9, doc="moving agents slower than this are sped up to it (0: off)")

    def after_step(self, dt):
        s = self.swarm
        if s.n:
            _limit_speed(s.f3, s.n, self.max_speed, self.min_speed, backend.serial(s.n))


@cached
@ti.kernel
def _damp(f3: ND3, n: ti.i32, factor: ti.f32, serial: ti.template()):
    ti.loop_config(serialize=serial)
    for i in range(n):
        f3[VEL, i] *= factor


class Damping(Behavior):
    """Exponential loss of speed, v *= exp(-rate dt) after each step (unconditionally stable;
    use :class:`Drag` for a force that other forces see)."""

    default_name = "damping"
    reads = ("vel",)
    writes = ("vel",)
    rate = Param(1.0, min=0.0, max=1e6, doc="damping rate (1/s): speed halves every ln2/rate seconds")

    def after_step(self, dt):
        s = self.swarm
        if s.n and self.rate > 0:
            _damp(s.f3, s.n, math.exp(-self.rate * dt), backend.serial(s.n))
