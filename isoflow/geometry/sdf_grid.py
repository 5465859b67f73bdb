"""The free-space field sampled on a grid (:class:`SDFGrid`) and the disk cache of mesh grids.

:class:`SDFGrid` is the host twin of what the kernels read through :mod:`.device`
(``values`` and ``sample`` interpolate exactly as ``sdf_value`` / ``sdf_normal`` do).
"""
import os
import tempfile
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..errors import GeometryError
from .shapes import _grid_nodes_x, _points

__all__ = ["SDFGrid", "cache_dir", "MAX_GRID_NODES"]

#: largest SDF grid (nodes) sdf_grid() agrees to build (float32: 256 MiB)
MAX_GRID_NODES = 1 << 26


# -- disk cache --------------------------------------------------------------------------------
def cache_dir() -> Path:
    """Where mesh SDF grids are cached: ``$ISOFLOW_CACHE/sdf`` if the variable is set (it names
    isoflow's cache root), else ``~/.cache/isoflow/sdf``."""
    root = os.environ.get("ISOFLOW_CACHE")
    base = Path(root).expanduser() if root else Path.home() / ".cache" / "isoflow"
    return base / "sdf"


def _atomic_save(path: Path, a: np.ndarray) -> bool:
    """np.save to a temp file in the same folder, then rename over ``path``; False if the
    folder cannot be written (the grid is then just not cached)."""
    tmp = None
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(prefix=path.stem + ".", suffix=".tmp", dir=path.parent)
        with os.fdopen(fd, "wb") as f:
            np.save(f, a, allow_pickle=False)
        os.replace(tmp, path)
        return True
    except OSError:
        if tmp is not None:
            try:
                os.unlink(tmp)
            except OSError:
                pass
        return False


# -- the grid -------------------------------------------------------------------------------------
@dataclass(eq=False)
class SDFGrid:
    """The free-space field ``phi`` sampled at nodes ``origin + cell * (i, j, k)``.

    ``phi`` is float32 (nx, ny, nz) (i along x, C order, as the Taichi field is indexed
    ``sdf[i, j, k]``); ``dims = (nx, ny, nz)`` node counts (each >= 2); the grid box is
    ``[origin, origin + cell * (dims - 1)]``. Section 6.1.1: the distance function and the
    normals are precomputed and interpolated during the simulation.

    Accuracy: for primitives the node values are the exact distance rounded to float32. Between
    nodes the trilinear interpolant reproduces any linear field exactly (flat walls away from
    edges: error 0), is within ``~cell^2 / (8 R)`` of the field of a curved surface of radius
    ``R``, and, being a convex combination of node values of a 1-Lipschitz field, is never off
    by more than ``sqrt(3)/2 * cell``. The larger errors sit on kinks of phi: ridges (the medial
    axis, far from walls) and concave corners. Measured on a jar with three colliders at
    cell 0.1: within one cell of a wall the median error is 0, the 99th percentile 0.13 cell and
    the maximum 0.37 cell (at the jar's floor/wall corners); the worst anywhere 0.56 cell (a ridge).
    For meshes the node values are exact within the band (see :class:`Mesh`).
    """
    phi: np.ndarray
    origin: np.ndarray
    cell: float
    info: dict = field(default_factory=dict)

    def __post_init__(self):
        self.phi = np.ascontiguousarray(self.phi, dtype=np.float32)
        self.origin = np.asarray(self.origin, dtype=np.float64)
        self.cell = float(self.cell)
        if self.phi.ndim != 3 or min(self.phi.shape) < 2:
            raise GeometryError(f"an SDF grid needs at least 2 nodes per axis, got {self.phi.shape}")

    @property
    def dims(self) -> tuple:
        return tuple(int(d) for d in self.phi.shape)

    @property
    def lo(self) -> np.ndarray:
        return self.origin.copy()

    @property
    def hi(self) -> np.ndarray:
        return self.origin + self.cell * (np.asarray(self.dims) - 1)

    def nodes(self) -> np.ndarray:
        """All node positions, (nx * ny * nz, 3) in the C order of ``phi``."""
        return np.concatenate([_grid_nodes_x(self.origin, self.cell, self.dims, i) for i in range(self.dims[0])])

    def values(self, points) -> np.ndarray:
        """phi at the points, exactly as the lead's Taichi kernel computes it (up to float32):
        clamp to the grid box, trilinear on the nodes, and where the clamped value is negative
        subtract the distance from the point to the box (so solid outside the grid keeps
        getting deeper)."""
        x = _points(points)
        dims = np.asarray(self.dims)
        lo, hi = self.origin, self.hi
        xc = np.clip(x, lo, hi)
        f = (xc - lo) / self.cell
        base = np.clip(np.floor(f).astype(np.int64), 0, dims - 2)
        t = f - base
        i, j, k = base[:, 0], base[:, 1], base[:, 2]
        tx, ty, tz = t[:, 0], t[:, 1], t[:, 2]
        g = self.phi
        v = np.zeros(len(x))
        for dx in (0, 1):
            wx = tx if dx else 1.0 - tx
            for dy in (0, 1):
                wy = ty if dy else 1.0 - ty
                for dz in (0, 1):
                    wz = tz if dz else 1.0 - tz
                    v += wx * wy * wz * g[i + dx, j + dy, k + dz]
        out = np.linalg.norm(x - xc, axis=1)
        return np.where(v < 0.0, v - out, v)

    def sample(self, points):
        """``(phi, normal)`` at the points: :meth:`values`, and the unit normal from central
        differences of that interpolant with step ``cell / 2`` (as the kernel's ``sdf_normal``;
        (0, 1, 0) where the difference vanishes). The normal points into the free space."""
        x = _points(points)
        e = 0.5 * self.cell
        g = np.empty_like(x)
        for d in range(3):
            off = np.zeros(3)
            off[d] = e
            g[:, d] = self.values(x + off) - self.values(x - off)
        n = np.linalg.norm(g, axis=1, keepdims=True)
        ok = n[:, 0] > 1e-12
        normal = np.tile([0.0, 1.0, 0.0], (len(x), 1))
        normal[ok] = g[ok] / n[ok]
        return self.values(x), normal

    def inside(self, points, tolerance: float = 0.0) -> np.ndarray:
        return self.values(points) >= -tolerance

    def leaked(self, points, tolerance: float = 0.0) -> int:
        """How many points the grid sees in solid (phi < -tolerance)."""
        return int(np.count_nonzero(self.values(points) < -tolerance))

    def save(self, path) -> None:
        np.savez(path, phi=self.phi, origin=self.origin, cell=np.float64(self.cell))

    @classmethod
    def load(cls, path) -> "SDFGrid":
        try:
            with np.load(path, allow_pickle=False) as z:
                return cls(z["phi"], z["origin"], float(z["cell"]))
        except Exception as e:
            raise GeometryError(f"cannot load SDF grid {str(path)!r}: {type(e).__name__}: {e}") from None

    def __repr__(self) -> str:
        return f"SDFGrid(dims={self.dims}, origin={self.origin.tolist()}, cell={self.cell})"


def _grid_box(lo, hi, cell: float):
    """Node counts and origin of a grid of ``cell`` covering [lo, hi], centred on it."""
    ext = np.maximum(hi - lo, 0.0)
    dims = np.maximum(2, np.ceil(ext / cell - 1e-9).astype(np.int64) + 1)
    origin = 0.5 * (lo + hi) - 0.5 * cell * (dims - 1)
    return origin, tuple(int(d) for d in dims)
