"""Swarm: a collection of agents whose parameters are Taichi arrays (ISO report section 1.1.1).

ISO's agent is a container of parameters; here an agent is an *index* and a
parameter is a *row* of one of three structure-of-arrays ndarrays:

========  ==========================  ================================================
group     shape                       rows
========  ==========================  ================================================
``f3``    (rows, capacity) of vec3    pos, vel, acc, color, then 3-vectors a sketch adds
``f1``    (rows, capacity) of f32     mass, density, pressure, size, age, lifetime, ...
``i1``    (rows, capacity) of i32     id, then integers a sketch adds
========  ==========================  ================================================

Kernels take the groups as ndarray arguments and address rows by constant
index (:data:`POS`, :data:`MASS`, ...), so they compile once per process (and
are cached on disk by Taichi) whatever the swarm, its capacity, or the
parameters a sketch declares.

Agents ``0 .. n-1`` are alive. Each step the swarm's space re-sorts the agents
by grid cell (counting sort, :mod:`isoflow.space`): neighbours sit next to each
other in memory, and dead agents (age past lifetime, or killed) drop out at the
end. An agent's index therefore changes between steps; its ``id`` does not
(ids are given in creation order, so smaller ids are older agents).
"""

import math
from dataclasses import dataclass
from typing import Any, Iterable, Protocol

import numpy as np
import taichi as ti

from . import backend
from .errors import IsoflowError, ParamError
from .params import did_you_mean
from .launch import cached


class Behavior(Protocol):
    """What a swarm's stack needs of a behavior (:class:`isoflow.behaviors.base.Behavior`);
    a protocol, so that this module imports neither behaviors nor the stage."""
    name: str
    enabled: bool

    def attach(self, swarm: "Swarm") -> None: ...

    def detach(self) -> None: ...


class Stage(Protocol):
    """What a swarm needs of the stage that owns it (:class:`isoflow.stage.Stage`)."""

    def mark_dirty(self) -> None: ...


vec3 = ti.math.vec3

# built-in rows
POS, VEL, ACC, COLOR = 0, 1, 2, 3
MASS, DENSITY, PRESSURE, SIZE, AGE, LIFETIME = 0, 1, 2, 3, 4, 5
ID = 0

F3_BUILTIN = ("pos", "vel", "acc", "color")
F1_BUILTIN = ("mass", "density", "pressure", "size", "age", "lifetime")
I1_BUILTIN = ("id",)

ND3 = ti.types.ndarray(dtype=vec3, ndim=2)
ND1 = ti.types.ndarray(dtype=ti.f32, ndim=2)
NDI = ti.types.ndarray(dtype=ti.i32, ndim=2)
IDX = ti.types.ndarray(dtype=ti.i32, ndim=1)
NP2 = ti.types.ndarray(dtype=ti.f32, ndim=2)


@dataclass(frozen=True)
class Attr:
    """Where a named parameter lives: group ('f3', 'f1', 'i1'), first row, dimension."""
    group: str
    row: int
    dim: int


# -- kernels ------------------------------------------------------------------
@cached
@ti.kernel
def _write_f3(dst: ND3, row: ti.i32, start: ti.i32, src: NP2):
    for k in range(src.shape[0]):
        dst[row, start + k] = vec3(src[k, 0], src[k, 1], src[k, 2])


@cached
@ti.kernel
def _write_f1(dst: ND1, row: ti.i32, start: ti.i32, src: NP2):
    for k, c in ti.ndrange(src.shape[0], src.shape[1]):
        dst[row + c, start + k] = src[k, c]


@cached
@ti.kernel
def _write_i1(dst: NDI, row: ti.i32, start: ti.i32, src: ti.types.ndarray(dtype=ti.i32, ndim=2)):
    for k, c in ti.ndrange(src.shape[0], src.shape[1]):
        dst[row + c, start + k] = src[k, c]


@cached
@ti.kernel
def _fill_f3(dst: ND3, row: ti.i32, start: ti.i32, end: ti.i32, v: vec3):
    for k in range(start, end):
        dst[row, k] = v


@cached
@ti.kernel
def _fill_f1(dst: ND1, row: ti.i32, start: ti.i32, end: ti.i32, v: ti.f32):
    for k in range(start, end):
        dst[row, k] = v


@cached
@ti.kernel
def _fill_ids(dst: NDI, start: ti.i32, end: ti.i32, first: ti.i32):
    for k in range(start, end):
        dst[ID, k] = first + k - start


class BehaviorStack:
    """A swarm's ordered behaviors: run in order each step; enable, disable, reorder live."""

    def __init__(self, swarm: "Swarm"):
        self._swarm = swarm
        self._items: list["Behavior"] = []

    def __iter__(self):
        return iter(list(self._items))

    def __len__(self) -> int:
        return len(self._items)

    def __getitem__(self, key: "int | str") -> "Behavior":
        if isinstance(key, int):
            return self._items[key]
        for b in self._items:
            if b.name == key:
                return b
        raise ParamError(f"swarm {self._swarm.name!r} has no behavior {key!r}; "
                         f"{did_you_mean(key, self.names())}")

    def __contains__(self, key: str) -> bool:
        return any(b.name == key for b in self._items)

    def names(self) -> list[str]:
        return [b.name for b in self._items]

    def add(self, behavior: "Behavior", index: int | None = None) -> "Behavior":
        base = behavior.name
        name, k = base, 2
        while name in self:
            name, k = f"{base}{k}", k + 1
        behavior.name = name
        if index is None:
            self._items.append(behavior)
        else:
            self._items.insert(index, behavior)
        behavior.attach(self._swarm)
        return behavior

    def remove(self, key: str) -> "Behavior":
        b = self[key]
        self._items.remove(b)
        b.detach()
        return b

    def move(self, key: str, index: int) -> None:
        """Put behavior ``key`` at position ``index`` of the stack."""
        b = self[key]
        self._items.remove(b)
        self._items.insert(index, b)

    def enable(self, key: str, on: bool = True) -> None:
        self[key].enabled = on

    def disable(self, key: str) -> None:
        self[key].enabled = False

    def active(self) -> list["Behavior"]:
        return [b for b in self._items if b.enabled]


class Swarm:
    """A swarm of up to ``capacity`` agents.

    Args:
        name: used in key paths (``fluid.sph.viscosity``) and messages.
        capacity: maximum number of agents (fixed; :meth:`grow` re-allocates).
        rest_density: density used to give block-created agents their mass
            (``mass = rest_density * spacing**3``) unless a mass is given.
        static: agents never move (boundary particles): not integrated,
            re-binned only when changed.
    """

    def __init__(self, name: str, capacity: int, *, rest_density: float = 1000.0,
                 static: bool = False, color=(0.3, 0.6, 1.0), size: float | None = None,
                 stage: "Stage | None" = None):
        backend.ensure()
        if not name.isidentifier():
            raise ParamError(f"swarm name {name!r} must be a Python-style identifier")
        if int(capacity) < 1:
            raise ParamError(f"swarm {name!r}: capacity = {capacity} must be at least 1")
        self.name = name
        self.capacity = int(capacity)
        self.rest_density = float(rest_density)
        self.static = static
        self.default_color = tuple(float(c) for c in color)
        self.default_size = size
        self.stage = stage
        self.n = 0
        self._next_id = 0
        self.attrs: dict[str, Attr] = {}
        for r, nm in enumerate(F3_BUILTIN):
            self.attrs[nm] = Attr("f3", r, 3)
        for r, nm in enumerate(F1_BUILTIN):
            self.attrs[nm] = Attr("f1", r, 1)
        for r, nm in enumerate(I1_BUILTIN):
            self.attrs[nm] = Attr("i1", r, 1)
        self._rows = {"f3": len(F3_BUILTIN), "f1": len(F1_BUILTIN), "i1": len(I1_BUILTIN)}
        self._defaults: dict[str, Any] = {"color": self.default_color, "lifetime": math.inf,
                                          "size": 0.0}
        self._row_defaults = None   # row_defaults() cache
        self._alloc()
        self.behaviors = BehaviorStack(self)
        self.space = None            # the GridSpace binning this swarm (set by the space)
        self.version = 0             # bumped when agents are added/removed/moved by hand
        self.may_die = False         # some agents have finite lifetime or were killed

    # -- storage ---------------------------------------------------------------
    def _alloc(self):
        cap = self.capacity
        from .memory import check_swarm
        check_swarm(self.name, cap, self._rows)     # refuse, in one line, what cannot be held
        self.f3 = ti.Vector.ndarray(3, ti.f32, (self._rows["f3"], cap))
        self.f1 = ti.ndarray(ti.f32, (self._rows["f1"], cap))
        self.i1 = ti.ndarray(ti.i32, (self._rows["i1"], cap))
        # second buffers for the reorder after sorting (swapped, never copied back)
        self.f3b = ti.Vector.ndarray(3, ti.f32, (self._rows["f3"], cap))
        self.f1b = ti.ndarray(ti.f32, (self._rows["f1"], cap))
        self.i1b = ti.ndarray(ti.i32, (self._rows["i1"], cap))

    def _realloc(self, rows: dict | None = None, capacity: int | None = None):
        old = [g.to_numpy() for g in (self.f3, self.f1, self.i1)] if self.n else None
        if rows:
            self._rows.update(rows)
        if capacity:
            self.capacity = capacity
        self._alloc()
        if old is not None:
            for arr, new in zip(old, (self.f3, self.f1, self.i1)):
                out = np.zeros(new.shape + ((3,) if arr.ndim == 3 else ()), arr.dtype)
                out[: arr.shape[0], : self.n] = arr[:, : self.n]
                new.from_numpy(out)
        # a space notices a new capacity itself (GridSpace re-allocates its binning arrays)

    def grow(self, capacity: int) -> None:
        """Re-allocate for a larger capacity, keeping the agents."""
        if capacity > self.capacity:
            self._realloc(capacity=int(capacity))

    def swap_buffers(self) -> None:
        """Make the second buffers (``f3b``, ``f1b``, ``i1b``), where a reorder wrote the agents,
        the current ones (:class:`~isoflow.space.GridSpace` sorting; nothing is copied)."""
        self.f3, self.f3b = self.f3b, self.f3
        self.f1, self.f1b = self.f1b, self.f1
        self.i1, self.i1b = self.i1b, self.i1

    def resize(self, n: int) -> None:
        """Set the number of alive agents to ``n`` (0 .. capacity): agents ``0 .. n-1`` are those
        a kernel wrote or keeps (a sort dropping the dead, mirror particles made each step).
        Writes no values and does not :meth:`touch`."""
        n = int(n)
        if not 0 <= n <= self.capacity:
            raise IsoflowError(f"swarm {self.name!r}: {n} agents do not fit its capacity {self.capacity}")
        self.n = n

    @property
    def next_id(self) -> int:
        """The id the next new agent gets (ids count up in creation order)."""
        return self._next_id

    def append(self, count: int, *, ids: int | None = None) -> slice:
        """Count the ``count`` agents that a kernel wrote in place at indices ``[n, n + count)``
        (every row, ids from :attr:`next_id` on) as alive, and use up ``ids`` ids (default
        ``count``; more where the kernel also gave new ids to agents it overwrote in place: an
        emitter recycling at capacity). Returns their slice. Does not :meth:`touch` (the agents
        are binned with the rest at the next step); :meth:`add_points` adds agents from Python."""
        count = int(count)
        ids = count if ids is None else int(ids)
        if count < 0 or ids < count:
            raise IsoflowError(f"swarm {self.name!r}: append({count}, ids={ids}) needs 0 <= count <= ids")
        start = self._reserve(count)
        self.n = start + count
        self._next_id += ids
        return slice(start, self.n)

    def row_defaults(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Per row of ``f3`` (rows, 3), ``f1`` (rows,) and ``i1`` (rows,): the declared default of
        every parameter added with :meth:`add_param` (built-in rows 0: whoever adds agents computes
        those). What a kernel writing new agents gives the rows it knows nothing of. The same
        read-only arrays are returned until a parameter is added."""
        if self._row_defaults is None:
            d3 = np.zeros((self._rows["f3"], 3), np.float32)
            d1 = np.zeros(self._rows["f1"], np.float32)
            di = np.zeros(self._rows["i1"], np.int32)
            builtin = F3_BUILTIN + F1_BUILTIN + I1_BUILTIN
            for name, a in self.attrs.items():
                if name in builtin:
                    continue
                val = self._defaults.get(name, 0.0)
                if a.group == "f3":
                    d3[a.row] = np.broadcast_to(np.asarray(val, np.float32), (3,))
                elif a.group == "f1":
                    d1[a.row:a.row + a.dim] = np.broadcast_to(np.asarray(val, np.float32), (a.dim,))
                else:
                    di[a.row:a.row + a.dim] = np.broadcast_to(np.asarray(val, np.int32), (a.dim,))
            for arr in (d3, d1, di):
                arr.flags.writeable = False
            self._row_defaults = (d3, d1, di)
        return self._row_defaults

    def add_param(self, name: str, dim: int = 1, default: Any = 0.0, dtype: str = "float") -> Attr:
        """Declare a per-agent parameter ``name`` of dimension ``dim`` (ISO's labelled vector).

        3-vectors of floats live in ``f3``; other float dimensions take ``dim``
        rows of ``f1``; ``dtype='int'`` takes rows of ``i1``.
        """
        if name in self.attrs:
            a = self.attrs[name]
            if a.dim != dim:
                raise ParamError(f"swarm {self.name!r} already has parameter {name!r} of dimension {a.dim}")
            return a
        if not name.isidentifier():
            raise ParamError(f"parameter name {name!r} must be a Python-style identifier")
        if dtype == "int":
            group = "i1"
        elif dtype == "float":
            group = "f3" if dim == 3 else "f1"
        else:
            raise ParamError(f"parameter {name!r}: dtype = {dtype!r}; expected 'float' or 'int'")
        rows = 1 if group == "f3" else dim
        attr = Attr(group, self._rows[group], dim)
        self.attrs[name] = attr
        self._realloc(rows={group: self._rows[group] + rows})
        self._defaults[name] = default
        self._row_defaults = None
        if self.n:
            self._fill(name, 0, self.n, default)
        return attr

    # -- adding agents -----------------------------------------------------------
    def _reserve(self, k: int) -> int:
        if self.n + k > self.capacity:
            raise IsoflowError(f"swarm {self.name!r}: adding {k} agents to {self.n} exceeds its "
                               f"capacity {self.capacity}; create it with capacity >= {self.n + k}")
        return self.n

    def _fill(self, name: str, start: int, end: int, value: Any) -> None:
        a = self.attrs[name]
        if end <= start:
            return
        if a.group == "f3":
            _fill_f3(self.f3, a.row, start, end, vec3(*[float(v) for v in value]))
        elif a.group == "f1":
            vals = np.broadcast_to(np.asarray(value, dtype=np.float32), (a.dim,))
            for c in range(a.dim):
                _fill_f1(self.f1, a.row + c, start, end, float(vals[c]))
        else:
            arr = np.full((end - start, a.dim), value, dtype=np.int32)
            _write_i1(self.i1, a.row, start, arr)

    def _write(self, name: str, start: int, values: np.ndarray) -> None:
        a = self.attrs[name]
        if a.group == "i1":
            arr = np.ascontiguousarray(np.asarray(values, dtype=np.int32).reshape(len(values), a.dim))
            _write_i1(self.i1, a.row, start, arr)
            return
        arr = np.ascontiguousarray(np.asarray(values, dtype=np.float32).reshape(len(values), a.dim))
        if np.isnan(arr).any() or (name != "lifetime" and not np.all(np.isfinite(arr))):
            raise ParamError(f"swarm {self.name!r}: {name} values contain NaN or infinity")
        if a.group == "f3":
            _write_f3(self.f3, a.row, start, arr)
        else:
            _write_f1(self.f1, a.row, start, arr)

    def add_points(self, positions, velocities=None, *, mass: float | np.ndarray | None = None,
                   spacing: float | None = None, **attrs) -> slice:
        """Add agents at ``positions`` (N, 3). Other parameters by keyword (arrays or scalars).

        Mass defaults to ``rest_density * spacing**3`` when a spacing is given, else 1.
        Returns the slice of the new agents' indices (valid until the next step).
        """
        pos = np.asarray(positions, dtype=np.float32).reshape(-1, 3)
        k = len(pos)
        start = self._reserve(k)
        end = start + k
        for name in attrs:
            if name not in self.attrs:
                raise ParamError(f"swarm {self.name!r} has no parameter {name!r}; "
                                 f"{did_you_mean(name, self.attrs)}")
        self._write("pos", start, pos)
        vel = np.zeros((k, 3), np.float32) if velocities is None else \
            np.broadcast_to(np.asarray(velocities, np.float32), (k, 3))
        self._write("vel", start, vel)
        self._fill("acc", start, end, (0.0, 0.0, 0.0))
        if mass is None:
            mass = self.rest_density * spacing ** 3 if spacing else 1.0
        self._set_or_fill("mass", start, end, mass)
        self._fill("density", start, end, self.rest_density)
        self._fill("pressure", start, end, 0.0)
        size = self.default_size if self.default_size is not None else (0.5 * spacing if spacing else 0.0)
        self._set_or_fill("size", start, end, attrs.pop("size", size))
        self._fill("age", start, end, 0.0)
        life = attrs.pop("lifetime", math.inf)
        self._set_or_fill("lifetime", start, end, life)
        self._set_or_fill("color", start, end, attrs.pop("color", self.default_color))
        for name, value in self._defaults.items():
            if name not in F3_BUILTIN + F1_BUILTIN + I1_BUILTIN and name not in attrs:
                self._fill(name, start, end, value)
        for name, value in attrs.items():
            self._set_or_fill(name, start, end, value)
        _fill_ids(self.i1, start, end, self._next_id)
        self._next_id += k
        self.n = end
        if np.any(np.isfinite(np.asarray(life, np.float64))):
            self.may_die = True
        self.touch()
        return slice(start, end)

    def _set_or_fill(self, name: str, start: int, end: int, value) -> None:
        a = self.attrs[name]
        arr = np.asarray(value)
        if arr.ndim == 0 or (a.dim > 1 and arr.ndim == 1 and arr.shape[0] == a.dim):
            self._fill(name, start, end, value if arr.ndim else float(arr) if a.group != "i1" else int(arr))
        else:
            if arr.shape[0] != end - start:
                raise ParamError(f"swarm {self.name!r}: {name} has {arr.shape[0]} values for "
                                 f"{end - start} agents")
            self._write(name, start, arr)

    def add_block(self, origin=(0.0, 0.0, 0.0), size=1.0, spacing: float = 0.1, velocity=(0.0, 0.0, 0.0),
                  *, jitter: float = 0.0, seed: int = 0, mass=None, **attrs) -> slice:
        """Add a box lattice: corner ``origin``, edge lengths ``size`` (a number or 3),
        agents ``spacing`` apart, starting half a spacing inside the box
        (the ISO report's drops: CubeLength 2, GridSpace 3 gives 6x6x6 agents).
        """
        origin = np.asarray(origin, np.float64).reshape(3)
        size = np.broadcast_to(np.asarray(size, np.float64), (3,))
        if spacing <= 0:
            raise ParamError(f"add_block: spacing = {spacing} must be > 0")
        counts = np.maximum(np.floor(size / spacing + 1e-6).astype(int), 1)
        axes = [origin[d] + spacing * (0.5 + np.arange(counts[d])) for d in range(3)]
        grid = np.stack(np.meshgrid(*axes, indexing="ij"), -1).reshape(-1, 3)
        if jitter:
            grid = grid + np.random.default_rng(seed).uniform(-jitter, jitter, grid.shape) * spacing
        return self.add_points(grid, velocity, mass=mass, spacing=spacing, **attrs)

    def add_sphere(self, center=(0.0, 0.0, 0.0), radius=0.5, spacing: float = 0.1, velocity=(0.0, 0.0, 0.0),
                   *, mass=None, **attrs) -> slice:
        """Add the lattice points of spacing ``spacing`` inside a ball."""
        c = np.asarray(center, np.float64).reshape(3)
        m = int(np.ceil(radius / spacing))
        ax = spacing * np.arange(-m, m + 1)
        g = np.stack(np.meshgrid(ax, ax, ax, indexing="ij"), -1).reshape(-1, 3)
        g = g[np.linalg.norm(g, axis=1) <= radius + 1e-9] + c
        return self.add_points(g, velocity, mass=mass, spacing=spacing, **attrs)

    def behave(self, *behaviors: "Behavior") -> "Swarm":
        """Append behaviors to this swarm's stack (run in order every step)."""
        for b in behaviors:
            self.behaviors.add(b)
        return self

    # -- reading and writing state from Python --------------------------------
    def numpy_range(self, name: str, start: int, end: int) -> np.ndarray:
        a = self.attrs.get(name)
        if a is None:
            raise ParamError(f"swarm {self.name!r} has no parameter {name!r}; {did_you_mean(name, self.attrs)}")
        arr = getattr(self, a.group).to_numpy()
        if a.group == "f3":
            return arr[a.row, start:end].copy()
        out = arr[a.row:a.row + a.dim, start:end].T.copy()
        return out[:, 0] if a.dim == 1 else out

    def reference_density(self) -> float:
        """The rest density displays compare with (the ``density`` shader's default): that
        of the first active behavior declaring a ``rest_density`` (the fluid's rho0), else the
        swarm's own :attr:`rest_density` (the one block-created agents' masses come from)."""
        for b in self.behaviors.active():
            v = b.param_values().get("rest_density")
            if isinstance(v, (int, float)) and not isinstance(v, bool) and v > 0:
                return float(v)
        return self.rest_density

    def get(self, name: str) -> np.ndarray:
        """Parameter ``name`` of the alive agents as a numpy array ((n,), (n, 3) or (n, dim))."""
        return self.numpy_range(name, 0, self.n)

    def set(self, name: str, values) -> None:
        """Overwrite parameter ``name`` of all alive agents (array of n rows, or one value).

        Changing what the dynamics read (position, velocity, mass, lifetime, ...) re-evaluates
        the forces before the next step; changing what only drawing reads (color, size) does not."""
        self._set_or_fill(name, 0, self.n, values)
        if name in ("color", "size"):
            self.version += 1
        else:
            self.touch()

    @property
    def positions(self) -> np.ndarray:
        return self.get("pos")

    @property
    def velocities(self) -> np.ndarray:
        return self.get("vel")

    def state(self, names: Iterable[str] | None = None) -> dict[str, np.ndarray]:
        """A dict of numpy arrays of the alive agents (all parameters by default)."""
        names = list(names) if names is not None else list(self.attrs)
        cache = {g: getattr(self, g).to_numpy() for g in ("f3", "f1", "i1")}
        out = {}
        for nm in names:
            a = self.attrs[nm]
            arr = cache[a.group]
            if a.group == "f3":
                out[nm] = arr[a.row, : self.n].copy()
            else:
                v = arr[a.row:a.row + a.dim, : self.n].T.copy()
                out[nm] = v[:, 0] if a.dim == 1 else v
        return out

    def clear(self) -> None:
        """Remove every agent."""
        self.n = 0
        self.touch()

    def kill(self, mask) -> None:
        """Remove the agents where ``mask`` (length n) is true, at the next step."""
        mask = np.asarray(mask, bool).reshape(-1)
        if len(mask) != self.n:
            raise ParamError(f"swarm {self.name!r}: kill mask has {len(mask)} entries for {self.n} agents")
        life = self.get("lifetime")
        life[mask] = -1.0
        self._write("lifetime", 0, life)
        self.may_die = True
        self.touch()

    def touch(self) -> None:
        """Mark the swarm changed from Python (re-bin, re-prime accelerations)."""
        self.version += 1
        if self.stage is not None:
            self.stage.mark_dirty()

    def median_mass(self) -> float:
        """The median agent mass (cached until agents are added or changed from Python)."""
        key = (self.version, self._next_id)
        if getattr(self, "_mass_key", None) != key:
            self._median_mass = float(np.median(self.get("mass"))) if self.n else 0.0
            self._mass_key = key
        return self._median_mass

    def kinetic_energy(self) -> float:
        v = self.get("vel").astype(np.float64)
        m = self.get("mass").astype(np.float64)
        return float(0.5 * np.sum(m * np.sum(v * v, axis=1)))

    def __len__(self) -> int:
        return self.n

    def __repr__(self) -> str:
        return f"Swarm({self.name!r}, n={self.n}, capacity={self.capacity}, behaviors={self.behaviors.names()})"
