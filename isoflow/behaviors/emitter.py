"""Emitters and kill volumes: the ISO report's water tap (section 6.2), as kernel passes.

:class:`Emitter` adds agents continuously, in ``before_step``:

* **how many**: ``rate`` agents per second, with the fraction carried from step to
  step (300/s for 2 s emits 600, whatever the steps); with ``pattern='lattice'``
  the nozzle emits whole layers of a square lattice of ``spacing`` every
  ``spacing / speed`` seconds instead (a fluid stream at rest density; ``rate``
  is then ignored: :meth:`Emitter.flow_rate` tells the resulting rate);
* **where and how fast**: on a disc of ``nozzle_radius`` around ``position``, facing
  ``direction``, at ``speed`` (optionally ``speed_jitter``) inside a cone of
  half-angle ``spread``. Each agent is placed where it would be had it left the
  nozzle at its own birth time inside the step (behind the nozzle by up to one
  step's travel, so the step's drift brings it out): streams have no gaps or
  bands however fast they are;
* **what**: ``lifetime`` (0: forever; ``lifetime_jitter``), ``color``
  (``color_jitter``), ``size`` and ``mass`` (0: ``rest_density * spacing^3`` of
  the swarm, or 1 without spacing); density is the swarm's rest density;
  parameters the sketch added get their declared defaults.

All of it is one kernel launch writing the new agents straight into the swarm's
arrays at ``[n, n + k)`` with ids from ``swarm.next_id`` (then :meth:`Swarm.append` counts them); random numbers are a
hash of the new agent's id (:mod:`isoflow.rng`), so emission is reproducible.
The emitter does not call ``swarm.touch()``: the stage's dynamic swarms are
re-binned every step anyway and touching would re-prime every force (a second
force evaluation per step); a new agent's first half kick therefore sees only
gravity, not the other forces (they act from its first full step on).

**At capacity** (``recycle=True``) the oldest agents are recycled, not the
program stopped: with ``k`` to emit and ``free`` slots left, ``free`` are
appended and the ``m = k - free`` remaining new agents overwrite, in place,
first the slots of agents already dead (age past lifetime, not yet compacted),
then the alive agents of smallest id (the oldest): a kernel finds the smallest
alive id ``lo`` and overwrites the agents with ``id < lo + m'`` (``m'`` still to
place; repeated if ids have holes). The swarm's count does not change and
nothing dies, so a tap at capacity costs no compaction. ``recycle=False``
drops what does not fit.

:class:`KillVolume` removes the agents inside (or outside) a box, a sphere or a
half-space, in ``after_step``: their lifetime is set to -1, and the next step's
binning drops them.
"""
import math

import numpy as np
import taichi as ti

from .. import backend, rng
from ..backend import REDUCE_BLOCK
from ..errors import ParamError
from ..params import Param
from ..uniforms import Derived, UniformLayout, Uniforms
from ..swarm import (ACC, AGE, COLOR, DENSITY, ID, LIFETIME, MASS, ND1, ND3, NDI, POS, PRESSURE, SIZE, VEL)
from .base import Behavior
from ..launch import cached

vec3 = ti.math.vec3
UNI = ti.types.ndarray(dtype=ti.f32, ndim=1)
D3 = ti.types.ndarray(dtype=vec3, ndim=1)
D1 = ti.types.ndarray(dtype=ti.f32, ndim=1)
DI = ti.types.ndarray(dtype=ti.i32, ndim=1)
DISC = ti.types.ndarray(dtype=ti.f32, ndim=2)
CNT = ti.types.ndarray(dtype=ti.i32, ndim=1)

#: floats in the emitter's uniform block (its layout, :data:`U`, follows the class)
U_LEN = 32

PATTERNS = ("random", "lattice")


@ti.func
def _write_new(f3: ti.template(), f1: ti.template(), i1: ti.template(), i: ti.i32, q: ti.i32, first_id: ti.i32,
               d3: ti.template(), d1: ti.template(), di: ti.template(), u: ti.template(), disc: ti.template(),
               seed: ti.i32, t_first: ti.f32, t_per: ti.f32, per_layer: ti.i32):
    """Agent number q of this step's emission (id first_id + q) into slot i."""
    for r in range(f3.shape[0]):
        f3[r, i] = d3[r]
    for r in range(f1.shape[0]):
        f1[r, i] = d1[r]
    for r in range(i1.shape[0]):
        i1[r, i] = di[r]
    aid = first_id + q
    c = vec3(u[U.position], u[U.position + 1], u[U.position + 2])
    dirn = vec3(u[U.unit_direction], u[U.unit_direction + 1], u[U.unit_direction + 2])
    e1 = vec3(u[U.e1], u[U.e1 + 1], u[U.e1 + 2])
    e2 = vec3(u[U.e2], u[U.e2 + 1], u[U.e2 + 2])
    lattice = u[U.pattern] > 0.5
    # place on the disc
    off = vec3(0.0)
    t_birth = 0.0
    if lattice:
        p = q % per_layer
        layer = q // per_layer
        off = disc[p, 0] * e1 + disc[p, 1] * e2
        t_birth = t_first + layer * t_per
    else:
        r = u[U.nozzle_radius] * ti.sqrt(rng.uniform(aid, 0, seed, 0))
        th = 6.283185307179586 * rng.uniform(aid, 0, seed, 1)
        off = r * (ti.cos(th) * e1 + ti.sin(th) * e2)
        t_birth = t_first + q * t_per
    # direction inside the cone of half-angle spread (uniform on the spherical cap)
    cz = 1.0 - rng.uniform(aid, 0, seed, 2) * (1.0 - u[U.cos_spread])
    sz = ti.sqrt(ti.max(0.0, 1.0 - cz * cz))
    ph = 6.283185307179586 * rng.uniform(aid, 0, seed, 3)
    d = cz * dirn + sz * (ti.cos(ph) * e1 + ti.sin(ph) * e2)
    speed = u[U.speed] * (1.0 + u[U.speed_jitter] * (2.0 * rng.uniform(aid, 0, seed, 4) - 1.0))
    v = speed * d
    f3[POS, i] = c + off - v * t_birth
    f3[VEL, i] = v
    f3[ACC, i] = vec3(0.0)
    bright = 1.0 + u[U.color_jitter] * (2.0 * rng.uniform(aid, 0, seed, 5) - 1.0)
    f3[COLOR, i] = ti.max(vec3(u[U.new_color], u[U.new_color + 1], u[U.new_color + 2]) * bright, 0.0)
    f1[MASS, i] = u[U.new_mass]
    f1[DENSITY, i] = u[U.rest_density]
    f1[PRESSURE, i] = 0.0
    f1[SIZE, i] = u[U.new_size]
    f1[AGE, i] = 0.0
    life = u[U.life]
    if life < 3.0e38:
        life *= 1.0 + u[U.lifetime_jitter] * (2.0 * rng.uniform(aid, 0, seed, 6) - 1.0)
    f1[LIFETIME, i] = life
    i1[ID, i] = aid


@cached
@ti.kernel
def _append(f3: ND3, f1: ND1, i1: NDI, start: ti.i32, count: ti.i32, first_id: ti.i32, d3: D3, d1: D1, di: DI,
            u: UNI, disc: DISC, seed: ti.i32, t_first: ti.f32, t_per: ti.f32, per_layer: ti.i32,
            serial: ti.template()):
    ti.loop_config(serialize=serial)
    for q in range(count):
        _write_new(f3, f1, i1, start + q, q, first_id, d3, d1, di, u, disc, seed, t_first, t_per, per_layer)


@cached
@ti.kernel
def _scan_oldest(f1: ND1, i1: NDI, n: ti.i32, below: ti.i32, out: CNT, serial: ti.template()):
    """out[0] = dead agents, out[1] = smallest id among alive agents with id < below."""
    out[0] = 0
    out[1] = 2147483647
    ti.loop_config(serialize=serial)
    for blk in range((n + REDUCE_BLOCK - 1) // REDUCE_BLOCK):  # one atomic per block, not per agent
        dead, oldest = 0, 2147483647
        for i in range(blk * REDUCE_BLOCK, ti.min(n, (blk + 1) * REDUCE_BLOCK)):
            if f1[AGE, i] >= f1[LIFETIME, i]:
                dead += 1
            elif i1[ID, i] < below:
                oldest = ti.min(oldest, i1[ID, i])
        if dead > 0:
            ti.atomic_add(out[0], dead)
        if oldest < 2147483647:
            ti.atomic_min(out[1], oldest)


@cached
@ti.kernel
def _replace(f3: ND3, f1: ND1, i1: NDI, n: ti.i32, below: ti.i32, threshold: ti.i32, m: ti.i32, q0: ti.i32,
             first_id: ti.i32, cnt: CNT, d3: D3, d1: D1, di: DI, u: UNI, disc: DISC, seed: ti.i32, t_first: ti.f32,
             t_per: ti.f32, per_layer: ti.i32, serial: ti.template()) -> ti.i32:
    """Overwrite up to m old agents (dead ones, then id < threshold) with new agents q0, q0 + 1, ..."""
    cnt[0] = 0
    ti.loop_config(serialize=serial)
    for i in range(n):
        old = i1[ID, i] < below
        if old and (f1[AGE, i] >= f1[LIFETIME, i] or i1[ID, i] < threshold):
            s = ti.atomic_add(cnt[0], 1)
            if s < m:
                _write_new(f3, f1, i1, i, q0 + s, first_id, d3, d1, di, u, disc, seed, t_first, t_per, per_layer)
    return ti.min(cnt[0], m)


def _basis(direction):
    d = np.asarray(direction, np.float64)
    ln = np.linalg.norm(d)
    if not ln > 0:
        raise ParamError(f"emitter direction {tuple(direction)} must not be zero")
    d /= ln
    a = np.array([0.0, 0.0, 1.0]) if abs(d[2]) < 0.9 else np.array([1.0, 0.0, 0.0])
    e1 = np.cross(d, a)
    e1 /= np.linalg.norm(e1)
    return d, e1, np.cross(d, e1)


def disc_lattice(radius: float, spacing: float) -> np.ndarray:
    """Square lattice points (L, 2) of ``spacing`` inside a disc of ``radius`` (at least one)."""
    m = int(math.floor(radius / spacing + 1e-9))
    ax = spacing * np.arange(-m, m + 1)
    g = np.stack(np.meshgrid(ax, ax, indexing="ij"), -1).reshape(-1, 2)
    g = g[(g * g).sum(1) <= radius * radius * (1 + 1e-9)]
    return np.ascontiguousarray(g if len(g) else np.zeros((1, 2)), np.float32)


class Emitter(Behavior):
    """A nozzle that emits agents continuously (the ISO report's water tap): a rate, a disc, a jet."""

    default_name = "emitter"
    writes = ("pos", "vel", "acc", "color", "mass", "density", "pressure", "size", "age", "lifetime", "id")

    rate = Param(200.0, min=0.0, max=1e8, doc="agents per second (random pattern; fractions carry over steps)")
    position = Param((0.0, 1.0, 0.0), doc="centre of the nozzle disc (live)")
    direction = Param((0.0, -1.0, 0.0), doc="direction of the jet (normalised; live)")
    nozzle_radius = Param(0.05, min=0.0, max=1e6, doc="radius of the nozzle disc")
    speed = Param(1.0, min=0.0, max=1e6, doc="speed of emitted agents (units/s)")
    speed_jitter = Param(0.0, min=0.0, max=1.0, doc="relative random variation of the speed")
    spread = Param(0.0, min=0.0, max=180.0, doc="half-angle (degrees) of the cone of emitted directions")
    pattern = Param("random", choices=PATTERNS,
                    doc="random points on the disc at `rate`, or lattice layers `spacing` apart (fluids)")
    spacing = Param(0.0, min=0.0, max=1e6, doc="particle spacing: lattice pattern, and mass rest_density*spacing^3")
    lifetime = Param(0.0, min=0.0, max=1e9, doc="seconds an agent lives (0: forever)")
    lifetime_jitter = Param(0.0, min=0.0, max=1.0, doc="relative random variation of the lifetime")
    color = Param((-1.0, -1.0, -1.0), min=-1.0, max=100.0, doc="color of new agents (negative: the swarm's color)")
    color_jitter = Param(0.0, min=0.0, max=1.0, doc="relative random variation of the brightness")
    size = Param(0.0, min=0.0, max=1e6, doc="render size (0: the swarm's size, else spacing/2, else 0.01)")
    mass = Param(0.0, min=0.0, max=1e12, doc="mass of new agents (0: rest_density*spacing^3, or 1 without spacing)")
    recycle = Param(True, doc="at capacity, recycle the oldest agents (else drop what does not fit)")
    seed = Param(0, min=0, max=2 ** 31 - 1, doc="random seed (same seed, same stream)")

    def __init__(self, name=None, enabled=True, **params):
        super().__init__(name, enabled, **params)
        self.uniforms = Uniforms(U_LEN)
        self._u = self.uniforms.device
        self._carry = 0.0          # fraction of an agent (random) or of a layer distance (lattice)
        self._defaults_key = None
        self._disc = None
        self._disc_key = None
        self._cnt = ti.ndarray(ti.i32, 2)
        self.emitted = 0           # agents emitted so far
        self.recycled = 0          # of which overwrote old agents

    @classmethod
    def tap(cls, position=(0.0, 1.0, 0.0), direction=(0.0, -1.0, 0.0), nozzle_radius=0.05, speed=1.0,
            spacing=0.02, **params) -> "Emitter":
        """A fluid tap: lattice layers of ``spacing`` (mass rest_density * spacing^3)."""
        return cls(position=position, direction=direction, nozzle_radius=nozzle_radius, speed=speed,
                   spacing=spacing, pattern="lattice", **params)

    def flow_rate(self) -> float:
        """Agents per second this emitter produces."""
        if self.pattern == "lattice":
            if self.spacing <= 0:
                return 0.0
            return len(disc_lattice(self.nozzle_radius, self.spacing)) * self.speed / self.spacing
        return self.rate

    # -- per-step set-up -----------------------------------------------------------
    def _row_defaults(self):
        """The swarm's :meth:`~isoflow.swarm.Swarm.row_defaults` on the device (uploaded again
        when the swarm gives new ones: a parameter was added)."""
        d = self.swarm.row_defaults()
        if d is self._defaults_key:
            return self._d
        d3, d1, di = d
        nd3 = ti.Vector.ndarray(3, ti.f32, len(d3))
        nd3.from_numpy(d3)
        nd1 = ti.ndarray(ti.f32, len(d1))
        nd1.from_numpy(d1)
        ndi = ti.ndarray(ti.i32, len(di))
        ndi.from_numpy(di)
        self._d = (nd3, nd1, ndi)
        self._defaults_key = d
        return self._d

    def _disc_points(self):
        key = (self.pattern, self.nozzle_radius, self.spacing)
        if key != self._disc_key:
            pts = disc_lattice(self.nozzle_radius, self.spacing) if self.pattern == "lattice" and self.spacing > 0 \
                else np.zeros((1, 2), np.float32)
            self._disc = ti.ndarray(ti.f32, pts.shape)
            self._disc.from_numpy(pts)
            self._disc_len = len(pts)
            self._disc_key = key
        return self._disc, self._disc_len

    def _write_uniforms(self) -> None:
        s = self.swarm
        d, e1, e2 = _basis(self.direction)
        size = self.size or (s.default_size if s.default_size else (0.5 * self.spacing if self.spacing else 0.01))
        mass = self.mass or (s.rest_density * self.spacing ** 3 if self.spacing > 0 else 1.0)
        U.pack(self.uniforms, self, unit_direction=d, e1=e1, e2=e2, cos_spread=math.cos(math.radians(self.spread)),
               life=self.lifetime if self.lifetime > 0 else np.inf,
               new_color=s.default_color if min(self.color) < 0 else self.color, new_size=size, new_mass=mass,
               rest_density=s.rest_density)
        self._u = self.uniforms.sync()

    def _how_many(self, dt: float):
        """(agents to emit, birth time of the first after the step start, time between births, per layer)."""
        if self.pattern == "lattice":
            if self.spacing <= 0:
                raise ParamError(f"{self.param_prefix}: pattern 'lattice' needs spacing > 0")
            if self.speed <= 0:
                return 0, 0.0, 0.0, 1
            dist0 = self._carry
            total = dist0 + self.speed * dt
            layers = int(math.floor(total / self.spacing + 1e-9))
            self._carry = total - layers * self.spacing
            _, L = self._disc_points()
            t_first = (self.spacing - dist0) / self.speed
            return layers * L, t_first, self.spacing / self.speed, L
        acc0 = self._carry
        total = acc0 + self.rate * dt
        k = int(math.floor(total + 1e-9))
        self._carry = max(total - k, 0.0)
        if k == 0:
            return 0, 0.0, 0.0, 1
        return k, (1.0 - acc0) / self.rate, 1.0 / self.rate, 1

    # -- the step ----------------------------------------------------------------------
    def before_step(self, dt: float) -> None:
        s = self.swarm
        k, t_first, t_per, per_layer = self._how_many(dt)
        if k <= 0:
            _no_compaction_when_empty(s)
            return
        cap = s.capacity
        free = cap - s.n
        if k > free and not self.recycle:
            k = free
        k = min(k, cap)
        if k <= 0:
            return
        self._write_uniforms()
        d3, d1, di = self._row_defaults()
        disc, _ = self._disc_points()
        seed = rng.seed_of(self.seed)
        first_id = s.next_id
        # agent q is born t_first + q t_per after the step start (lattice: per layer) and is
        # placed at nozzle - v * t_birth: the step's drift brings it to where it should be
        app = min(k, free)
        if app > 0:
            _append(s.f3, s.f1, s.i1, s.n, app, first_id, d3, d1, di, self._u, disc, seed, t_first, t_per,
                    per_layer, backend.serial(app))
        m = k - app
        placed = 0
        if m > 0:
            placed = self._recycle(m, app, first_id, d3, d1, di, disc, seed, t_first, t_per, per_layer)
        s.append(app, ids=app + placed)
        if self.lifetime > 0 and s.n > 0:
            s.may_die = True
        _no_compaction_when_empty(s)
        self.emitted += app + placed
        self.recycled += placed

    def _recycle(self, m, q0, first_id, d3, d1, di, disc, seed, tf, tp, per_layer) -> int:
        """Overwrite m old agents (dead first, then oldest); returns how many were placed."""
        s = self.swarm
        below = first_id              # agents older than this step's emission
        placed = 0
        serial = backend.on_cpu()     # slot order by atomics: serial keeps the CPU bit-reproducible
        # (and one thread beats contended atomics on one counter)
        for _ in range(64):
            _scan_oldest(s.f1, s.i1, s.n, below, self._cnt, serial)
            dead, lo = (int(v) for v in self._cnt.to_numpy())
            want = m - placed
            thr = lo + max(want - dead, 0) if lo < 2147483647 else -2147483647
            got = _replace(s.f3, s.f1, s.i1, s.n, below, thr, want, q0 + placed, first_id, self._cnt, d3, d1, di,
                           self._u, disc, seed, tf, tp, per_layer, serial)
            placed += int(got)
            if placed >= m or got == 0:
                break
        return placed


def _no_compaction_when_empty(s) -> None:
    """An empty swarm has nothing to compact. (Work-around: binning an empty swarm in a space
    without bounds builds an overflowing grid, and the compaction then reads garbage.)"""
    if s.n == 0:
        s.may_die = False


# -- kill volumes ------------------------------------------------------------------------------
SHAPES = ("box", "sphere", "halfspace")


@cached
@ti.kernel
def _kill(f3: ND3, f1: ND1, n: ti.i32, shape: ti.i32, ax: ti.f32, ay: ti.f32, az: ti.f32, bx: ti.f32, by: ti.f32,
          bz: ti.f32, r: ti.f32, invert: ti.i32, serial: ti.template()) -> ti.i32:
    a = vec3(ax, ay, az)
    b = vec3(bx, by, bz)
    killed = 0
    ti.loop_config(serialize=serial)
    for i in range(n):
        x = f3[POS, i]
        inside = False
        if shape == 0:
            inside = a[0] <= x[0] <= b[0] and a[1] <= x[1] <= b[1] and a[2] <= x[2] <= b[2]
        elif shape == 1:
            inside = (x - a).dot(x - a) <= r * r
        else:
            inside = (x - a).dot(b) < 0.0
        if inside != (invert != 0) and f1[AGE, i] < f1[LIFETIME, i]:
            f1[LIFETIME, i] = -1.0
            killed += 1
    return killed


#: the emitter's uniform block (see :class:`isoflow.uniforms.UniformLayout`): its Params and what
#: the step derives from them; kernels read ``u[U.speed]``
U = UniformLayout(Emitter, [
    "position",
    Derived("unit_direction", 3, "the jet's direction, normalised"),
    Derived("e1", 3, "a unit vector across the jet"),
    Derived("e2", 3, "the other one (direction, e1, e2 right-handed)"),
    "nozzle_radius", "speed", "speed_jitter",
    Derived("cos_spread", 1, "cos of the cone's half-angle"),
    Derived("life", 1, "lifetime in seconds (inf: forever)"),
    "lifetime_jitter",
    Derived("new_color", 3, "the new agents' colour (the swarm's when color is negative)"),
    "color_jitter",
    Derived("new_size", 1, "the new agents' render size"),
    Derived("new_mass", 1, "the new agents' mass"),
    Derived("rest_density", 1, "the swarm's rest density (the new agents' density)"),
    "pattern", "spacing",
], size=U_LEN)


class KillVolume(Behavior):
    """Agents inside the volume die (``invert``: outside it): a box, a sphere, or the
    half-space behind a plane (``point`` on it, ``normal`` pointing to the living side)."""

    default_name = "kill"
    reads = ("pos",)
    writes = ("lifetime",)
    shape = Param("box", choices=SHAPES, doc="box (lo..hi), sphere (center, sphere_radius) or halfspace (point, normal)")
    lo = Param((-1.0, -10.0, -1.0), doc="low corner of the box")
    hi = Param((1.0, -1.0, 1.0), doc="high corner of the box")
    center = Param((0.0, 0.0, 0.0), doc="centre of the sphere")
    sphere_radius = Param(0.5, min=0.0, max=1e9, doc="radius of the sphere")
    point = Param((0.0, -1.0, 0.0), doc="a point on the plane of the half-space")
    normal = Param((0.0, 1.0, 0.0), doc="normal of the plane, toward the side where agents live")
    invert = Param(False, doc="kill the agents outside the volume instead")

    def __init__(self, name=None, enabled=True, **params):
        super().__init__(name, enabled, **params)
        self.killed = 0

    def after_step(self, dt):
        s = self.swarm
        if not s.n:
            _no_compaction_when_empty(s)
            return
        if self.shape == "box":
            a, b, r = self.lo, self.hi, 0.0
        elif self.shape == "sphere":
            a, b, r = self.center, (0.0, 0.0, 0.0), self.sphere_radius
        else:
            a, b, r = self.point, self.normal, 0.0
        k = int(_kill(s.f3, s.f1, s.n, SHAPES.index(self.shape), *a, *b, r, int(self.invert), backend.serial(s.n)))
        if k:
            self.killed += k
            s.may_die = True
