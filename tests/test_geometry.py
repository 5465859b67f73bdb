"""Geometry layer of the boundaries: exact distances, the free-space field, its grid and cache,
meshes, planar walls and surface samples (the ISO report, sections 2.1.3, 4.1.3, 6.1.1; the jar of 7.1.1)."""
import math
import os
import time
from pathlib import Path

import numpy as np
import pytest
import trimesh
from scipy.spatial import cKDTree

from isoflow.geometry import (Boundaries, Bowl, Box, Cylinder, Jar, Mesh, Plane, SDFGrid, Sphere, cache_dir, leaked,
                              rotation_matrix)
from isoflow.errors import GeometryError

BOWL = Path(__file__).resolve().parents[1] / "assets" / "bowl.obj"
S2, S3 = math.sqrt(2.0), math.sqrt(3.0)


def check(shape, pts_and_d, tol=1e-12):
    p = np.array([q for q, _ in pts_and_d], dtype=float)
    d = np.array([v for _, v in pts_and_d], dtype=float)
    np.testing.assert_allclose(shape.distance(p), d, atol=tol, rtol=0)


# -- exact distances -------------------------------------------------------------------------------
def test_box_distances():
    b = Box((2, 4, 6), center=(1, 1, 1))
    check(b, [((1, 1, 1), 1.0), ((1.5, 1, 1), 0.5), ((2, 1, 1), 0.0), ((4, 1, 1), -2.0),
              ((3, 4, 1), -S2), ((3, 4, 5), -S3), ((1, 3, 1), 0.0), ((2, 3, 4), 0.0)])
    # rotated 45 degrees about y: its vertical edge reaches x = sqrt(2)
    r = Box(2, rotate=(0, 45, 0))
    check(r, [((S2, 0, 0), 0.0), ((1, 0, 0), 1 - 1 / S2), ((S2 + 1, 0, 0), -1.0)])
    # per-axis scale folds into the size exactly
    s = Box(2, scale=(1, 2, 3))
    assert s.exact and np.allclose(s.size, (2, 4, 6))
    check(s, [((0, 0, 0), 1.0), ((0, 3, 0), -1.0), ((0, 0, 3.5), -0.5)])


def test_jar_distances_and_open_top():
    j = Jar(6, 3)  # the ISO report's jar: JarLength 6, JarHeight 3, GroundLeftCorner (0, 0, 0)
    check(j, [((3, 1, 3), 1.0),          # above the floor
              ((1, 0.5, 3), 0.5),        # nearest the floor
              ((0.2, 2, 3), 0.2),        # nearest a wall
              ((3, 5, 3), 3.0),          # above the rim, inside: the walls go on upward
              ((3, 100, 3), 3.0),
              ((0, 3, 3), 0.0),          # on the rim
              ((-1, 4, 3), -1.0),        # above the rim, outside: horizontal distance, not to the rim
              ((-1, 1, 3), -1.0), ((3, -2, 3), -2.0),
              ((-1, -1, 3), -S2), ((-1, -1, -1), -S3), ((7, -1, 7), -S3),
              ((6, 0, 6), 0.0), ((3, 0, 3), 0.0)])
    r = Jar((2, 4), 1, corner=(1, 0, 1))
    check(r, [((2, 0.5, 3), 0.5), ((3.5, 2, 3), -0.5), ((2, 9, 4.75), 0.25)])


def test_round_primitives():
    c = Cylinder(1, 2, center=(0, 1, 0))
    check(c, [((0, 1, 0), 1.0), ((0.5, 1, 0), 0.5), ((0, 1, 0.9), 0.1), ((0, 2.5, 0), -0.5),
              ((2, 3, 0), -S2), ((2, 1, 0), -1.0), ((0, 0, 0), 0.0), ((1, 2, 0), 0.0)])
    s = Sphere(2, (1, 1, 1))
    check(s, [((1, 1, 1), 2.0), ((4, 1, 1), -1.0), ((1, 3, 1), 0.0), ((1, 1, 0), 1.0)])
    b = Bowl(1, center=(0, 1, 0))  # hemisphere below y = 1, a cylinder above
    check(b, [((0, 0.5, 0), 0.5), ((0, 1, 0), 1.0), ((0, 5, 0), 1.0), ((0.5, 5, 0), 0.5), ((2, 5, 0), -1.0),
              ((0, -0.5, 0), -0.5), ((0, 0, 0), 0.0), ((1, 1, 0), 0.0), ((1, 3, 0), 0.0)])
    p = Plane((0, 1, 0), (0, 2, 0))
    check(p, [((5, 3, 7), 2.0), ((0, 0, 0), -1.0)])
    t = Plane((0, 0, 0), (1, 1, 0))
    check(t, [((1, 0, 0), 1 / S2), ((0, 0, 5), 0.0)])


def test_placement_conventions():
    # Euler degrees, extrinsic x then y then z: R = Rz @ Ry @ Rx
    assert np.allclose(rotation_matrix((0, 0, 90)) @ [1, 0, 0], [0, 1, 0])
    R = rotation_matrix((90, 90, 0))
    assert np.allclose(R, rotation_matrix((0, 90, 0)) @ rotation_matrix((90, 0, 0)))
    assert np.allclose(rotation_matrix(R), R)
    with pytest.raises(GeometryError):
        rotation_matrix(np.diag([1.0, 1.0, -1.0]))
    # a cylinder lying along x
    c = Cylinder(0.5, 4, rotate=(0, 0, 90))
    check(c, [((1.9, 0, 0), 0.1), ((0, 0.4, 0), 0.1), ((2.5, 0, 0), -0.5)])
    # non-uniform scale of a sphere: exact surface and sign, conservative magnitude
    e = Sphere(1, scale=(1, 2, 1))
    assert not e.exact
    p = np.array([[0, 2, 0], [1, 0, 0], [0, 1, 0], [0, 3, 0], [0, 0, 0]], float)
    d = e.distance(p)
    assert abs(d[0]) < 1e-12 and abs(d[1]) < 1e-12 and d[2] > 0 and d[3] < 0
    assert 0 < d[4] <= 1.0 and -1.0 <= d[3] < 0  # min(S) d <= |true| (true: 1 and 1)
    with pytest.raises(GeometryError):
        Sphere(-1)
    with pytest.raises(GeometryError):
        Box(1, scale=0)


def test_gradient_norm_one_and_normals_into_free_space():
    rng = np.random.default_rng(1)
    for s in [Box((2, 1, 3), (0.3, 0, 0), rotate=(10, 20, 30)), Jar(6, 3), Cylinder(1, 2), Sphere(1.5),
              Bowl(1), Plane((0, 0, 0), (1, 2, 3))]:
        lo, hi = s.bounds()
        p = rng.uniform(lo - 0.5, hi + 0.5, (400, 3))
        g = np.linalg.norm(np.stack([(s.distance(p + e) - s.distance(p - e)) / 2e-6
                                     for e in np.eye(3) * 1e-6], 1), axis=1)
        # |grad d| = 1 except on the medial axis (a measure-zero set the random points may graze)
        assert np.mean(np.abs(g - 1) < 1e-4) > 0.97, (s, np.sort(g)[:5])
    b = Boundaries(containers=[Jar(6, 3)], colliders=[Sphere(1, (3, 2, 3))])
    n = b.normal([[3, 0.2, 0.5 + 2], [0.1, 1, 3], [3, 2, 4.5], [3, 3.5, 3], [3, 1, 5.9]])
    assert np.allclose(n, [[0, 1, 0], [1, 0, 0], [0, 0, 1], [0, 1, 0], [0, 0, -1]], atol=1e-6)
    # stepping along the normal always moves into free space
    p = rng.uniform((0, 0, 0), (6, 4, 6), (300, 3))
    phi = b.distance(p)
    assert np.all(b.distance(p + 1e-3 * b.normal(p)) > phi)


def test_boundaries_field_inside_leaked():
    b = Boundaries(containers=Jar(6, 3), colliders=[Box(1, (3, 0.5, 3))])
    pts = np.array([[1, 1, 1], [3, 0.5, 3], [3, 1.2, 3], [-0.5, 1, 1], [3, -0.01, 1]], float)
    np.testing.assert_allclose(b.distance(pts), [1, -0.5, 0.2, -0.5, -0.01], atol=1e-12)
    assert b.inside(pts).tolist() == [True, False, True, False, False]
    assert b.inside(pts, tolerance=0.02).tolist() == [True, False, True, False, True]
    assert b.leaked(pts) == 3 and b.leaked(pts, 0.02) == 2 and leaked(b, pts, 0.6) == 0
    lo, hi = b.bounds()
    assert np.allclose(lo, 0) and np.allclose(hi, (6, 3, 6))
    meshes = b.render_meshes()
    assert len(meshes) == 2
    v, f = meshes[0]
    assert f.shape == (10, 3) and v.shape[1] == 3  # the jar: 5 quads, no top
    assert np.allclose(v.max(0), (6, 3, 6))
    for v, f in meshes + [s.render_mesh() for s in (Cylinder(1, 1), Sphere(1), Bowl(1), Plane())]:
        assert v.ndim == 2 and v.shape[1] == 3 and f.ndim == 2 and f.shape[1] == 3 and f.max() < len(v)
    with pytest.raises(GeometryError):
        Boundaries().distance(pts)


# -- planar walls (mirror particles, section 4.1.3) -------------------------------------------------
def test_planes_of_box_and_jar():
    walls = Jar(6, 3).planes()
    assert len(walls) == 5
    by = {w.name: w for w in walls}
    assert np.allclose(by["floor"].normal, (0, 1, 0)) and np.allclose(by["floor"].point, 0)
    assert np.allclose(by["-x"].normal, (1, 0, 0)) and np.allclose(by["+x"].normal, (-1, 0, 0))
    assert np.allclose(by["-z"].normal, (0, 0, 1)) and np.allclose(by["+z"].normal, (0, 0, -1))
    assert np.allclose(by["+x"].point, (6, 0, 0)) and np.allclose(by["+z"].point, (0, 0, 6))
    assert by["floor"].finite and not by["-x"].finite  # walls extend upward like the field
    # an agent in a corner faces 3 walls: 3 mirror particles outside the jar
    x = np.array([[0.1, 0.2, 0.15]])
    near = [w for w in walls if 0 < w.distance(x)[0] < 0.3 and w.covers(x)[0]]
    assert len(near) == 3
    mirrors = np.concatenate([w.mirror(x) for w in near])
    assert np.allclose(sorted(map(tuple, mirrors)), sorted([(-0.1, 0.2, 0.15), (0.1, -0.2, 0.15), (0.1, 0.2, -0.15)]))
    assert np.all(Jar(6, 3).distance(mirrors) < 0)
    # the wall distance agrees with the shape distance near each wall
    for w in walls:
        c = np.array([w.point + 1.5 * w.u + 1.0 * w.v + 0.1 * w.normal])
        assert abs(w.distance(c)[0] - 0.1) < 1e-12 and abs(Jar(6, 3).distance(c)[0] - 0.1) < 1e-12

    b = Box((2, 4, 6), (1, 1, 1), rotate=(0, 30, 0))
    ws = b.planes()
    assert len(ws) == 6
    for w in ws:
        assert abs(np.linalg.norm(w.normal) - 1) < 1e-12 and w.finite
        face_center = w.point + 0.5 * (w.lo[0] + w.hi[0]) * w.u + 0.5 * (w.lo[1] + w.hi[1]) * w.v
        assert abs(b.distance(face_center[None])[0]) < 1e-12
        assert w.distance(b.center[None])[0] > 0  # inward
        assert w.covers(b.center[None])[0]
    assert sorted(round(float(w.distance(b.center[None])[0]), 9) for w in ws) == [1, 1, 2, 2, 3, 3]
    # colliders' walls point away from the box, into the free space
    bw = Boundaries(containers=[Jar(6, 3)], colliders=[Box(1, (3, 1, 3))]).planes()
    assert len(bw) == 11
    assert all(w.distance([[3, 1, 3]])[0] < 0 for w in bw[5:])
    assert len(Plane((0, 1, 0), (0, 1, 0)).planes()) == 1 and Sphere(1).planes() == []


# -- SDF grid -----------------------------------------------------------------------------------------
def scene():
    return Boundaries(containers=[Jar(6, 3)],
                      colliders=[Sphere(0.8, (2, 1.2, 2)), Box((1, 0.6, 1.4), (4.2, 0.8, 4), rotate=(0, 25, 10)),
                                 Cylinder(0.4, 1.2, (4.5, 1.8, 1.5))])


def test_sdf_grid_exact_at_nodes_and_bounded_between():
    b = scene()
    cell = 0.1
    g = b.sdf_grid(cell, margin=0.3)
    assert g.phi.dtype == np.float32 and g.phi.shape == g.dims
    lo, hi = b.bounds()
    assert np.all(g.lo <= lo - 0.3 + 1e-9) and np.all(g.hi >= hi + 0.3 - 1e-9)
    nodes = g.nodes()
    exact = b.distance(nodes)
    assert np.abs(g.phi.ravel() - exact).max() <= 1e-6 * max(1.0, np.abs(exact).max())
    np.testing.assert_allclose(g.values(nodes), exact, atol=1e-5)  # the sampler is exact at nodes
    rng = np.random.default_rng(0)
    p = rng.uniform(g.lo, g.hi, (20000, 3))
    ex = b.distance(p)
    err = np.abs(g.values(p) - ex)
    # a convex combination of node values of a 1-Lipschitz field: never off by more than sqrt(3)/2 cell;
    # the worst is on ridges (medial axis) and at concave corners, near the walls it is small
    assert err.max() < 0.5 * S3 * cell, err.max()
    near = np.abs(ex) < cell
    assert np.percentile(err[near], 99) < 0.2 * cell and np.median(err[near]) < 1e-3 * cell
    # flat wall away from edges: the field is linear there and trilinear is exact
    q = np.column_stack([rng.uniform(0.5, 1.2, 500), rng.uniform(0.0, 0.25, 500), rng.uniform(3, 5.5, 500)])
    assert np.abs(g.values(q) - b.distance(q)).max() < 1e-5
    phi, n = g.sample(q)
    assert np.allclose(n, (0, 1, 0), atol=1e-4)
    # sampled normals near the walls agree with the exact ones (they differ on kinks: corners, ridges)
    _, n = g.sample(p[near])
    cos = np.einsum("ij,ij->i", n, b.normal(p[near]))
    assert np.median(cos) > 0.9999 and np.mean(cos > 0.9) > 0.95, (np.median(cos), np.mean(cos > 0.9))


def test_sdf_sampler_matches_kernel_rules():
    g = Boundaries(containers=[Box(2, (0, 0, 0))]).sdf_grid(0.25, margin=0.5)
    # beyond the grid box: clamp, and if negative keep decreasing with the distance to the box
    far = np.array([[0, 0, g.hi[2] + 2.0], [0, g.lo[1] - 1.0, 0]])
    clamped = np.clip(far, g.lo, g.hi)
    np.testing.assert_allclose(g.values(far), g.values(clamped) - np.linalg.norm(far - clamped, axis=1))
    # positive phi outside the grid box is clamped (no distance added)
    inside_only = SDFGrid(np.ones((2, 2, 2), np.float32), (0, 0, 0), 1.0)
    assert inside_only.values([[5, 5, 5]])[0] == 1.0


def test_sdf_grid_save_load(tmp_path):
    g = Boundaries(containers=[Jar(2, 1)]).sdf_grid(0.2)
    g.save(tmp_path / "g.npz")
    h = SDFGrid.load(tmp_path / "g.npz")
    assert np.array_equal(g.phi, h.phi) and np.allclose(g.origin, h.origin) and g.cell == h.cell
    with pytest.raises(GeometryError, match="nothere.npz"):
        SDFGrid.load(tmp_path / "nothere.npz")


# -- meshes ------------------------------------------------------------------------------------------------
def test_shipped_bowl_is_watertight_and_its_grid_agrees_with_trimesh(tmp_path):
    raw = trimesh.load(BOWL, force="mesh")
    assert raw.is_watertight and raw.is_winding_consistent and len(raw.faces) <= 5000
    m = Mesh(BOWL)
    g = Boundaries(colliders=[m]).sdf_grid(0.1, cache=False)  # collider: phi = -d
    nodes = g.nodes()
    rng = np.random.default_rng(3)
    pick = rng.choice(len(nodes), 800, replace=False)
    d = -g.phi.ravel()[pick].astype(float)
    ins = m.mesh.contains(nodes[pick])
    clear = np.abs(d) > 1e-6  # nodes on the surface have no meaningful sign
    assert np.array_equal((d > 0)[clear], ins[clear])
    _, ud, _ = trimesh.proximity.closest_point(m.mesh, nodes[pick])
    band = ud <= 0.3
    np.testing.assert_allclose(np.abs(d)[band], ud[band], atol=1e-5)  # exact within the band
    assert np.abs(np.abs(d) - ud).max() < 0.5 * g.cell  # an upper bound close to exact beyond it
    # Mesh.distance (trimesh closest points + our ray parity) agrees with the grid at nodes
    md = m.distance(nodes[pick[:300]])
    assert np.array_equal(md > 0, d[:300] > 0)
    np.testing.assert_allclose(md[band[:300]], d[:300][band[:300]], atol=1e-5)
    # placement: translate / rotate / per-axis scale applied to the vertices
    t = Mesh(BOWL, translate=(1, 2, 3), rotate=(0, 90, 0), scale=(2, 1, 2))
    assert np.allclose(t.bounds()[0], (-1, 2.05, 1)) and np.allclose(t.bounds()[1], (3, 3, 5))
    assert abs(t.distance([[1, 2.05 + 1e-9, 3]])[0]) < 1e-6  # the foot centre


def test_bad_meshes_raise_geometry_error(tmp_path):
    box = trimesh.creation.box()
    box.update_faces(np.arange(len(box.faces) - 1))  # one face missing
    path = tmp_path / "holey.stl"
    box.export(path)
    with pytest.raises(GeometryError, match="open_surface"):
        Mesh(path)
    sheet = Mesh(path, open_surface=True, thickness=0.05)
    np.testing.assert_allclose(sheet.distance([[0, 0, 0], [0, 0, 0.5], [0, 0, 0.6]]), [-0.45, 0.05, -0.05],
                               atol=1e-9)
    g = Boundaries(colliders=[sheet]).sdf_grid(0.1, cache=False)
    exact = sheet.distance(g.nodes())
    band = exact > 0.05 - 0.3
    np.testing.assert_allclose(-g.phi.ravel()[band], exact[band], atol=1e-5)
    over = exact[~band] - (-g.phi.ravel()[~band])  # beyond the band: an upper bound of the distance
    assert over.min() > -1e-5 and over.max() < 0.5 * g.cell
    with pytest.raises(GeometryError, match="nothere.obj"):
        Mesh(tmp_path / "nothere.obj")
    for name, data in [("garbage.obj", os.urandom(300)), ("garbage.ply", os.urandom(300)),
                       ("text.stl", b"this is not a mesh\n")]:
        (tmp_path / name).write_bytes(data)
        with pytest.raises(GeometryError, match=name.replace(".", r"\.")):
            Mesh(tmp_path / name)


def test_mesh_grid_disk_cache(tmp_path, monkeypatch):
    monkeypatch.setenv("ISOFLOW_CACHE", str(tmp_path))
    assert cache_dir() == tmp_path / "sdf"
    b = Boundaries(colliders=[Mesh(BOWL)])
    t0 = time.perf_counter()
    g1 = b.sdf_grid(0.1, band=0.15)
    t1 = time.perf_counter() - t0
    files = list((tmp_path / "sdf").iterdir())
    assert len(files) == 1 and files[0].suffix == ".npy" and g1.info["meshes"][0]["cache"] == "miss"
    stamp = files[0].stat().st_mtime_ns
    b2 = Boundaries(colliders=[Mesh(BOWL)])  # a fresh load of the same file
    t0 = time.perf_counter()
    g2 = b2.sdf_grid(0.1, band=0.15)
    t2 = time.perf_counter() - t0
    assert g2.info["meshes"][0]["cache"] == "hit"
    assert np.array_equal(g1.phi, g2.phi) and np.array_equal(g1.origin, g2.origin)
    assert list((tmp_path / "sdf").iterdir()) == files and files[0].stat().st_mtime_ns == stamp
    assert t2 < 0.5 * t1, (t1, t2)
    # another placement or resolution is another entry; a corrupt entry is recomputed
    Boundaries(colliders=[Mesh(BOWL, translate=(0, 0.01, 0))]).sdf_grid(0.1, band=0.15)
    assert len(list((tmp_path / "sdf").iterdir())) == 2
    files[0].write_bytes(b"junk")
    g3 = Boundaries(colliders=[Mesh(BOWL)]).sdf_grid(0.1, band=0.15)
    assert g3.info["meshes"][0]["cache"] == "miss" and np.array_equal(g3.phi, g1.phi)
    assert not [f for f in (tmp_path / "sdf").iterdir() if f.suffix == ".tmp"]


# -- surface samples (virtual particles of type I, section 2.1.3) --------------------------------------------
def nn_spacing(p):
    d, _ = cKDTree(p).query(p, k=2)
    return d[:, 1]


@pytest.mark.parametrize("shape,role", [
    (Box((1, 0.8, 1.2), (0, 0.5, 0), rotate=(0, 30, 0)), "container"),
    (Box((1, 0.8, 1.2), (0, 0.5, 0)), "collider"),
    (Jar(2, 1), "container"),
    (Cylinder(0.6, 1.0, (0, 1, 0)), "container"),
    (Cylinder(0.6, 1.0, (0, 1, 0)), "collider"),
    (Sphere(0.7), "collider"),
    (Sphere(0.7), "container"),
    (Bowl(0.8), "container"),
    (Plane((0, 0, 0), (0, 1, 1), size=2), "container"),
])
def test_surface_samples_on_surface_with_spacing(shape, role):
    s = 0.1
    p, n = shape.sample_surface(s, role=role)
    assert len(p) > 20 and p.shape == n.shape
    assert np.abs(shape.distance(p)).max() < 1e-9
    sp = nn_spacing(p)
    assert 0.75 * s < np.median(sp) < 1.25 * s, np.median(sp)
    assert sp.min() > 0.3 * s  # no duplicates
    assert np.allclose(np.linalg.norm(n, axis=1), 1)
    sign = 1.0 if role == "container" else -1.0
    # the normals point into the free space: a step along them enters the fluid side
    assert np.all(sign * shape.distance(p + 0.02 * n) > 0)
    # layers go into the solid, never to the fluid side
    pl, nl = shape.sample_surface(s, layers=3, role=role)
    free = sign * shape.distance(pl)
    assert len(pl) > len(p) and np.all(free <= 1e-9)
    assert free.min() < -1.5 * s or isinstance(shape, Sphere) and role == "collider"


def test_jar_samples_exact_lattice_no_top():
    j = Jar(6, 3)
    p, n = j.sample_surface(0.5)
    # floor 13 x 13, four walls 6 rows above the floor of the 48 perimeter nodes
    assert len(p) == 13 * 13 + 6 * 48
    assert np.all(p[:, 1] <= 3 + 1e-12) and not np.any((p[:, 1] > 3 - 1e-9) & (p[:, 0] > 0) & (p[:, 0] < 6)
                                                       & (p[:, 2] > 0) & (p[:, 2] < 6))
    assert np.allclose(np.unique(np.round(p[:, 0], 9)), np.arange(13) * 0.5)
    floor = p[:, 1] == 0
    assert np.allclose(n[floor & (p[:, 0] > 0) & (p[:, 0] < 6) & (p[:, 2] > 0) & (p[:, 2] < 6)], (0, 1, 0))
    pl, _ = j.sample_surface(0.5, layers=2)
    assert np.isclose(j.distance(pl).min(), -0.5 * S3)  # the outer corner of layer 1
    assert np.all(pl[:, 1] >= -0.5 - 1e-12)


def test_mesh_and_boundaries_samples():
    m = Mesh(BOWL)
    p, n = m.sample_surface(0.08, role="collider")
    _, ud, _ = trimesh.proximity.closest_point(m.mesh, p[:400])
    assert ud.max() < 1e-9
    assert 0.75 * 0.08 < np.median(nn_spacing(p)) < 1.3 * 0.08
    # collider normals point out of the solid
    assert np.mean(m.distance(p[:200] + 0.02 * n[:200]) < 0) > 0.99
    pl, _ = m.sample_surface(0.03, layers=3, role="collider")
    assert np.all(m.distance(pl[::7]) >= -1e-6)  # the wall is 0.1 thick: layers stay inside it
    # composition: samples of all shapes, normals into free space, buried ones pruned
    b = Boundaries(containers=[Jar(3, 1)], colliders=[Box(0.6, (1, 0.3, 1)), Sphere(0.6, (2.2, 0.1, 2.2))])
    q, nq = b.sample_surface(0.1, layers=2)
    assert np.all(b.distance(q) <= 1e-9)
    assert not np.any(b.distance(q) < -(0.1 * S3 + 0.05 + 1e-9))
    assert np.allclose(np.linalg.norm(nq, axis=1), 1)
    top = np.isclose(q[:, 1], 0.6) & (np.abs(q[:, 0] - 1) < 0.25) & (np.abs(q[:, 2] - 1) < 0.25)
    assert top.sum() == 25 and np.allclose(nq[top], (0, 1, 0))  # the collider's top, pointing up into the fluid
    unpruned, _ = b.sample_surface(0.1, layers=2, prune=False)
    assert len(unpruned) > len(q)


def test_numpy_sampler_matches_the_fluid_kernel():
    """SDFGrid.sample is the host twin of the kernels' ``sdf_value`` / ``sdf_normal`` (section 6.1.1)."""
    import taichi as ti
    from isoflow.geometry import device as fluid

    @ti.kernel
    def run(sdf: ti.types.ndarray(dtype=ti.f32, ndim=3), u: ti.types.ndarray(dtype=ti.f32, ndim=1),
            x: ti.types.ndarray(dtype=ti.math.vec3, ndim=1), phi: ti.types.ndarray(dtype=ti.f32, ndim=1),
            nrm: ti.types.ndarray(dtype=ti.math.vec3, ndim=1)):
        s = fluid.sdf_info(u, 0)
        for i in range(x.shape[0]):
            phi[i] = fluid.sdf_value(sdf, s, x[i])
            nrm[i] = fluid.sdf_normal(sdf, s, x[i])

    g = scene().sdf_grid(0.2, margin=0.4)
    x = np.random.default_rng(5).uniform(g.lo - 1.0, g.hi + 1.0, (4000, 3)).astype(np.float32)  # also outside
    phi = np.zeros(len(x), np.float32)
    nrm = np.zeros((len(x), 3), np.float32)
    run(g.phi, np.array(fluid.sdf_info_values(g.origin, g.cell, g.dims), np.float32), x, phi, nrm)
    p, n = g.sample(x.astype(np.float64))
    assert np.abs(phi - p).max() < 1e-5 and np.abs(nrm - n).max() < 1e-3


def test_one_home_for_the_geometry_and_the_sketch_api_unchanged():
    """Shapes live in isoflow.geometry; isoflow.behaviors.boundary hands sketches the same objects,
    and the old module paths are gone (no shim left behind)."""
    import isoflow
    import isoflow.behaviors as b
    import isoflow.behaviors.boundary as bb
    import isoflow.geometry as geo
    for name in ("Shape", "Box", "Jar", "Cylinder", "Sphere", "Bowl", "Plane", "Mesh", "Wall", "Boundaries",
                 "SDFGrid", "rotation_matrix", "cache_dir", "leaked"):
        assert getattr(bb, name) is getattr(geo, name) and name in bb.__all__ and name in geo.__all__
    assert b.DistanceGrid is geo.DistanceGrid
    root = Path(isoflow.__file__).parent
    assert not (root / "sdf.py").exists() and not (root / "behaviors" / "boundary" / "geometry.py").exists()
