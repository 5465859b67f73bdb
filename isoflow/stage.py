"""Stage: the swarms, their spaces and the step loop of one simulation.

One frame (:meth:`Stage.step`) advances ``frame_dt * sim.speed`` of simulated
time in substeps. Each substep, for all swarms together:

1. ``before_step`` hooks (emitters add agents),
2. integrator pre-pass (leap-frog: half kick and drift), or the swarm's solver's ``predict``,
3. every space bins its swarms (counting sort by cell, dead agents dropped),
4. solvers' ``begin`` (DFSPH: densities and the divergence-free solve),
5. the behaviors of each swarm, in stack order, accumulate accelerations,
6. integrator post-pass (kick; stats for the next step's size and blow-up checks), or the
   solver's ``finish`` (DFSPH: the constant-density solve and the drift),
7. ``after_step`` hooks (constraints).

A swarm whose fluid solver owns its step (:mod:`isoflow.behaviors.solver`: DFSPH, PBF)
is advanced by the solver; every other swarm by ``sim.integrator``.

Forces of a swarm may read other swarms' state: all positions belong to the
same time when the behaviors run.
"""
from __future__ import annotations

import math
from typing import Any, Iterable

import taichi as ti

from . import backend
from . import integrate as it
from .errors import ParamError, SimulationBlowUp
from .params import Param, Parametrized, did_you_mean
from .space import GridSpace
from .swarm import Swarm


class SimSettings(Parametrized):
    """How time advances (preset table ``[sim]``)."""

    param_prefix = "sim"
    integrator = Param("leapfrog", choices=("leapfrog", "symplectic_euler"),
                       doc="leapfrog: 2nd order (ISO report 3.3); symplectic_euler: 1st order")
    timestep = Param("adaptive", choices=("adaptive", "fixed"),
                     doc="adaptive: substeps by CFL, sound speed and viscous bounds; fixed: sim.dt")
    dt = Param(0.01, min=1e-7, max=1.0, doc="fixed step (s); with adaptive steps, the largest allowed")
    cfl = Param(0.4, min=0.01, max=1.0, doc="CFL number: no agent moves more than cfl*h in a step")
    max_substeps = Param(5000, min=1, max=10_000_000, doc="substeps per frame before giving up (blow-up)")
    speed = Param(1.0, min=0.0, max=1000.0, doc="simulated seconds per second of video")
    max_speed = Param(1.0e5, min=1e-3, max=1e30, doc="an agent faster than this (units/s) means the simulation blew up")


class Stage:
    """Swarms, spaces and time. Sketches own one; scripts and tests may use it directly."""

    def __init__(self, **sim: Any):
        backend.ensure()
        self.sim = SimSettings(**sim)
        self.swarms: dict[str, Swarm] = {}
        self.spaces: dict[str, GridSpace] = {}
        self.time = 0.0
        self.frame = 0
        self.substeps = 0          # total substeps so far
        self.last_substeps = 0     # substeps of the last frame
        self.last_dt = 0.0
        self._dirty = True
        self.sketch = None         # the Sketch owning this stage, if any
        self._boundaries: list[tuple[str, Any]] = []   # ("container" | "collider", shape)
        self._solo: dict[str, GridSpace] = {}          # one-cell spaces of swarms in no space
        self._leftover = 0.0       # fixed steps: simulated time not yet stepped
        self._stats: dict[str, Any] = {}
        self._vmax: dict[str, float] = {}
        self._amax: dict[str, float] = {}

    # -- building ------------------------------------------------------------
    def space(self, name: str = "space", **kw) -> GridSpace:
        """The space called ``name`` (created with ``kw`` the first time)."""
        if name not in self.spaces:
            self.spaces[name] = GridSpace(name=name, **kw)
        elif kw:
            sp = self.spaces[name]
            if "bounds" in kw and kw["bounds"] is not None:
                sp.set_bounds(*kw["bounds"])
            if kw.get("cell_size"):
                sp.set_cell_size(kw["cell_size"])
        return self.spaces[name]

    def swarm(self, name: str, capacity: int, *, space: str | GridSpace | None = "space", **kw) -> Swarm:
        """Create swarm ``name`` binned in ``space`` (a name, a GridSpace, or None)."""
        if name in self.swarms:
            raise ParamError(f"a swarm called {name!r} exists already")
        if name in ("sim", "render", "camera", "sketch", "description"):
            raise ParamError(f"swarm name {name!r} is reserved (preset tables use it)")
        s = Swarm(name, capacity, stage=self, **kw)
        self.swarms[name] = s
        self._stats[name] = ti.ndarray(ti.f32, 4)
        if space is not None:
            sp = space if isinstance(space, GridSpace) else self.space(space)
            sp.add(s)
        return s

    def remove_swarm(self, name: str) -> Swarm | None:
        """Take swarm ``name`` off the stage and out of its space (boundary particles a behavior
        rebuilds); returns it, or None if there is none."""
        s = self.swarms.pop(name, None)
        if s is None:
            return None
        if s.space is not None:
            s.space.remove(s)
        for d in (self._stats, self._vmax, self._amax, self._solo):
            d.pop(name, None)
        return s

    def mark_dirty(self) -> None:
        """Swarms or their behaviors changed from Python: bin and evaluate the forces again
        before the next step (leap-frog's first kick needs them)."""
        self._dirty = True

    @property
    def dirty(self) -> bool:
        """Whether the next step re-primes (:meth:`mark_dirty` was called since the last one)."""
        return self._dirty

    # -- boundaries ----------------------------------------------------------
    def add_boundary(self, kind: str, shape) -> None:
        """Register ``shape`` as a ``"container"`` (fluid stays inside) or a ``"collider"``
        (fluid stays outside): what boundary behaviors without a geometry of their own act on."""
        if kind not in ("container", "collider"):
            raise ParamError(f"boundary kind {kind!r}: expected 'container' or 'collider'")
        self._boundaries.append((kind, shape))

    def boundary_shapes(self) -> list[tuple[str, Any]]:
        """The registered ``(kind, shape)`` pairs, in order."""
        return list(self._boundaries)

    def boundaries(self):
        """The containers and colliders as one :class:`Boundaries` (signed distance field), or
        None when none is registered."""
        if not self._boundaries:
            return None
        from .geometry import Boundaries
        return Boundaries(containers=[s for k, s in self._boundaries if k == "container"],
                          colliders=[s for k, s in self._boundaries if k == "collider"])

    def __getitem__(self, name: str) -> Swarm:
        if name not in self.swarms:
            raise ParamError(f"no swarm {name!r}; {did_you_mean(name, self.swarms)}")
        return self.swarms[name]

    def behaviors(self) -> Iterable:
        for s in list(self.swarms.values()):
            yield from s.behaviors

    def find(self, path: str):
        """The behavior at ``swarm.behavior``."""
        parts = path.split(".")
        if len(parts) != 2:
            raise ParamError(f"{path!r}: a behavior is addressed as swarm.behavior")
        return self[parts[0]].behaviors[parts[1]]

    # -- time ----------------------------------------------------------------
    def _gravity(self, s: Swarm) -> tuple[float, float, float]:
        g = [0.0, 0.0, 0.0]
        for b in s.behaviors.active():
            u = b.uniform_acceleration()
            if u is not None:
                g = [g[d] + float(u[d]) for d in range(3)]
        return tuple(g)

    def _dynamic(self) -> list[Swarm]:
        return [s for s in self.swarms.values() if not s.static]

    def _update_radii(self) -> None:
        for s in list(self.swarms.values()):
            if s.space is None:
                continue
            for b in s.behaviors:
                s.space.need(f"{s.name}.{b.name}", b.neighbor_radius() if b.enabled else None)

    def _bin(self) -> None:
        self._update_radii()
        for sp in self.spaces.values():
            sp.bin()
        for s in list(self.swarms.values()):
            if s.space is None and s.may_die:
                self._solo_space(s).bin()

    def _forces(self, dt: float) -> None:
        for s in list(self.swarms.values()):
            for b in s.behaviors.active():
                b.apply(dt)

    def _take_stats(self, s: Swarm, st) -> None:
        vmax2, amax2, bad = st
        if bad > 0:
            self._blowup(s, f"{int(bad)} agents have NaN or infinite position, velocity or acceleration")
        if vmax2 > self.sim.max_speed ** 2:
            self._blowup(s, f"an agent moves at {math.sqrt(vmax2):.3g} units/s, beyond "
                            f"sim.max_speed={self.sim.max_speed:g}")
        self._vmax[s.name] = math.sqrt(vmax2)
        self._amax[s.name] = math.sqrt(amax2)

    def _blowup(self, s: Swarm, what: str, advice: str | None = None, title: str = "simulation blew up") -> None:
        tuned = []
        for b in s.behaviors.active():
            vals = ", ".join(f"{k}={v:g}" for k, v in b.param_values().items() if isinstance(v, float))
            if vals:
                tuned.append(f"{s.name}.{b.name}({vals})")
        if advice is None:
            advice = ("Lower stiffness or speeds, raise viscosity, or use sim.timestep='adaptive' with a smaller "
                      "sim.cfl" if self.sim.timestep == "fixed" else
                      "Lower stiffness or speeds, raise viscosity, or lower sim.cfl")
        raise SimulationBlowUp(
            f"{title} at frame {self.frame}, t={self.time:.4g}s, dt={self.last_dt:.3g}s: "
            f"swarm {s.name!r}: {what}. {advice}; parameters: {'; '.join(tuned) or 'none'}")

    @staticmethod
    def solver_of(s: Swarm):
        """The enabled behavior of ``s`` that owns its substep (an implicit fluid solver), or None."""
        for b in s.behaviors.active():
            if getattr(b, "owns_step", False):
                return b
        return None

    def prime(self) -> None:
        """Bin and evaluate forces at the current state (needed by leap-frog's first kick)."""
        self._bin()
        dt = self.sim.dt if self.last_dt == 0 else self.last_dt
        for s in self._dynamic():
            it.zero_acc(s.f3, s.n, backend.serial(s.n))
            sv = self.solver_of(s)
            if sv is not None:
                sv.begin(dt)
        self._forces(dt)
        for s in self._dynamic():
            self._take_stats(s, it.measure(s.f3, s.n, *self._gravity(s), self._stats[s.name],
                                           backend.serial(s.n)))
        self._dirty = False

    def stable_dt(self, explain: bool = False):
        """The largest step the current state allows (adaptive mode); with ``explain``, also
        which bound sets it (a phrase for messages)."""
        cfl = self.sim.cfl
        dt, why = self.sim.dt, "sim.dt"
        for s in self._dynamic():
            vmax, amax = self._vmax.get(s.name, 0.0), self._amax.get(s.name, 0.0)
            for b in s.behaviors.active():
                L = b.length_scale()
                if L:
                    if vmax > 0 and cfl * L / vmax < dt:
                        dt, why = cfl * L / vmax, f"the CFL bound on speed of {s.name}.{b.name}"
                    if amax > 0 and cfl * math.sqrt(L / amax) < dt:
                        dt, why = cfl * math.sqrt(L / amax), f"the CFL bound on acceleration of {s.name}.{b.name}"
                lim = b.dt_limit(vmax, amax)
                if lim < dt:
                    dt, why = lim, f"{s.name}.{b.name}'s {b.dt_limit_name(vmax, amax)}"
        return (dt, why) if explain else dt

    def substep(self, dt: float) -> None:
        """Advance all swarms by ``dt`` seconds (one integration step)."""
        self.last_dt = dt
        leap = self.sim.integrator == "leapfrog"
        if self._dirty and leap:
            self.prime()
        self._dirty = False
        for s in self._dynamic():
            for b in s.behaviors.active():
                b.before_step(dt)
        dyn = self._dynamic()
        grav = {s.name: self._gravity(s) for s in dyn}
        solvers = {s.name: self.solver_of(s) for s in dyn}
        for s in dyn:
            sv = solvers[s.name]
            if sv is not None:
                sv.predict(dt, grav[s.name])
            elif leap:
                it.leapfrog_pre(s.f3, s.n, dt, *grav[s.name], backend.serial(s.n))
        self._bin()
        for s in dyn:
            if solvers[s.name] is not None:
                solvers[s.name].begin(dt)
        self._forces(dt)
        post = it.leapfrog_post if leap else it.symplectic_euler_post
        stats = {}
        for s in dyn:
            sv = solvers[s.name]
            if sv is not None:
                stats[s.name] = sv.finish(dt, grav[s.name])
            else:
                stats[s.name] = post(s.f3, s.f1, s.n, dt, *grav[s.name], self._stats[s.name],
                                     backend.serial(s.n))
        for s in dyn:
            for b in s.behaviors.active():
                b.after_step(dt)
        self.time += dt
        self.substeps += 1
        for s in dyn:
            self._take_stats(s, stats[s.name])

    def step(self, frame_dt: float = 1.0 / 30.0) -> int:
        """Advance one frame of ``frame_dt`` seconds of video; returns the substeps taken."""
        total = frame_dt * self.sim.speed
        if self._dirty:
            self.prime()
        k = 0
        if self.sim.timestep == "fixed":
            self._leftover += total
            dt = self.sim.dt
            while self._leftover >= dt * (1.0 - 1e-6):
                self.substep(dt)
                self._leftover -= dt
                k += 1
                self._check_substeps(k)
        else:
            remaining = total
            while remaining > 1e-12 * max(1.0, total):
                bound = self.stable_dt()
                if not bound > 0:
                    bound = self.sim.dt
                n = max(1, math.ceil(remaining / bound - 1e-9))
                dt = remaining / n
                self.substep(dt)
                remaining -= dt
                k += 1
                self._check_substeps(k)
        self.frame += 1
        self.last_substeps = k
        return k

    def _check_substeps(self, k: int) -> None:
        if k > self.sim.max_substeps:
            worst = max(self._dynamic(), key=lambda s: self._vmax.get(s.name, 0.0))
            what = (f"more than sim.max_substeps={self.sim.max_substeps} substeps in one frame "
                    f"(|v|max={self._vmax.get(worst.name, 0):.3g} m/s, |a|max={self._amax.get(worst.name, 0):.3g} m/s^2)")
            if self.sim.timestep == "fixed":
                self._blowup(worst, what, f"sim.dt={self.sim.dt:g} takes that many steps: raise sim.dt or "
                                          f"sim.max_substeps", title="too many substeps")
            dt, why = self.stable_dt(explain=True)
            if "viscous" in why:    # not a blow-up: the explicit viscosity's step bound is short
                self._blowup(worst, f"{what}; the step ({dt:.3g} s) is set by {why}",
                             "Lower the viscosity (the bound 0.125 h^2 / nu grows as it falls) or raise "
                             "sim.max_substeps", title="too many substeps")
            self._blowup(worst, f"{what}; the step ({dt:.3g} s) is set by {why}")

    def run(self, seconds: float, frame_dt: float = 1.0 / 30.0) -> None:
        """Step whole frames until ``seconds`` of video time have passed."""
        for _ in range(max(1, round(seconds / frame_dt))):
            self.step(frame_dt)

    def vmax(self, swarm: str) -> float:
        return self._vmax.get(swarm, 0.0)

    def _solo_space(self, s: Swarm) -> GridSpace:
        """Swarms outside any space still need compaction when agents die: a one-cell grid."""
        sp = self._solo.get(s.name)
        if sp is None:
            big = 1.0e30
            sp = GridSpace(cell_size=1.0e31, bounds=((-big,) * 3, (big,) * 3), max_cells=1, name=f"{s.name}-solo")
            sp.add(s)
            s.space = None  # still "in no space" for behaviors
            self._solo[s.name] = sp
        return sp
