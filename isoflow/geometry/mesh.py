"""Triangle meshes as shapes: exact distance, ray parity for the sign, and a vectorised grid SDF.

:class:`Mesh` loads anything ``trimesh.load`` reads and places it like the primitives of
:mod:`.shapes`; its grid distances (what :meth:`Boundaries.sdf_grid` samples) are computed by
our own banded algorithm (:func:`_mesh_grid_sdf`, the reason is in :class:`Mesh`'s docstring) and
cached on disk (:func:`~isoflow.geometry.sdf_grid.cache_dir`).
"""
import hashlib
import math
import time
from pathlib import Path

import numpy as np

from ..errors import GeometryError
from .sdf_grid import _atomic_save, cache_dir
from .shapes import (CONTAINER, _HEX, Shape, _grid_nodes_x, _layers, _points, _positive, _role, _scale3, _vec3,
                     rotation_matrix)

__all__ = ["Mesh"]

#: bump when the mesh SDF algorithm changes, so old cache files are not reused
_SDF_VERSION = "isoflow-mesh-sdf-1"


def _seg_dist2(p, a, b):
    ab = b - a
    ap = p - a
    den = np.einsum("ij,ij->i", ab, ab)
    t = np.clip(np.einsum("ij,ij->i", ap, ab) / np.where(den > 0.0, den, 1.0), 0.0, 1.0)
    d = ap - t[:, None] * ab
    return np.einsum("ij,ij->i", d, d)


def _tri_dist2(p, a, b, c):
    """Squared distance from points p to triangles (a, b, c), all (M, 3): the projection onto
    the plane where it falls inside the triangle, else the nearest of the three edges (robust
    for degenerate triangles)."""
    ab, ac, ap = b - a, c - a, p - a
    d00 = np.einsum("ij,ij->i", ab, ab)
    d01 = np.einsum("ij,ij->i", ab, ac)
    d11 = np.einsum("ij,ij->i", ac, ac)
    d20 = np.einsum("ij,ij->i", ap, ab)
    d21 = np.einsum("ij,ij->i", ap, ac)
    den = d00 * d11 - d01 * d01
    ok = den > 1e-14 * d00 * d11
    sden = np.where(ok, den, 1.0)
    v = (d11 * d20 - d01 * d21) / sden
    w = (d00 * d21 - d01 * d20) / sden
    inside = ok & (v >= 0.0) & (w >= 0.0) & (v + w <= 1.0)
    q = ap - v[:, None] * ab - w[:, None] * ac
    out = np.einsum("ij,ij->i", q, q)
    e = ~inside
    if e.any():
        pe, ae, be, ce = p[e], a[e], b[e], c[e]
        out[e] = np.minimum(np.minimum(_seg_dist2(pe, ae, be), _seg_dist2(pe, be, ce)), _seg_dist2(pe, ce, ae))
    return out


def _index_ranges(lo, hi, origin, cell, dims):
    """Per item: node index ranges [i0, i1] (inclusive, clipped) covering [lo, hi] per axis."""
    i0 = np.ceil((lo - origin) / cell - 1e-9).astype(np.int64)
    i1 = np.floor((hi - origin) / cell + 1e-9).astype(np.int64)
    dims = np.asarray(dims)
    i0 = np.clip(i0, 0, dims - 1)
    i1 = np.clip(i1, -1, dims - 1)
    cnt = np.maximum(i1 - i0 + 1, 0)
    cnt[(hi - origin) / cell < -1e-9] = 0  # entirely before the grid
    cnt[(lo - origin) / cell > dims - 1 + 1e-9] = 0  # entirely after it
    return i0, cnt


def _enumerate(i0, cnt, items, max_pairs=1 << 21):
    """Yield (item ids, node index arrays per axis) for all nodes in each item's index box,
    in chunks of at most ~max_pairs pairs."""
    total = np.prod(cnt, axis=1)
    sel = np.nonzero(total)[0]
    if len(sel) == 0:
        return
    csum = np.cumsum(total[sel])
    start = 0
    while start < len(sel):
        base = csum[start - 1] if start else 0
        stop = int(np.searchsorted(csum, base + max_pairs, side="right"))
        stop = max(stop, start + 1)
        chunk = sel[start:stop]
        n = total[chunk]
        it = np.repeat(chunk, n)
        r = np.arange(int(n.sum())) - np.repeat(np.cumsum(n) - n, n)
        idx = []
        for d in range(cnt.shape[1]):
            c = cnt[it, d]
            idx.append(i0[it, d] + r % c)
            r = r // c
        yield items[it], idx
        start = stop


def _vertical_hits(px, pz, A, B, C):
    """Crossings of vertical rays (x = px, z = pz) with triangles (A, B, C) (all (M,) / (M, 3)).

    Returns (hit mask, y of the crossing). Ties (a ray through an edge or vertex) are broken
    as if the ray were moved by an infinitesimal in a fixed direction: edges are evaluated in a
    canonical vertex order, so two triangles sharing an edge decide it identically and a
    closed surface is crossed an even number of times ("simulation of simplicity")."""
    lam = []
    hit = np.ones(len(px), dtype=bool)
    for P, Q, O in ((B, C, A), (C, A, B), (A, B, C)):
        swap = (P[:, 0] > Q[:, 0]) | ((P[:, 0] == Q[:, 0]) & (P[:, 2] > Q[:, 2]))
        P0 = np.where(swap[:, None], Q, P)
        P1 = np.where(swap[:, None], P, Q)
        ex, ez = P1[:, 0] - P0[:, 0], P1[:, 2] - P0[:, 2]
        e = ex * (pz - P0[:, 2]) - ez * (px - P0[:, 0])
        so = ex * (O[:, 2] - P0[:, 2]) - ez * (O[:, 0] - P0[:, 0])
        hit &= ((so > 0.0) & (e >= 0.0)) | ((so < 0.0) & (e < 0.0))
        lam.append(np.abs(e))
    s = lam[0] + lam[1] + lam[2]
    s = np.where(s > 0.0, s, 1.0)
    y = (lam[0] * A[:, 1] + lam[1] * B[:, 1] + lam[2] * C[:, 1]) / s
    return hit, y


def _mesh_grid_sdf(V, F, origin, cell, dims, band: float, signed: bool = True):
    """Signed distance (positive inside) of a closed triangle mesh at grid nodes.

    1. exact unsigned distance at every node within ``band`` of the surface: each triangle
       is tested against the nodes in its bounding box grown by ``band``;
    2. beyond the band, closest-point propagation: a node takes the exact distance to the
       triangle closest to its nearest band node (scipy's EDT finds that node) -- an upper
       bound that equals the true distance except near the medial axis;
    3. sign by ray parity along the grid's y columns (every column at once: crossings are
       binned per node and a reverse cumulative sum counts the crossings above each node).
    """
    from scipy import ndimage

    nx, ny, nz = dims
    A, B, C = V[F[:, 0]], V[F[:, 1]], V[F[:, 2]]
    tlo = np.minimum(np.minimum(A, B), C)
    thi = np.maximum(np.maximum(A, B), C)
    N = nx * ny * nz
    best = np.full(N, np.inf)
    btri = np.full(N, -1, dtype=np.int64)
    nrm = np.cross(B - A, C - A)
    ln = np.linalg.norm(nrm, axis=1, keepdims=True)
    nrm = np.where(ln > 0.0, nrm / np.where(ln > 0.0, ln, 1.0), 0.0)  # degenerate: 0, never pruned
    ctr = (A + B + C) / 3.0
    rad = np.sqrt(np.max([np.einsum("ij,ij->i", X - ctr, X - ctr) for X in (A, B, C)], axis=0))
    i0, cnt = _index_ranges(tlo - band, thi + band, origin, cell, dims)
    for tri, (ix, iy, iz) in _enumerate(i0, cnt, np.arange(len(F))):
        p = origin + cell * np.column_stack([ix, iy, iz]).astype(np.float64)
        # cheap rejections first: farther than the band from the triangle's plane or bounding sphere
        keep = np.abs(np.einsum("ij,ij->i", p - A[tri], nrm[tri])) <= band
        keep &= np.linalg.norm(p - ctr[tri], axis=1) <= rad[tri] + band
        tri, p = tri[keep], p[keep]
        node = ((ix[keep] * ny + iy[keep]) * nz + iz[keep])
        d2 = _tri_dist2(p, A[tri], B[tri], C[tri])
        np.minimum.at(best, node, d2)
        m = d2 <= best[node]
        btri[node[m]] = tri[m]
    exact = best <= band * band
    if not exact.any():
        return None
    far = ~exact
    if far.any():
        idx = ndimage.distance_transform_edt(far.reshape(dims), return_distances=False, return_indices=True)
        near = ((idx[0] * ny + idx[1]) * nz + idx[2]).ravel()
        fi = np.nonzero(far)[0]
        for s in range(0, len(fi), 1 << 21):
            f = fi[s:s + (1 << 21)]
            t = btri[near[f]]
            ix, r = np.divmod(f, ny * nz)
            iy, iz = np.divmod(r, nz)
            p = origin + cell * np.column_stack([ix, iy, iz]).astype(np.float64)
            best[f] = np.minimum(best[f], _tri_dist2(p, A[t], B[t], C[t]))
    dist = np.sqrt(best).reshape(dims)
    if not signed:
        return dist
    # parity along +y columns
    lo2 = np.column_stack([tlo[:, 0], tlo[:, 2]])
    hi2 = np.column_stack([thi[:, 0], thi[:, 2]])
    o2 = np.array([origin[0], origin[2]])
    d2 = (nx, nz)
    j0, cnt2 = _index_ranges(lo2, hi2, o2, cell, d2)
    counts = np.zeros(nx * nz * (ny + 1), dtype=np.int64)
    for tri, (ix, iz) in _enumerate(j0, cnt2, np.arange(len(F))):
        px = origin[0] + cell * ix
        pz = origin[2] + cell * iz
        hit, y = _vertical_hits(px, pz, A[tri], B[tri], C[tri])
        k = np.clip(np.ceil((y[hit] - origin[1]) / cell), 0, ny).astype(np.int64)  # nodes below
        col = ix[hit] * nz + iz[hit]
        counts += np.bincount(col * (ny + 1) + k, minlength=counts.size)
    counts = counts.reshape(nx, nz, ny + 1)
    above = np.cumsum(counts[:, :, ::-1], axis=2)[:, :, ::-1]  # above[..., m] = sum_{k >= m}
    inside = (above[:, :, 1:] % 2 == 1).transpose(0, 2, 1)  # node j: crossings with k > j
    return np.where(inside, dist, -dist)


def _points_parity(points, V, F) -> np.ndarray:
    """Inside mask of a closed mesh by +y ray parity, for arbitrary points (2-D buckets)."""
    A, B, C = V[F[:, 0]], V[F[:, 1]], V[F[:, 2]]
    lo2 = np.minimum(np.minimum(A, B), C)[:, [0, 2]]
    hi2 = np.maximum(np.maximum(A, B), C)[:, [0, 2]]
    glo = lo2.min(axis=0)
    ext = hi2.max(axis=0) - glo
    size = max(float(np.median(hi2 - lo2)) * 2.0, float(ext.max()) / 256.0, 1e-12)
    nb = np.maximum(1, np.ceil(ext / size).astype(np.int64) + 1)
    b0 = np.clip(np.floor((lo2 - glo) / size).astype(np.int64), 0, nb - 1)
    b1 = np.clip(np.floor((hi2 - glo) / size).astype(np.int64), 0, nb - 1)
    pairs_t, pairs_b = [], []
    for tri, (bx, bz) in _enumerate(b0, b1 - b0 + 1, np.arange(len(F))):
        pairs_t.append(tri)
        pairs_b.append(bx * nb[1] + bz)
    pt = np.concatenate(pairs_t)
    pb = np.concatenate(pairs_b)
    order = np.argsort(pb, kind="stable")
    pt, pb = pt[order], pb[order]
    start = np.searchsorted(pb, np.arange(nb[0] * nb[1]))
    stop = np.searchsorted(pb, np.arange(nb[0] * nb[1]), side="right")
    p = _points(points)
    q = np.floor((p[:, [0, 2]] - glo) / size).astype(np.int64)
    valid = np.all((q >= 0) & (q < nb), axis=1)
    pid = np.nonzero(valid)[0]
    bucket = q[pid, 0] * nb[1] + q[pid, 1]
    n = stop[bucket] - start[bucket]
    odd = np.zeros(len(p), dtype=bool)
    cs = np.cumsum(n)
    s0 = 0
    while s0 < len(pid):
        base = cs[s0 - 1] if s0 else 0
        s1 = max(s0 + 1, int(np.searchsorted(cs, base + (1 << 21), side="right")))
        pp = np.repeat(pid[s0:s1], n[s0:s1])
        r = np.arange(len(pp)) - np.repeat(np.cumsum(n[s0:s1]) - n[s0:s1], n[s0:s1])
        t = pt[np.repeat(start[bucket[s0:s1]], n[s0:s1]) + r]
        hit, y = _vertical_hits(p[pp, 0], p[pp, 2], A[t], B[t], C[t])
        up = hit & (y > p[pp, 1])
        odd ^= (np.bincount(pp[up], minlength=len(p)) % 2).astype(bool)
        s0 = s1
    return odd


class Mesh(Shape):
    """A triangle mesh (OBJ, STL, PLY, ... anything ``trimesh.load`` reads) as a shape.

    ``source``: a path or a ``trimesh.Trimesh``. Placement: ``x = translate + R @ (scale * v)``
    with ``rotate`` as for the primitives and ``scale`` a number or per axis (applied to the
    vertices, so the distance stays exact).

    **Closed meshes** (the default): the mesh must be watertight, else :class:`GeometryError`
    (the inside of a mesh with holes is undefined, and a sign guessed from it would be a
    silently wrong field). Inside-out meshes are turned right. ``distance`` is the exact
    signed distance, positive inside the solid.

    **Open surfaces** (``open_surface=True``): the interior is the sheet thickened by
    ``thickness`` (default 1% of the bounding-box diagonal): ``d = thickness - unsigned
    distance`` -- positive within ``thickness`` of the surface. Use such a mesh as a collider
    (a thin-walled object); it has no inside/outside, so it cannot hold fluid by itself.

    Speed, and why grids do not use trimesh: ``distance(points)`` for arbitrary points uses
    trimesh's closest points (exact, ~0.15 ms/point on the 3k-triangle bowl) and our own ray
    parity for the sign (trimesh's ``contains`` was 3-5x slower still). For grids that is far
    too slow: trimesh's ``closest_point`` + ``contains`` took 6 s + 41 s for the bowl's 49k
    nodes at cell 0.05. :meth:`grid_distance` (used by :meth:`Boundaries.sdf_grid`) therefore
    runs our own vectorised algorithm (:func:`_mesh_grid_sdf`): ~0.6 s CPU for those 49k
    nodes, ~3 s for 2.2M. Grid values are exact (to 1e-6) within ``band`` of the surface -- the
    part the boundary methods read: wall weights and normals within a smoothing length
    (section 6.1.1) -- and an upper bound beyond it, equal to the exact distance except near the
    medial axis (measured: at most 0.28 cell above it). The sign is exact everywhere (ray
    parity with consistent tie-breaking; checked against trimesh's ``contains``). Grids are
    cached on disk (see :func:`cache_dir`), so a scene pays this once.
    """

    def __init__(self, source, translate=(0.0, 0.0, 0.0), rotate=None, scale=1.0, open_surface=False,
                 thickness=None):
        import trimesh

        self.source = source
        self.name = str(source) if not isinstance(source, trimesh.Trimesh) else "<trimesh>"
        mesh, digest = self._load(source)
        s = _scale3(scale)
        R = rotation_matrix(rotate)
        t = _vec3(translate, "translate")
        self.open_surface = bool(open_surface)
        if not self.open_surface:
            if not mesh.is_watertight:
                raise GeometryError(
                    f"mesh {self.name!r} is not watertight (it has holes or open edges), so it has no inside "
                    f"and its signed distance would be wrong; close the holes, or pass open_surface=True to use it "
                    f"as a thin sheet (distance = thickness - unsigned distance)")
            if not mesh.is_winding_consistent:
                trimesh.repair.fix_winding(mesh)
                if not mesh.is_winding_consistent:
                    raise GeometryError(f"mesh {self.name!r} has inconsistently oriented faces that could not be "
                                        f"repaired; fix its face winding, or pass open_surface=True")
        placed = mesh.copy()
        placed.apply_transform(_affine(R, t, s))
        if not self.open_surface and placed.volume < 0:
            placed.invert()
        self.mesh = placed
        self.R, self.anchor, self.scale = R, t, s
        self.aniso = None
        self.exact = True
        if thickness is None:
            thickness = 0.01 * float(np.linalg.norm(placed.bounds[1] - placed.bounds[0]))
        self.thickness = _positive(thickness, "thickness") if self.open_surface else 0.0
        self._V = np.asarray(placed.vertices, dtype=np.float64)
        self._F = np.asarray(placed.faces, dtype=np.int64)
        h = hashlib.sha256()
        h.update(digest.encode())
        for a in (R, t, s, np.array([float(self.open_surface), self.thickness])):
            h.update(np.ascontiguousarray(a, dtype=np.float64).tobytes())
        self.key = h.hexdigest()

    def _load(self, source):
        import trimesh

        if isinstance(source, trimesh.Trimesh):
            m = source.copy()
            h = hashlib.sha256(np.ascontiguousarray(m.vertices, dtype=np.float64).tobytes())
            h.update(np.ascontiguousarray(m.faces, dtype=np.int64).tobytes())
            digest = h.hexdigest()
        else:
            path = Path(source)
            if not path.is_file():
                raise GeometryError(f"cannot load mesh {str(path)!r}: no such file")
            try:
                digest = hashlib.sha256(path.read_bytes()).hexdigest()
                m = trimesh.load(str(path), force="mesh")
            except GeometryError:
                raise
            except Exception as e:  # trimesh raises many kinds for bad files
                raise GeometryError(f"cannot load mesh {str(path)!r}: {type(e).__name__}: {e}") from None
        if not isinstance(m, trimesh.Trimesh) or len(getattr(m, "faces", ())) == 0:
            raise GeometryError(f"cannot load mesh {self.name!r}: it holds no triangles (not a mesh file, "
                                f"or an unsupported format; OBJ, STL and PLY work)")
        if not np.all(np.isfinite(m.vertices)):
            raise GeometryError(f"cannot load mesh {self.name!r}: it has non-finite vertex coordinates")
        m.merge_vertices()  # STL-style triangle soups share no vertices until merged
        return m, digest

    # -- the field
    def distance(self, points) -> np.ndarray:
        import trimesh

        p = _points(points)
        out = np.empty(len(p))
        for s in range(0, len(p), 50000):
            q = p[s:s + 50000]
            _, d, _ = trimesh.proximity.closest_point(self.mesh, q)
            if self.open_surface:
                out[s:s + len(q)] = self.thickness - d
            else:
                out[s:s + len(q)] = np.where(_points_parity(q, self._V, self._F), d, -d)
        return out

    def grid_distance(self, origin, cell: float, dims, cache=True, band: float | None = None, info=None):
        """Signed distance at grid nodes (float32 (nx, ny, nz)), exact within ``band`` (default 3
        cells) of the surface; cached on disk under :func:`cache_dir` when ``cache`` is true (or a
        directory), keyed by the mesh content, placement, band and grid box."""
        origin = np.asarray(origin, dtype=np.float64)
        dims = tuple(int(d) for d in dims)
        band = 3.0 * cell if band is None else float(band)
        h = hashlib.sha256((self.key + _SDF_VERSION).encode())
        h.update(np.array([*origin, cell, *dims, band], dtype=np.float64).tobytes())
        key = h.hexdigest()[:40]
        folder = None if cache is False or cache is None else (cache_dir() if cache is True else Path(cache))
        stem = Path(self.name).stem if self.name != "<trimesh>" else "trimesh"
        path = folder / f"{stem}-{key}.npy" if folder is not None else None
        if path is not None and path.is_file():
            try:
                a = np.load(path, allow_pickle=False)
                if a.shape == dims and a.dtype == np.float32:
                    if info is not None:
                        info.append({"mesh": self.name, "cache": "hit", "path": str(path)})
                    return a
            except Exception:
                pass  # unreadable: recompute and overwrite
        t0 = time.perf_counter()
        d = _mesh_grid_sdf(self._V, self._F, origin, cell, dims, band, signed=not self.open_surface)
        if d is None:  # the surface is nowhere within the band of a node (the mesh is off the grid)
            d = self.distance(np.concatenate([_grid_nodes_x(origin, cell, dims, i) for i in range(dims[0])]))
            d = d.reshape(dims)
        elif self.open_surface:
            d = self.thickness - d
        a = np.ascontiguousarray(d, dtype=np.float32)
        status = "off"
        if path is not None:
            status = "miss" if _atomic_save(path, a) else "unwritable"
        if info is not None:
            info.append({"mesh": self.name, "cache": status, "path": str(path) if path else None,
                         "seconds": time.perf_counter() - t0})
        return a

    def bounds(self):
        lo, hi = self.mesh.bounds
        if self.open_surface:
            return lo - self.thickness, hi + self.thickness
        return np.array(lo, dtype=np.float64), np.array(hi, dtype=np.float64)

    def render_mesh(self):
        return self._V.copy(), self._F.copy()

    def planes(self):
        return []

    def sample_surface(self, spacing: float, layers: int = 1, role: str = CONTAINER, offset: float = 0.0):
        """Samples by ``trimesh.sample.sample_surface_even`` (Poisson-disk-like rejection, min
        distance ~0.85 spacing, seeded so it is repeatable), normals from the faces into the free
        space for ``role``; layers offset along the normal into the solid, then any that crossed
        to the fluid side (thin walls, concave parts) are dropped. Open surfaces: one layer on the
        sheet itself, normals = the face normals (the sheet has no solid side)."""
        import logging

        import trimesh

        spacing = _positive(spacing, "spacing")
        role = _role(role)
        layers = _layers(layers)
        count = max(1, int(math.ceil(self.mesh.area / (_HEX * spacing * spacing))))
        lg = logging.getLogger("trimesh")
        level = lg.level
        lg.setLevel(logging.ERROR)  # it warns when rejection leaves fewer than ``count`` samples
        try:
            p, fid = trimesh.sample.sample_surface_even(self.mesh, count, radius=0.85 * spacing, seed=0)
        finally:
            lg.setLevel(level)
        fn = np.asarray(self.mesh.face_normals[fid], dtype=np.float64)
        if self.open_surface:
            return np.asarray(p, dtype=np.float64), fn
        free = -fn if role == CONTAINER else fn  # face normals point out of the solid
        pts = [np.asarray(p, dtype=np.float64) - (float(offset) + k * spacing) * free for k in range(layers)]
        nrm = [free] * layers
        P, N = np.concatenate(pts), np.concatenate(nrm)
        if layers > 1 or offset > 0:
            keep = np.ones(len(P), dtype=bool)
            deep = np.arange(len(P)) >= (len(p) if offset == 0 else 0)
            d = self.distance(P[deep])
            keep[deep] = (d if role == CONTAINER else -d) <= 1e-6 * spacing
            P, N = P[keep], N[keep]
        return P, N

    def _describe(self):
        return (f"{self.name!r}, faces={len(self._F)}, open_surface={self.open_surface}"
                + (f", thickness={self.thickness}" if self.open_surface else ""))


def _affine(R, t, s):
    M = np.eye(4)
    M[:3, :3] = R * s[None, :]  # R @ diag(s)
    M[:3, 3] = t
    return M
