"""Per-swarm figures for OSC and MIDI out: one reduction pass over the swarm per frame.

=================  ======  =====================================================
figure             values  what
=================  ======  =====================================================
``count``          1 int   alive agents
``centroid``       3       mean position
``spread``         1       RMS distance of the agents from the centroid
``mean_speed``     1       mean \\|v\\|
``max_speed``      1       largest \\|v\\|
``kinetic_energy`` 1       sum of m \\|v\\|^2 / 2
``density``        1       mean density (fluids)
``pressure``       1       mean pressure (fluids)
``births``         1 int   agents created since the previous frame (emitters, add_points)
``contacts``       1 int   agents that came within ``contact`` of a container or collider wall
                           since the previous frame (not sent by default: it reads every
                           agent's position and id back and evaluates the distance field)
``positions``      3 N     positions of a sample of N agents (``sample = N``): the N
                           alive agents with the smallest ids (the oldest), in id order
``velocities``     3 N     their velocities
=================  ======  =====================================================

The sums run in one Taichi kernel, per block of agents in registers (f32, positions
taken relative to the previous frame's centroid so that the spread does not cancel
away), then the few block sums are added in float64 with numpy.
"""


import math

import numpy as np
import taichi as ti

from ..backend import REDUCE_BLOCK, serial
from ..launch import cached
from ..swarm import DENSITY, MASS, POS, PRESSURE, VEL, ND1, ND3

FIGURES = ("count", "centroid", "spread", "mean_speed", "max_speed", "kinetic_energy", "density",
           "pressure", "births", "contacts", "positions", "velocities")
#: what is sent when a preset names no figures (density and pressure only for fluids)
DEFAULT = ("count", "centroid", "spread", "mean_speed", "max_speed", "kinetic_energy", "births")
FLUID_DEFAULT = ("density", "pressure")
SAMPLED = ("positions", "velocities")
#: the number of values of each figure (vectors for centroid; the sampled ones: 3 per agent)
WIDTH = {"centroid": 3}

_NSUM = 10   # sx sy sz s|p|^2 s|v| max|v|^2 s m|v|^2 s rho s p (count per block: implied)


@cached
@ti.kernel
def _block_sums(f3: ND3, f1: ND1, n: ti.i32, cx: ti.f32, cy: ti.f32, cz: ti.f32,
                out: ti.types.ndarray(dtype=ti.f32, ndim=2), serial: ti.template()):
    ti.loop_config(serialize=serial)
    for blk in range((n + REDUCE_BLOCK - 1) // REDUCE_BLOCK):
        c = ti.math.vec3(cx, cy, cz)
        sp = ti.math.vec3(0.0)
        sp2, sv, vm2, ke, rho, pr = 0.0, 0.0, 0.0, 0.0, 0.0, 0.0
        for i in range(blk * REDUCE_BLOCK, ti.min(n, (blk + 1) * REDUCE_BLOCK)):
            d = f3[POS, i] - c
            v = f3[VEL, i]
            v2 = v.dot(v)
            sp += d
            sp2 += d.dot(d)
            sv += ti.sqrt(v2)
            vm2 = ti.max(vm2, v2)
            ke += f1[MASS, i] * v2
            rho += f1[DENSITY, i]
            pr += f1[PRESSURE, i]
        out[blk, 0] = sp[0]
        out[blk, 1] = sp[1]
        out[blk, 2] = sp[2]
        out[blk, 3] = sp2
        out[blk, 4] = sv
        out[blk, 5] = vm2
        out[blk, 6] = ke
        out[blk, 7] = rho
        out[blk, 8] = pr


class SwarmFigures:
    """Computes the figures of one swarm, frame after frame."""

    def __init__(self, swarm, boundaries=None, contact: float | None = None):
        self.swarm = swarm
        self.boundaries = boundaries if boundaries is not None and len(boundaries) else None
        self.contact = contact
        self._touching = np.zeros(0, np.int64)
        self._out = None
        self._center = (0.0, 0.0, 0.0)
        self._ids = swarm.next_id

    def _buffer(self, nblk: int):
        if self._out is None or self._out.shape[0] < nblk:
            self._out = ti.ndarray(ti.f32, (max(nblk, 1), _NSUM))
        return self._out

    def compute(self, names) -> dict[str, tuple]:
        """``{figure: values}`` for ``names`` (each a tuple of numbers)."""
        s = self.swarm
        n = s.n
        res: dict[str, tuple] = {}
        births = s.next_id - self._ids
        self._ids = s.next_id
        need_sums = any(f not in ("count", "births", "contacts") + SAMPLED for f in names)
        if need_sums and n > 0:
            nblk = (n + REDUCE_BLOCK - 1) // REDUCE_BLOCK
            out = self._buffer(nblk)
            cx, cy, cz = self._center
            _block_sums(s.f3, s.f1, n, cx, cy, cz, out, serial(n))
            blocks = out.to_numpy()[:nblk].astype(np.float64)
            t = blocks.sum(axis=0)
            t[5] = blocks[:, 5].max()  # a max, not a sum
            mean_d = t[:3] / n
            centroid = (cx + mean_d[0], cy + mean_d[1], cz + mean_d[2])
            spread = math.sqrt(max(0.0, t[3] / n - float(mean_d @ mean_d)))
            if all(math.isfinite(c) for c in centroid):
                self._center = centroid
            sums = {"centroid": centroid, "spread": (spread,), "mean_speed": (t[4] / n,),
                    "max_speed": (math.sqrt(max(0.0, t[5])),), "kinetic_energy": (0.5 * t[6],),
                    "density": (t[7] / n,), "pressure": (t[8] / n,)}
        else:
            sums = {"centroid": self._center, "spread": (0.0,), "mean_speed": (0.0,), "max_speed": (0.0,),
                    "kinetic_energy": (0.0,), "density": (0.0,), "pressure": (0.0,)}
        for f in names:
            if f == "count":
                res[f] = (int(n),)
            elif f == "births":
                res[f] = (int(births),)
            elif f == "contacts":
                res[f] = (self.new_contacts(),)
            elif f in SAMPLED:
                continue
            else:
                res[f] = tuple(float(x) for x in sums[f])
        return res

    def contact_distance(self) -> float:
        """``contact``, else the agents' median drawn radius (size), else 0.01 units."""
        if self.contact is not None:
            return float(self.contact)
        size = self.swarm.get("size") if self.swarm.n else np.zeros(0)
        size = size[size > 0]
        return float(np.median(size)) if len(size) else 0.01

    def new_contacts(self) -> int:
        """Agents within the contact distance of a wall now that were not at the previous call."""
        s = self.swarm
        if self.boundaries is None or s.n == 0:
            self._touching = np.zeros(0, np.int64)
            return 0
        st = s.state(["pos", "id"])
        now = np.sort(st["id"][self.boundaries.distance(st["pos"]) < self.contact_distance()].astype(np.int64))
        new = int(np.count_nonzero(~np.isin(now, self._touching, assume_unique=True)))
        self._touching = now
        return new

    def sample(self, k: int) -> dict[str, np.ndarray]:
        """Positions and velocities ((m, 3) float32, m <= k) of the k oldest alive agents."""
        s = self.swarm
        n = s.n
        if n == 0 or k <= 0:
            z = np.zeros((0, 3), np.float32)
            return {"positions": z, "velocities": z, "ids": np.zeros(0, np.int32)}
        ids = s.i1.to_numpy()[0, :n]
        m = min(k, n)
        pick = np.argpartition(ids, m - 1)[:m] if m < n else np.arange(n)
        pick = pick[np.argsort(ids[pick])]
        f3 = s.f3.to_numpy()
        return {"positions": f3[POS, pick].astype(np.float32), "velocities": f3[VEL, pick].astype(np.float32),
                "ids": ids[pick]}


def default_figures(swarm) -> tuple[str, ...]:
    from ..behaviors.fluid import Fluid
    if any(isinstance(b, Fluid) for b in swarm.behaviors):
        return DEFAULT + FLUID_DEFAULT
    return DEFAULT
