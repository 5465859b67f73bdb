"""Flocking (Reynolds 1987, 1999): rules on tiny configurations, grid vs brute force, worlds, SDF avoidance."""
import math

import numpy as np
import pytest

from isoflow import ParamError, Stage
from isoflow.behaviors.flock import Flock, _steer_pass, box_distance

ONLY = dict(separation=0.0, alignment=0.0, cohesion=0.0, cruise=0.0)


def flock_stage(points, vel=None, space=True, **params):
    st = Stage()
    s = st.swarm("birds", max(len(points), 1), space="space" if space else None)
    s.add_points(np.asarray(points, float), None if vel is None else np.asarray(vel, float))
    fl = Flock(**params)
    s.behave(fl)
    return st, s, fl


def acc_by_id(s):
    return s.get("acc")[np.argsort(s.get("id"))]


# -- numpy reference of the steering rules ---------------------------------------------
def _truncate(v, m):
    n = np.linalg.norm(v, axis=-1, keepdims=True)
    return np.where(n > m, v * (m / np.maximum(n, 1e-300)), v)


def _toward(d, speed):
    n = np.linalg.norm(d, axis=-1, keepdims=True)
    return np.where(n > 1e-12, d * (speed / np.maximum(n, 1e-300)), 0.0)


def reference_steering(X, V, fl: Flock, box=None):
    """Brute force over all pairs (minimum image in a periodic box of edges ``box``)."""
    X, V = X.astype(np.float64), V.astype(np.float64)
    n = len(X)
    d = X[None, :, :] - X[:, None, :]                     # d[i, j] = x_j - x_i
    if box is not None:
        d -= box * np.round(d / box)
    r2 = (d * d).sum(-1)
    off = ~np.eye(n, dtype=bool)
    sp = np.linalg.norm(V, axis=1)
    hd = np.where(sp[:, None] > 1e-6, V / np.maximum(sp[:, None], 1e-300), 0.0)
    cosf = math.cos(math.radians(fl.fov / 2)) if fl.fov < 360 else -2.0
    vis = (sp[:, None] <= 1e-6) | (cosf <= -1) | ((d * hd[:, None]).sum(-1) >= cosf * np.sqrt(r2))
    vis &= off
    vmax, ag, fm = fl.max_speed, fl.agility, fl.max_force
    st = lambda des: _truncate(ag * (des - V), fm)
    g = ag * vmax
    a = np.zeros_like(X)
    m = vis & (r2 < fl.separation_radius ** 2) & (r2 > 1e-20)
    with np.errstate(divide="ignore", invalid="ignore"):
        sep = -(np.where(m[..., None], d / r2[..., None], 0.0)).sum(1)
    a += np.where(m.any(1)[:, None], fl.separation * _truncate(g * fl.separation_radius * sep, fm), 0.0)
    m = vis & (r2 < fl.alignment_radius ** 2)
    ali = (m[..., None] * V[None, :, :]).sum(1)
    a += np.where(m.any(1)[:, None], fl.alignment * st(_toward(ali, sp[:, None])), 0.0)
    m = vis & (r2 < fl.cohesion_radius ** 2)
    cnt = np.maximum(m.sum(1), 1)[:, None]
    coh = (m[..., None] * d).sum(1) / cnt
    a += np.where(m.any(1)[:, None], fl.cohesion * _truncate(g / fl.cohesion_radius * coh, fm), 0.0)
    if fl.cruise:
        a += fl.cruise * _truncate(ag * (fl.cruise_speed - sp)[:, None] * hd, fm)
    if fl.seek:
        a += fl.seek * st(_toward(np.asarray(fl.seek_target) - X, vmax))
    return a


# -- the three rules on tiny configurations ------------------------------------------------
def test_two_agents_too_close_separate():
    st, s, fl = flock_stage([[0, 0, 0], [0.02, 0, 0]], alignment=0.0, cohesion=0.0, min_speed=0.0, fov=360.0)
    st.prime()
    a = acc_by_id(s)
    limit = fl.separation * min(fl.agility * fl.max_speed, fl.max_force)
    np.testing.assert_allclose(a, [[-limit, 0, 0], [limit, 0, 0]], atol=1e-5)
    st.run(0.5)
    x = s.positions
    assert np.linalg.norm(x[0] - x[1]) > fl.separation_radius     # they moved apart


def test_aligned_agents_stay_aligned():
    g = np.stack(np.meshgrid(*[np.arange(4) * 0.06] * 3, indexing="ij"), -1).reshape(-1, 3)
    v = np.tile([0.4, 0.2, 0.0], (len(g), 1))
    st, s, fl = flock_stage(g, v, cohesion=0.0, separation_radius=0.05)   # lattice spacing 0.06
    st.run(1.0)
    vel = s.velocities
    heading = vel / np.linalg.norm(vel, axis=1, keepdims=True)
    want = np.array([0.4, 0.2, 0.0]) / np.linalg.norm([0.4, 0.2, 0.0])
    assert np.abs(heading - want).max() < 1e-5
    assert np.linalg.norm(vel, axis=1).min() > 0.4            # accelerated toward max_speed


def test_alignment_orders_a_disordered_group():
    rng = np.random.default_rng(3)
    x = rng.uniform(0, 0.15, (40, 3))
    v = rng.normal(0, 1, (40, 3))
    st, s, fl = flock_stage(x, v, separation=0.0, cohesion=0.0, alignment_radius=0.5, fov=360.0)
    order = lambda: np.linalg.norm(s.velocities.mean(0)) / np.linalg.norm(s.velocities, axis=1).mean()
    before = order()
    st.run(2.0)
    assert before < 0.5 < 0.95 < order()


def test_cohesion_pulls_toward_the_centroid():
    pts = [[0, 0, 0], [0.1, 0, 0], [0, 0.08, 0], [0.05, 0.05, 0.1]]
    st, s, fl = flock_stage(pts, separation=0.0, alignment=0.0, cohesion_radius=0.2, fov=360.0, max_force=50.0)
    st.prime()
    a = acc_by_id(s)
    P = np.asarray(pts, float)
    for i in range(4):
        c = np.delete(P, i, 0).mean(0) - P[i]
        cos = a[i] @ c / (np.linalg.norm(a[i]) * np.linalg.norm(c))
        assert cos > 0.99999
        # flock centring: g (c - x) / r_c with g = agility * max_speed
        want = fl.cohesion * fl.agility * fl.max_speed * np.linalg.norm(c) / 0.2
        assert np.linalg.norm(a[i]) == pytest.approx(want, rel=1e-5)


def test_field_of_view_excludes_agents_behind():
    pts = [[0, 0, 0], [-0.03, 0, 0]]          # agent 1 is behind agent 0 (both fly +x)
    v = [[0.5, 0, 0], [0.5, 0, 0]]
    st, s, fl = flock_stage(pts, v, alignment=0.0, cohesion=0.0, cruise=0.0, fov=180.0)
    st.prime()
    a = acc_by_id(s)
    np.testing.assert_allclose(a[0], 0.0, atol=1e-7)       # sees no one
    assert a[1][0] < -0.1                                   # sees agent 0 ahead: pushed back
    fl.fov = 360.0
    st.prime()
    assert acc_by_id(s)[0][0] > 0.1                         # now it feels the one behind


# -- grid neighbours == brute force -------------------------------------------------------
@pytest.mark.parametrize("by_cell", [True, False])
@pytest.mark.parametrize("world,fov,size", [("open", 250.0, 0.8), ("wrap", 250.0, 0.8), ("open", 120.0, 0.8),
                                            ("open", 250.0, 0.35), ("wrap", 120.0, 0.35)])
def test_grid_flock_matches_brute_force(monkeypatch, world, fov, size, by_cell):
    """Both neighbour layouts (the CPU's cell-grouped chunks, the GPU's one agent per thread)
    against all pairs; the small box packs up to ~20 agents in a cell (several chunks), and
    some agents at rest see all around."""
    import isoflow.space as space_module
    monkeypatch.setattr(space_module, "BY_CELL", by_cell)
    rng = np.random.default_rng(7)
    n = 700
    x = rng.uniform(0, size, (n, 3))
    v = rng.normal(0, 0.6, (n, 3))
    v[:40] = 0.0
    params = dict(separation_radius=0.06, alignment_radius=0.1, cohesion_radius=0.13, fov=fov,
                  separation=1.3, alignment=0.7, cohesion=0.9, seek=0.2, seek_target=(0.3, 0.5, 0.1),
                  max_force=3.0, agility=5.0)
    if world == "wrap":
        params.update(world="wrap", bounds_lo=(0, 0, 0), bounds_hi=(size, size, size))
    st, s, fl = flock_stage(x, v, **params)
    st.prime()
    ids = s.get("id")
    got = s.get("acc")
    ref = reference_steering(x[ids], v[ids], fl, box=size if world == "wrap" else None)
    assert np.abs(ref).max() > 1.0
    np.testing.assert_allclose(got, ref, atol=2e-4 * np.abs(ref).max())


def test_wrap_world_neighbours_across_the_seam():
    st, s, fl = flock_stage([[0.01, 0.5, 0.5], [0.99, 0.5, 0.5]], alignment=0.0, cohesion=0.0, world="wrap",
                            bounds_lo=(0, 0, 0), bounds_hi=(1, 1, 1))
    st.prime()
    a = acc_by_id(s)
    assert a[0][0] > 0.1 and a[1][0] < -0.1                 # they are 0.02 apart through the seam
    s.set("vel", [[-0.5, 0, 0], [0.5, 0, 0]])
    st.run(0.3)
    x = s.positions
    assert np.all((x >= 0) & (x < 1))


# -- seek, arrive, flee, wander ------------------------------------------------------------
def test_seek_reaches_the_target():
    st, s, fl = flock_stage([[0, 0, 0]], space=False, **ONLY, seek=1.0, seek_target=(1.5, 0.5, 0.0),
                            min_speed=0.0)
    st.run(3.0)
    dist = [np.linalg.norm(s.positions[0] - np.array([1.5, 0.5, 0.0]))]
    for _ in range(30):                       # seek overshoots and circles close to the target
        st.step(1 / 30)
        dist.append(np.linalg.norm(s.positions[0] - np.array([1.5, 0.5, 0.0])))
    assert min(dist) < 0.05


def test_arrive_stops_at_the_target():
    st, s, fl = flock_stage([[0, 0, 0]], space=False, **ONLY, arrive=1.0, arrive_target=(1.0, -0.5, 0.5),
                            min_speed=0.0, arrive_radius=0.5)
    st.run(6.0)
    assert np.linalg.norm(s.positions[0] - np.array([1.0, -0.5, 0.5])) < 0.01
    assert np.linalg.norm(s.velocities[0]) < 0.02


def test_live_target_moves_between_frames():
    st, s, fl = flock_stage([[0, 0, 0]], space=False, **ONLY, arrive=1.0, arrive_target=(1.0, 0, 0),
                            min_speed=0.0)
    st.run(4.0)
    fl.arrive_target = (0.0, 1.0, 0.0)
    st.run(5.0)
    assert np.linalg.norm(s.positions[0] - np.array([0.0, 1.0, 0.0])) < 0.02


def test_flee_only_within_its_radius():
    st, s, fl = flock_stage([[0.3, 0, 0], [2.0, 0, 0]], space=False, **ONLY, flee=1.0, flee_target=(0, 0, 0),
                            flee_radius=1.0)
    st.prime()
    a = acc_by_id(s)
    assert a[0][0] > 0.1 and np.abs(a[1]).max() == 0.0


def wander_run(seed):
    rng = np.random.default_rng(0)
    st = Stage()
    s = st.swarm("birds", 50)
    s.add_points(rng.uniform(-1, 1, (50, 3)), rng.normal(0, 0.5, (50, 3)))
    s.behave(Flock(**ONLY, wander=1.0, seed=seed))
    st.run(1.0)
    return s.positions[np.argsort(s.get("id"))]


def test_wander_is_reproducible_and_independent_of_agent_order():
    a = wander_run(seed=1)
    np.testing.assert_array_equal(a, wander_run(seed=1))
    assert np.abs(wander_run(seed=2) - a).max() > 1e-3
    # the same agents (ids) in another memory order (another space sorts them otherwise) fly the same
    st = Stage()
    s = st.swarm("birds", 50)
    rng = np.random.default_rng(0)
    s.add_points(rng.uniform(-1, 1, (50, 3)), rng.normal(0, 0.5, (50, 3)))
    s.behave(Flock(**ONLY, wander=1.0, seed=1))
    s2 = st.swarm("birds2", 50, space=st.space("other"))   # another space: another sort order
    rng = np.random.default_rng(0)
    s2.add_points(rng.uniform(-1, 1, (50, 3)), rng.normal(0, 0.5, (50, 3)))
    st.space("other").cell_size = 0.37
    st.space("other")._explicit_cell = True
    s2.behave(Flock(**ONLY, wander=1.0, seed=1))
    st.run(1.0)
    p1 = s.positions[np.argsort(s.get("id"))]
    p2 = s2.positions[np.argsort(s2.get("id"))]
    np.testing.assert_allclose(p1, p2, atol=1e-6)


# -- worlds and obstacles -------------------------------------------------------------------
def box_sdf(lo=(0, 0, 0), hi=(1, 1, 1), cell=0.05, pad=0.2):
    origin = np.asarray(lo, float) - pad
    dims = tuple(int(np.ceil((h - l + 2 * pad) / cell)) + 1 for l, h in zip(lo, hi))
    return box_distance(lo, hi, origin, cell, dims), origin, cell


@pytest.mark.parametrize("hard", [False, True])
def test_sdf_avoidance_keeps_agents_inside_a_box(hard):
    rng = np.random.default_rng(1)
    n = 300
    x = rng.uniform(0.2, 0.8, (n, 3))
    v = rng.normal(0, 1, (n, 3))
    v = v / np.linalg.norm(v, axis=1, keepdims=True)
    st, s, fl = flock_stage(x, v, sdf=box_sdf(), hard_wall=hard, min_speed=0.5, separation_radius=0.03)
    worst = 1.0
    for _ in range(90):
        st.step(1 / 30)
        p = s.positions
        worst = min(worst, float(np.minimum(p, 1 - p).min()))
    assert worst > 0.02                       # the steering alone keeps them off the walls
    assert np.linalg.norm(s.velocities, axis=1).min() >= 0.5 - 1e-5   # they kept flying, along the walls


def test_sdf_obstacle_is_avoided():
    # a ball obstacle in the middle of open space: phi = |x - c| - r (positive outside the solid)
    cell, lo = 0.05, np.array([-1.0, -1.0, -1.0])
    ax = lo[0] + cell * np.arange(41)
    P = np.stack(np.meshgrid(ax, ax, ax, indexing="ij"), -1)
    phi = np.linalg.norm(P, axis=-1) - 0.3
    x = np.column_stack([np.full(20, -0.9), np.linspace(-0.05, 0.05, 20), np.zeros(20)])
    st, s, fl = flock_stage(x, np.tile([1.0, 0, 0], (20, 1)), **ONLY, sdf=(phi, lo, cell), hard_wall=False,
                            min_speed=1.0)
    closest = 1.0
    for _ in range(60):
        st.step(1 / 30)
        closest = min(closest, float(np.linalg.norm(s.positions, axis=1).min()))
    assert closest > 0.3


def test_soft_box_world_turns_agents_back():
    rng = np.random.default_rng(2)
    x = rng.uniform(-0.5, 0.5, (200, 3))
    v = rng.normal(0, 1, (200, 3))
    st, s, fl = flock_stage(x, v, world="box", bounds_lo=(-1, -1, -1), bounds_hi=(1, 1, 1))
    for _ in range(90):
        st.step(1 / 30)
        assert np.abs(s.positions).max() < 1.0


def test_wrap_world_must_fit_the_neighbourhood():
    st, s, fl = flock_stage([[0, 0, 0]], world="wrap", bounds_lo=(0, 0, 0), bounds_hi=(0.2, 1, 1))
    with pytest.raises(ParamError, match="twice the largest"):
        st.prime()


# -- speed limits, looks, live parameters ----------------------------------------------------
def test_speed_stays_between_min_and_max():
    rng = np.random.default_rng(5)
    x = rng.uniform(0, 0.5, (300, 3))
    v = rng.normal(0, 3, (300, 3))
    st, s, fl = flock_stage(x, v, max_speed=1.2, min_speed=0.4, max_force=20.0)
    for _ in range(10):
        st.step(1 / 30)
        sp = np.linalg.norm(s.velocities, axis=1)
        assert sp.max() <= 1.2 * (1 + 1e-6) and sp.min() >= 0.4 * (1 - 1e-6)


def test_size_and_color_rows_are_set_for_shaders():
    rng = np.random.default_rng(5)
    st, s, fl = flock_stage(rng.uniform(0, 0.5, (50, 3)), rng.normal(0, 1, (50, 3)), color_by="speed")
    st.step(1 / 30)
    assert np.all(s.get("size") == pytest.approx(fl.size))
    sp = np.linalg.norm(s.velocities, axis=1) / fl.max_speed
    c0, c1 = np.array(fl.color_slow), np.array(fl.color_fast)
    np.testing.assert_allclose(s.get("color"), c0 + (c1 - c0) * np.minimum(sp, 1)[:, None], atol=1e-5)
    fl.color_by = "heading"
    st.step(1 / 30)
    v = s.velocities
    np.testing.assert_allclose(s.get("color"), 0.5 + 0.5 * v / np.linalg.norm(v, axis=1, keepdims=True), atol=1e-5)


def _ncompiled(k):
    p = k._primal
    return len(p.compiled_kernel_data_by_key) if hasattr(p, "compiled_kernel_data_by_key") \
        else len(p.compiled_kernels)


def test_parameters_change_between_frames_without_recompiling():
    rng = np.random.default_rng(0)
    st, s, fl = flock_stage(rng.uniform(0, 0.5, (100, 3)), rng.normal(0, 1, (100, 3)))
    st.step(1 / 30)
    before = _ncompiled(_steer_pass)
    for k, v in [("separation", 2.0), ("cohesion_radius", 0.2), ("fov", 120.0), ("seek", 1.0),
                 ("seek_target", (1.0, 2.0, 3.0)), ("wander", 0.5), ("world", "box"), ("max_speed", 2.0),
                 ("color_by", "heading")]:
        setattr(fl, k, v)
        st.step(1 / 30)
    assert _ncompiled(_steer_pass) == before


def test_avoidance_accepts_the_boundary_geometry():
    geometry = pytest.importorskip("isoflow.geometry")
    box = geometry.Box(1.0, center=(0.5, 0.5, 0.5))                  # the unit box, positive inside
    rng = np.random.default_rng(4)
    x = rng.uniform(0.2, 0.8, (150, 3))
    v = rng.normal(0, 1, (150, 3))
    for sdf in (box, geometry.Boundaries(containers=[box]).sdf_grid(0.05)):
        st, s, fl = flock_stage(x, v, sdf=sdf, hard_wall=False, min_speed=0.5)
        for _ in range(45):
            st.step(1 / 30)
        p = s.positions
        assert np.minimum(p, 1 - p).min() > 0.0
