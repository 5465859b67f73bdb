"""Grid space: binning swarms by position, and neighbour iteration (ISO's space and neighbor group).

Every step :meth:`GridSpace.bin` sorts each swarm of the space by grid cell with
a counting sort:

1. the grid: a fixed box (``bounds``), or the bounding box of the swarms this
   step (``bounds=None``), cut in cubic cells of at least ``cell_size``
   (enlarged if more than ``max_cells`` cells would be needed);
2. cell index per agent (positions outside the grid are clamped into the
   border cells, NaN into cell 0 -- clamping is 1-Lipschitz, so agents closer
   than one cell stay in neighbouring cells and the search stays exact);
3. counts per cell and an exclusive prefix scan (on the CPU a serial scan in
   the kernel; ``ti.algorithms.PrefixSumExecutor`` does not run there);
4. a scatter that moves every parameter of every agent to its cell's slot,
   so agents of a cell are contiguous and a row of 2R+1 cells along x is one
   contiguous index range. Dead agents go to an extra last bin and are dropped.

The sort is stable and deterministic: the same input gives the same order
and therefore bit-identical sums, which the symmetry tests rely on.

Neighbour iteration is a pattern of three ``ti.func`` (:func:`cell_coord`,
:func:`reach`, :func:`row_range`) that every behavior uses with its own radius::

    g = load_grid(grid)
    c = cell_coord(xi, g)
    R = reach(radius, g)
    for dz, dy in ti.ndrange((-R, R + 1), (-R, R + 1)):
        b, e = row_range(cell_start, g, c, dy, dz, R)
        for j in range(b, e):
            ...   # test |x_i - x_j| < radius, accumulate

On the CPU the heavy passes (the fluid's density and forces, the flock's
steering) go a cell at a time instead (:data:`BY_CELL`): the first agent of a
cell (:func:`cell_group`) takes all its agents, which share one set of nine
rows (:func:`cell_rows`), in chunks of :data:`LANES` agents that test each
candidate together in one vector (:func:`chunk_lanes`).

Several swarms can share a space (fluid with boundary particles, a flock with
a fluid): they are binned on the same grid, each with its own cell ranges.
"""

from typing import TYPE_CHECKING

import numpy as np
import taichi as ti

from . import backend
from .backend import REDUCE_BLOCK
from .errors import ParamError
from .swarm import ND1, ND3, NDI, IDX, POS, AGE, LIFETIME
from .launch import cached

if TYPE_CHECKING:
    from .swarm import Swarm

vec3 = ti.math.vec3
ivec3 = ti.math.ivec3

#: grid as stored on the device: origin xyz, cell, 1/cell, dims xyz (as floats), n cells, x subdivision
GRID_LEN = 10
GridND = ti.types.ndarray(dtype=ti.f32, ndim=1)
#: cells are ``cell / xsub`` long in x and ``cell`` in y and z: a row of cells (contiguous in
#: memory) is cut finer where it costs nothing, so a search visits fewer candidates
Grid = ti.types.struct(origin=vec3, cell=ti.f32, inv_cell=ti.f32, dims=ivec3, ncells=ti.i32, xsub=ti.i32,
                       inv_cell_x=ti.f32)


@ti.func
def load_grid(grid: ti.template()) -> Grid:
    xsub = ti.cast(grid[9], ti.i32)
    return Grid(origin=vec3(grid[0], grid[1], grid[2]), cell=grid[3], inv_cell=grid[4],
                dims=ivec3(ti.cast(grid[5], ti.i32), ti.cast(grid[6], ti.i32), ti.cast(grid[7], ti.i32)),
                ncells=ti.cast(grid[8], ti.i32), xsub=xsub, inv_cell_x=grid[4] * xsub)


@ti.func
def cell_coord(x: vec3, g: ti.template()) -> ivec3:
    """Cell of position ``x``, clamped into the grid (NaN goes to cell 0)."""
    c = ivec3(0)
    for d in ti.static(range(3)):
        f = (x[d] - g.origin[d]) * (g.inv_cell_x if d == 0 else g.inv_cell)
        k = 0
        if f >= 1.0:  # False for NaN
            k = ti.cast(ti.min(f, 1.0e9), ti.i32)
        c[d] = ti.min(k, g.dims[d] - 1)
    return c


@ti.func
def cell_index(c: ivec3, g: ti.template()) -> ti.i32:
    return c[0] + g.dims[0] * (c[1] + g.dims[1] * c[2])


@ti.func
def reach(radius: ti.f32, g: ti.template()) -> ti.i32:
    """How many cells on each side a search of ``radius`` must visit."""
    return ti.max(1, ti.cast(ti.ceil(radius * g.inv_cell - 1e-6), ti.i32))


@ti.func
def row_range(cell_start: ti.template(), g: ti.template(), c: ivec3, dy: ti.i32, dz: ti.i32, R: ti.i32):
    """Index range [b, e) of the agents in cells (c.x-R .. c.x+R, c.y+dy, c.z+dz)
    (in x, ``R * xsub`` of the finer x cells on each side)."""
    b, e = 0, 0
    y, z = c[1] + dy, c[2] + dz
    if 0 <= y < g.dims[1] and 0 <= z < g.dims[2]:
        x0 = ti.max(c[0] - R * g.xsub, 0)
        x1 = ti.min(c[0] + R * g.xsub, g.dims[0] - 1)
        base = g.dims[0] * (y + g.dims[1] * z)
        b = cell_start[base + x0]
        e = cell_start[base + x1 + 1]
    return b, e


@ti.func
def row_span(cell_start: ti.template(), g: ti.template(), c: ivec3, x: ti.f32, radius: ti.f32, dy: ti.i32,
             dz: ti.i32):
    """Like :func:`row_range`, but only the x cells that ``[x - radius, x + radius]`` touches
    (clamped like :func:`cell_coord`, so the search stays exact outside the grid)."""
    b, e = 0, 0
    y, z = c[1] + dy, c[2] + dz
    if 0 <= y < g.dims[1] and 0 <= z < g.dims[2]:
        f0 = (x - radius - g.origin[0]) * g.inv_cell_x
        f1 = (x + radius - g.origin[0]) * g.inv_cell_x
        x0 = ti.cast(ti.min(ti.max(f0, 0.0), 1.0e9), ti.i32)
        x1 = ti.cast(ti.min(ti.max(f1, 0.0), 1.0e9), ti.i32)
        x0 = ti.min(x0, g.dims[0] - 1)
        x1 = ti.min(x1, g.dims[0] - 1)
        base = g.dims[0] * (y + g.dims[1] * z)
        b = cell_start[base + x0]
        e = cell_start[base + x1 + 1]
    return b, e


@ti.func
def cell_span(g: ti.template(), c: ivec3, radius: ti.f32):
    """The finer x cells ``x0 .. x1`` that every agent of cell ``c`` must search within
    ``radius`` (as many on each side as ``radius`` spans; clamped to the grid, whose border
    cells hold the agents outside). With :func:`span_range`, when ``reach(radius, g) == 1``,
    the agents of a cell share one set of nine row ranges: the density pass on the CPU,
    grouped so, took 22% less time single-threaded at 7k agents."""
    m = ti.max(1, ti.cast(ti.ceil(radius * g.inv_cell_x - 1e-6), ti.i32))
    return ti.max(c[0] - m, 0), ti.min(c[0] + m, g.dims[0] - 1)


@ti.func
def span_range(cell_start: ti.template(), g: ti.template(), c: ivec3, x0: ti.i32, x1: ti.i32, dy: ti.i32,
               dz: ti.i32):
    """Index range [b, e) of the agents in cells (x0 .. x1, c.y+dy, c.z+dz)."""
    b, e = 0, 0
    y, z = c[1] + dy, c[2] + dz
    if 0 <= y < g.dims[1] and 0 <= z < g.dims[2]:
        base = g.dims[0] * (y + g.dims[1] * z)
        b = cell_start[base + x0]
        e = cell_start[base + x1 + 1]
    return b, e


#: agents per chunk of the cell-grouped passes: the lanes of one 128-bit vector register
LANES = 4
vecL = ti.types.vector(LANES, ti.f32)
#: whether behaviors run their neighbour passes grouped by cell (see :func:`cell_rows`):
#: None = on the CPU only (on a GPU one thread per agent keeps the warps even); tests set it
BY_CELL = None


def grouped_by_cell() -> bool:
    """Whether this run's neighbour passes go a cell at a time (:data:`BY_CELL`)."""
    return backend.on_cpu() if BY_CELL is None else bool(BY_CELL)


@ti.func
def cell_group(cell_start: ti.template(), g: ti.template(), i: ti.i32, x: vec3):
    """The cell of agent ``i`` (at ``x``) and, if ``i`` is the first agent of it, the end of
    the cell's agents; otherwise ``i`` (nothing to do). A pass grouped by cell lets the first
    agent of each cell do them all."""
    c = cell_coord(x, g)
    ci = cell_index(c, g)
    last = i
    if cell_start[ci] == i:
        last = cell_start[ci + 1]
    return c, last


@ti.func
def cell_rows(cell_start: ti.template(), g: ti.template(), c: ivec3, radius: ti.f32):
    """The nine row ranges that every agent of cell ``c`` searches within ``radius`` (dz outer,
    dy inner, as the ``row_range`` pattern visits them), when ``reach(radius, g) == 1``: the
    agents of a cell share them, so a pass can take a cell's agents together, in chunks of
    :data:`LANES` that test each candidate in one vector (:func:`chunk_lanes`)."""
    x0, x1 = cell_span(g, c, radius)
    B = ti.Vector([0] * 9, ti.i32)
    E = ti.Vector([0] * 9, ti.i32)
    for r in ti.static(range(9)):
        B[r], E[r] = span_range(cell_start, g, c, x0, x1, r % 3 - 1, r // 3 - 1)
    return B, E


@ti.func
def chunk_lanes(base: ti.i32, last: ti.i32, f3: ti.template(), row: ti.template(), far: ti.f32):
    """Row ``row`` (a vec3) of the agents ``base .. base+LANES-1`` (those before ``last``), one
    vector per component; missing lanes get ``far``."""
    X, Y, Z = vecL(far), vecL(far), vecL(far)
    for l in ti.static(range(LANES)):
        if base + l < last:
            p = f3[row, base + l]
            X[l], Y[l], Z[l] = p[0], p[1], p[2]
    return X, Y, Z


# -- binning kernels ----------------------------------------------------------
@cached
@ti.kernel
def _bbox(f3: ND3, n: ti.i32, bbox: GridND, reset: ti.i32, serial: ti.template()):
    if reset:
        for d in ti.static(range(3)):
            bbox[d] = 3.0e38
            bbox[3 + d] = -3.0e38
    ti.loop_config(serialize=serial)
    for blk in range((n + REDUCE_BLOCK - 1) // REDUCE_BLOCK):  # one atomic per block, not per agent
        lo = vec3(3.0e38)
        hi = vec3(-3.0e38)
        for i in range(blk * REDUCE_BLOCK, ti.min(n, (blk + 1) * REDUCE_BLOCK)):
            x = f3[POS, i]
            for d in ti.static(range(3)):
                if x[d] == x[d]:  # skip NaN
                    lo[d] = ti.min(lo[d], x[d])
                    hi[d] = ti.max(hi[d], x[d])
        for d in ti.static(range(3)):
            ti.atomic_min(bbox[d], lo[d])
            ti.atomic_max(bbox[3 + d], hi[d])


@cached
@ti.kernel
def _grid_from_box(bbox: GridND, grid: GridND, cell: ti.f32, lx: ti.f32, ly: ti.f32, lz: ti.f32,
                   hx: ti.f32, hy: ti.f32, hz: ti.f32, use_bbox: ti.i32, max_cells: ti.i32, xsub: ti.i32):
    ti.loop_config(serialize=True)
    for _ in range(1):
        a, b = vec3(lx, ly, lz), vec3(hx, hy, hz)
        if use_bbox:
            for d in ti.static(range(3)):
                if bbox[d] <= bbox[3 + d]:
                    a[d] = ti.max(bbox[d], a[d])
                    b[d] = ti.min(bbox[3 + d], b[d])
                else:  # no agents at all: one cell
                    a[d] = 0.0
                    b[d] = 0.0
                if b[d] < a[d]:
                    b[d] = a[d]
        h = cell
        dims = ivec3(1)
        for _it in range(64):
            for d in ti.static(range(3)):
                sub = xsub if d == 0 else 1
                dims[d] = ti.cast(ti.min(ti.floor((b[d] - a[d]) / h * sub), 1.0e8), ti.i32) + 1
            tot = ti.cast(dims[0], ti.f64) * dims[1] * dims[2]
            if tot <= max_cells:
                break
            h *= ti.cast(ti.max(1.01, ti.pow(tot / max_cells, 1.0 / 3.0)), ti.f32)
        for d in ti.static(range(3)):
            grid[d] = a[d]
            grid[5 + d] = ti.cast(dims[d], ti.f32)
        grid[3] = h
        grid[4] = 1.0 / h
        grid[8] = ti.cast(dims[0] * dims[1] * dims[2], ti.f32)
        grid[9] = ti.cast(xsub, ti.f32)


@ti.func
def _agent_cell(f3: ti.template(), f1: ti.template(), i: ti.i32, g: ti.template()) -> ti.i32:
    cid = g.ncells  # the dead bin
    if f1[AGE, i] < f1[LIFETIME, i]:
        cid = cell_index(cell_coord(f3[POS, i], g), g)
    return cid


@cached
@ti.kernel
def _count_serial(f3: ND3, f1: ND1, n: ti.i32, grid: GridND, cell_of: IDX, rank: IDX,
                  cell_start: IDX) -> ti.i32:
    """Stable counting sort on one thread: rank = order of arrival within the cell.
    Returns the number of alive agents (the start of the dead bin)."""
    g = load_grid(grid)
    _count_into(f3, f1, n, g, cell_of, rank, cell_start)
    return cell_start[g.ncells]


@ti.func
def _count_into(f3: ti.template(), f1: ti.template(), n: ti.i32, g: ti.template(), cell_of: ti.template(),
                rank: ti.template(), cell_start: ti.template()):
    ti.loop_config(serialize=True)
    for c in range(g.ncells + 2):
        cell_start[c] = 0
    ti.loop_config(serialize=True)
    for i in range(n):
        cid = _agent_cell(f3, f1, i, g)
        cell_of[i] = cid
        rank[i] = cell_start[cid]
        cell_start[cid] += 1
    ti.loop_config(serialize=True)
    for _ in range(1):
        acc = 0
        for c in range(g.ncells + 2):
            k = cell_start[c]
            cell_start[c] = acc
            acc += k


@cached
@ti.kernel
def _count_parallel(f3: ND3, f1: ND1, n: ti.i32, grid: GridND, cell_of: IDX, rank: IDX, cell_start: IDX,
                    block_sum: IDX) -> ti.i32:
    """Counting with atomics and a two-level scan (GPU path; also correct on the CPU)."""
    g = load_grid(grid)
    nc = g.ncells + 2
    for c in range(nc):
        cell_start[c] = 0
    for i in range(n):
        cid = _agent_cell(f3, f1, i, g)
        cell_of[i] = cid
        rank[i] = ti.atomic_add(cell_start[cid], 1)
    nb = (nc + 1023) // 1024
    for blk in range(nb):
        acc = 0
        for t in range(blk * 1024, ti.min(nc, blk * 1024 + 1024)):
            k = cell_start[t]
            cell_start[t] = acc
            acc += k
        block_sum[blk] = acc
    ti.loop_config(serialize=True)
    for _ in range(1):
        acc = 0
        for blk in range(nb):
            k = block_sum[blk]
            block_sum[blk] = acc
            acc += k
    for t in range(nc):
        cell_start[t] += block_sum[t // 1024]
    return cell_start[g.ncells]


@ti.func
def _move_agents(f3: ti.template(), f1: ti.template(), i1: ti.template(), d3: ti.template(), d1: ti.template(),
                 di: ti.template(), n: ti.i32, g: ti.template(), cell_of: ti.template(), rank: ti.template(),
                 cell_start: ti.template(), serial: ti.template()):
    ti.loop_config(serialize=serial)
    for i in range(n):
        c = cell_of[i]
        if c < g.ncells:
            k = cell_start[c] + rank[i]
            for r in range(f3.shape[0]):
                d3[r, k] = f3[r, i]
            for r in range(f1.shape[0]):
                d1[r, k] = f1[r, i]
            for r in range(i1.shape[0]):
                di[r, k] = i1[r, i]


@cached
@ti.kernel
def _reorder(f3: ND3, f1: ND1, i1: NDI, d3: ND3, d1: ND1, di: NDI, n: ti.i32, grid: GridND,
             cell_of: IDX, rank: IDX, cell_start: IDX, serial: ti.template()):
    g = load_grid(grid)
    _move_agents(f3, f1, i1, d3, d1, di, n, g, cell_of, rank, cell_start, serial)


@cached
@ti.kernel
def _sort_serial(f3: ND3, f1: ND1, i1: NDI, d3: ND3, d1: ND1, di: NDI, n: ti.i32, grid: GridND,
                 cell_of: IDX, rank: IDX, cell_start: IDX) -> ti.i32:
    """The whole counting sort in one launch (small swarms on the CPU: every launch costs ~80 us)."""
    g = load_grid(grid)
    _count_into(f3, f1, n, g, cell_of, rank, cell_start)
    _move_agents(f3, f1, i1, d3, d1, di, n, g, cell_of, rank, cell_start, True)
    return cell_start[g.ncells]


@cached
@ti.kernel
def _sort_cells_by_id(i1: NDI, f3: ND3, f1: ND1, cell_start: IDX, grid: GridND):
    """Parallel path only: make the within-cell order deterministic (insertion sort by id)."""
    g = load_grid(grid)
    for c in range(g.ncells):
        b, e = cell_start[c], cell_start[c + 1]
        for k in range(b + 1, e):
            m = k
            while m > b and i1[0, m - 1] > i1[0, m]:
                for r in range(f3.shape[0]):
                    t3 = f3[r, m - 1]
                    f3[r, m - 1] = f3[r, m]
                    f3[r, m] = t3
                for r in range(f1.shape[0]):
                    t1 = f1[r, m - 1]
                    f1[r, m - 1] = f1[r, m]
                    f1[r, m] = t1
                for r in range(i1.shape[0]):
                    ti_ = i1[r, m - 1]
                    i1[r, m - 1] = i1[r, m]
                    i1[r, m] = ti_
                m -= 1


class _Binning:
    """Per-swarm arrays of a space."""

    def __init__(self, swarm: "Swarm", max_cells: int):
        cap = self.capacity = swarm.capacity
        self.cell_of = ti.ndarray(ti.i32, cap)
        self.rank = ti.ndarray(ti.i32, cap)
        self.cell_start = ti.ndarray(ti.i32, max_cells + 2)
        self.block_sum = ti.ndarray(ti.i32, (max_cells + 2 + 1023) // 1024 + 1)
        self.version = -1     # swarm.version at the last binning (static swarms)
        self.grid_key = None  # grid of the last binning (static swarms)


class GridSpace:
    """A uniform grid binning one or more swarms.

    Args:
        cell_size: edge of a cell; by default the largest radius that the
            behaviors of its swarms ask for (:meth:`need`).
        bounds: ``(lo, hi)`` corners of a fixed grid, or None to fit the grid to
            the swarms' bounding box every step.
        max_cells: cap on the number of cells (the cell size grows beyond it).
        name: for messages.
        cells_per_radius: cells across the largest search radius (1: 3x3x3 cells are
            searched; 2: 5x5x5 smaller cells, fewer candidates, more rows).
        x_subdivision: cells are this many times shorter in x, the axis along which a row
            of cells is one contiguous index range: a search then visits fewer candidates
            for the same number of rows.
    """

    def __init__(self, cell_size: float | None = None, bounds=None, max_cells: int = 1 << 21,
                 name: str = "space", cells_per_radius: int = 1, x_subdivision: int = 2):
        backend.ensure()
        self.name = name
        self.cells_per_radius = int(cells_per_radius)
        self.x_subdivision = int(x_subdivision)
        self.cell_size = float(cell_size) if cell_size else 0.0
        self._explicit_cell = bool(cell_size)
        self.bounds = None
        if bounds is not None:
            self.set_bounds(*bounds)
        self.max_cells = int(max_cells)
        self.swarms: list["Swarm"] = []
        self.bins: dict[str, _Binning] = {}
        self.grid = ti.ndarray(ti.f32, GRID_LEN)
        self._bbox = ti.ndarray(ti.f32, 6)
        self._radii: dict[str, float] = {}
        self.serial = backend.on_cpu()
        self._grid_key = None

    # -- set-up --------------------------------------------------------------
    def set_bounds(self, lo, hi) -> None:
        lo = tuple(float(v) for v in lo)
        hi = tuple(float(v) for v in hi)
        if any(h <= l for l, h in zip(lo, hi)):
            raise ParamError(f"space {self.name!r}: bounds {lo}..{hi} must have hi > lo on every axis")
        self.bounds = (lo, hi)

    def add(self, swarm: "Swarm") -> "GridSpace":
        """Bin ``swarm`` in this space (a swarm lives in one space)."""
        if swarm.space is self:
            return self
        if swarm.space is not None:
            raise ParamError(f"swarm {swarm.name!r} is already in space {swarm.space.name!r}")
        swarm.space = self
        self.swarms.append(swarm)
        self.bins[swarm.name] = _Binning(swarm, self.max_cells)
        return self

    def remove(self, swarm: "Swarm") -> None:
        if swarm.space is self:
            self.swarms.remove(swarm)
            del self.bins[swarm.name]
            swarm.space = None

    def set_cell_size(self, cell_size: float) -> None:
        """Fix the cell edge (instead of the largest radius the behaviors ask for)."""
        self.cell_size = float(cell_size)
        self._explicit_cell = True

    def _binning(self, swarm: "Swarm") -> _Binning:
        """The swarm's binning arrays, made anew when it grew (:meth:`Swarm.grow`)."""
        b = self.bins[swarm.name]
        if b.capacity != swarm.capacity:
            b = self.bins[swarm.name] = _Binning(swarm, self.max_cells)
        return b

    def need(self, key: str, radius: float | None) -> None:
        """Record that a behavior (``key``) searches neighbours within ``radius``."""
        if radius is None or radius <= 0:
            self._radii.pop(key, None)
        else:
            self._radii[key] = float(radius)

    def effective_cell(self) -> float:
        if self._explicit_cell:
            return self.cell_size
        if self._radii:
            return max(self._radii.values()) / self.cells_per_radius
        if self.bounds is not None:
            lo, hi = self.bounds
            return max(hi[d] - lo[d] for d in range(3)) / 16.0
        return 1.0

    def cell_start(self, swarm: "Swarm"):
        return self.bins[swarm.name].cell_start

    # -- binning -------------------------------------------------------------
    def bin(self) -> None:
        """Sort every swarm of the space by cell (see the module docstring)."""
        if not self.swarms:
            return
        cell = self.effective_cell()
        if self.bounds is not None:
            key = (cell, self.bounds, self.x_subdivision)
            if key != self._grid_key:
                lo, hi = self.bounds
                _grid_from_box(self._bbox, self.grid, cell, *lo, *hi, 0, self.max_cells, self.x_subdivision)
                self._grid_key = key
            grid_changed = False
        else:
            for k, s in enumerate(self.swarms):
                _bbox(s.f3, s.n, self._bbox, 1 if k == 0 else 0, backend.serial(s.n))
            big = 1.0e30
            _grid_from_box(self._bbox, self.grid, cell, -big, -big, -big, big, big, big, 1, self.max_cells,
                           self.x_subdivision)
            self._grid_key = None
            grid_changed = True
        for s in self.swarms:
            b = self._binning(s)
            if s.static and not grid_changed and b.version == s.version and b.grid_key == self._grid_key:
                continue
            self._sort(s, b)
            b.version = s.version
            b.grid_key = self._grid_key

    def bin_swarm(self, swarm: "Swarm") -> None:
        """Bin one swarm on the current grid (swarms made mid-step: mirror particles)."""
        self._sort(swarm, self._binning(swarm))

    def _sort(self, s: "Swarm", b: _Binning) -> None:
        if self.serial and backend.serial(s.n):
            alive = _sort_serial(s.f3, s.f1, s.i1, s.f3b, s.f1b, s.i1b, s.n, self.grid, b.cell_of, b.rank,
                                 b.cell_start)
        else:
            if self.serial:
                alive = _count_serial(s.f3, s.f1, s.n, self.grid, b.cell_of, b.rank, b.cell_start)
            else:
                alive = _count_parallel(s.f3, s.f1, s.n, self.grid, b.cell_of, b.rank, b.cell_start,
                                        b.block_sum)
            _reorder(s.f3, s.f1, s.i1, s.f3b, s.f1b, s.i1b, s.n, self.grid, b.cell_of, b.rank, b.cell_start,
                     backend.serial(s.n))
        s.swap_buffers()
        if not self.serial:
            _sort_cells_by_id(s.i1, s.f3, s.f1, b.cell_start, self.grid)
        s.resize(int(alive))

    def grid_info(self) -> dict:
        g = self.grid.to_numpy()
        return {"origin": tuple(float(v) for v in g[:3]), "cell": float(g[3]),
                "dims": tuple(int(v) for v in g[5:8]), "ncells": int(g[8]), "x_subdivision": int(g[9])}

    # -- neighbour lists (inspection, tests, python-side behaviors) -----------
    def neighbor_lists(self, swarm: "Swarm", radius: float, other: "Swarm | None" = None,
                       include_self: bool = False):
        """CSR neighbour lists: for every agent i of ``swarm``, the indices j of
        ``other`` (default: the same swarm) with |x_i - x_j| < radius.

        Returns ``(offsets, indices)`` numpy arrays; call after :meth:`bin`.
        """
        other = other or swarm
        n = swarm.n
        counts = ti.ndarray(ti.i32, max(n, 1))
        cs = self.bins[other.name].cell_start
        same = 1 if (other is swarm and not include_self) else 0
        _neighbor_count(swarm.f3, other.f3, other.n, cs, self.grid, radius, counts, n, same)
        cnt = counts.to_numpy()[:n]
        offsets = np.zeros(n + 1, np.int64)
        np.cumsum(cnt, out=offsets[1:])
        total = int(offsets[-1])
        idx = ti.ndarray(ti.i32, max(total, 1))
        off_nd = ti.ndarray(ti.i32, n + 1)
        off_nd.from_numpy(offsets.astype(np.int32))
        _neighbor_fill(swarm.f3, other.f3, other.n, cs, self.grid, radius, off_nd, idx, n, same)
        return offsets, idx.to_numpy()[:total]


@cached
@ti.kernel
def _neighbor_count(fa: ND3, fb: ND3, nb: ti.i32, cs: IDX, grid: GridND, radius: ti.f32, counts: IDX,
                    n: ti.i32, same: ti.i32):
    g = load_grid(grid)
    r2 = radius * radius
    for i in range(n):
        xi = fa[POS, i]
        c = cell_coord(xi, g)
        R = reach(radius, g)
        k = 0
        for dz, dy in ti.ndrange((-R, R + 1), (-R, R + 1)):
            b, e = row_range(cs, g, c, dy, dz, R)
            for j in range(b, e):
                d = xi - fb[POS, j]
                if d.dot(d) < r2 and not (same and j == i):
                    k += 1
        counts[i] = k


@cached
@ti.kernel
def _neighbor_fill(fa: ND3, fb: ND3, nb: ti.i32, cs: IDX, grid: GridND, radius: ti.f32, offsets: IDX,
                   out: IDX, n: ti.i32, same: ti.i32):
    g = load_grid(grid)
    r2 = radius * radius
    for i in range(n):
        xi = fa[POS, i]
        c = cell_coord(xi, g)
        R = reach(radius, g)
        k = offsets[i]
        for dz, dy in ti.ndrange((-R, R + 1), (-R, R + 1)):
            b, e = row_range(cs, g, c, dy, dz, R)
            for j in range(b, e):
                d = xi - fb[POS, j]
                if d.dot(d) < r2 and not (same and j == i):
                    out[k] = j
                    k += 1

