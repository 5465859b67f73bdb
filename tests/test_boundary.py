"""Boundaries that hold (ISO report sections 2.1.3, 4.1.3, 5.1.1, 6.1): the three methods, tested.

Every method must keep a falling drop and a 20 m/s agent inside, bring a water
column to rest, and (wall weights and virtual particles) give the hydrostatic
pressure; wall weights also give the rest density at the wall.
"""
from pathlib import Path

import numpy as np
import pytest

from isoflow import GeometryError, Stage, behaviors as b
from isoflow.behaviors.boundary import METHODS, WallWeights
from isoflow.behaviors.fluid import Fluid, block_mass
from isoflow.geometry import Boundaries, Box, Jar, Mesh, Sphere

ROOT = Path(__file__).resolve().parents[1]
G = 9.81


def fluid_stage(method, geometry, n, spacing, **fluid):
    st = Stage()
    f = st.swarm("fluid", n)
    h = 2 * spacing
    fl = Fluid(smoothing=h, **{"stiffness": 20000.0, "viscosity": 5.0, **fluid})
    f.behave(fl, b.Gravity(), METHODS[method](geometry))
    return st, f


def leaked(boundaries, f, spacing) -> int:
    """Agents deeper than half a spacing in solid (what counts as a leak)."""
    return int(np.sum(boundaries.distance(f.positions) < -0.5 * spacing))


@pytest.mark.parametrize("method", list(METHODS))
def test_a_2000_agent_drop_falling_1_m_into_the_jar_does_not_leak(method):
    s = 0.024
    # splash jets leave at up to ~9 m/s and single droplets climb to ~2.8 m: walls 4 m tall, so
    # nothing spills over the rim (what the test checks is leaking through the walls)
    jar = Jar(length=0.8, height=4.0, corner=(-0.4, 0.0, -0.4))
    st, f = fluid_stage(method, jar, 2300, s)
    f.add_block(origin=(-0.156, 1.0, -0.156), size=13 * s, spacing=s, mass=block_mass(1000.0, s, 2 * s))
    assert 2000 <= f.n <= 2300
    bnd = Boundaries([jar])
    worst = 0
    for _ in range(90):              # 3 s
        st.step(1 / 30)
        worst = max(worst, leaked(bnd, f, s))
    assert worst == 0
    assert np.percentile(f.positions[:, 1], 99) < 0.4     # it landed and stayed down


@pytest.mark.parametrize("method", list(METHODS))
def test_a_single_agent_shot_at_20_m_s_into_a_wall_does_not_leak(method):
    s = 0.024
    box = Box(size=(0.6, 0.6, 0.6), center=(0.0, 0.3, 0.0))
    st, f = fluid_stage(method, box, 4, s)
    f.add_points([[0.0, 0.3, 0.0]], [[20.0, 0.0, 0.0]], mass=block_mass(1000.0, s, 2 * s))
    bnd = Boundaries([box])
    worst, xmax = 0, 0.0
    for _ in range(90):
        st.step(1 / 30)
        worst = max(worst, leaked(bnd, f, s))
        xmax = max(xmax, float(f.positions[0, 0]))
    assert worst == 0
    assert xmax > 0.2                           # it did run into the wall at x = 0.3


_COLUMNS: dict = {}


def settled_column(method):
    """A 0.4 m water column in a closed box after 3 s, then 0.5 s of pressure readings."""
    if method in _COLUMNS:
        return _COLUMNS[method]
    s, H = 0.04, 0.4
    box = Box(size=(0.4, 0.8, 0.24), center=(0.2, 0.4, 0.12))
    st, f = fluid_stage(method, box, 700, s, viscosity=10.0)
    f.add_block(origin=(0, 0, 0), size=(0.4, H, 0.24), spacing=s, mass=block_mass(1000.0, s, 2 * s))
    st.run(3.0)
    ke = f.kinetic_energy() / f.get("mass").sum()
    ratios = []
    for _ in range(15):
        st.step(1 / 30)
        p = f.positions
        top = np.percentile(p[:, 1], 99) + s / 2      # the settled free surface
        mid = np.abs(p[:, 1] - top / 2) < s           # the cross-section at mid-depth
        ratios.append(f.get("pressure")[mid].mean() / (1000.0 * G * (top - top / 2)))
    _COLUMNS[method] = {"ke": ke, "H": H, "ratio": float(np.mean(ratios)), "leaked": leaked(Boundaries([box]), f, s)}
    return _COLUMNS[method]


@pytest.mark.parametrize("method", list(METHODS))
def test_a_water_column_in_a_closed_box_comes_to_rest(method):
    c = settled_column(method)
    assert c["ke"] < 1e-3 * G * c["H"]
    assert c["leaked"] == 0


@pytest.mark.parametrize("method", ["wall_weights", "virtual_particles"])
def test_settled_column_pressure_is_hydrostatic(method):
    # mid-depth pressure, averaged over the cross-section and 0.5 s, against rho0 g (H - y)
    assert settled_column(method)["ratio"] == pytest.approx(1.0, abs=0.10)


def test_wall_weights_give_the_rest_density_at_the_wall_and_nothing_else_does():
    s, h = 0.04, 0.08
    box = Box(size=(0.8, 0.8, 0.8), center=(0.4, 0.4, 0.4))
    first_layer = {}
    for method in ("none", "wall_weights"):
        st = Stage()
        f = st.swarm("fluid", 2500)
        f.add_block(origin=(0, 0, 0), size=(0.8, 0.24, 0.8), spacing=s, mass=block_mass(1000.0, s, h))
        f.behave(Fluid(smoothing=h), *([WallWeights(box)] if method != "none" else []))
        st.prime()
        p = f.positions
        layer = (p[:, 1] < s) & (np.abs(p[:, 0] - 0.4) < 0.2) & (np.abs(p[:, 2] - 0.4) < 0.2)
        first_layer[method] = f.get("density")[layer]
    assert first_layer["wall_weights"] == pytest.approx(1000.0, rel=0.05)
    assert first_layer["none"].max() < 0.85 * 1000.0      # the kernel below the wall is missing


def test_fluid_dropped_into_the_mesh_bowl_stays_inside():
    s, scale = 0.02, 0.4
    bowl = Mesh(ROOT / "assets" / "bowl.obj", scale=scale)      # cavity: sphere r = 0.36 about (0, 0.4, 0)
    floor = Box(size=(1.2, 1.2, 1.2), center=(0.0, 0.6, 0.0))
    geo = Boundaries(containers=[floor], colliders=[bowl])
    st = Stage()
    f = st.swarm("fluid", 1200)
    f.add_block(origin=(-0.1, 0.25, -0.1), size=0.2, spacing=s, mass=block_mass(1000.0, s, 2 * s))
    f.behave(Fluid(smoothing=2 * s, stiffness=20000.0, viscosity=5.0), b.Gravity(), WallWeights(geo))
    centre, r_in = np.array([0.0, 0.4, 0.0]), 0.36
    worst = 0
    for _ in range(45):              # 1.5 s
        st.step(1 / 30)
        p = f.positions
        below_rim = p[:, 1] < centre[1]
        outside_cavity = np.linalg.norm(p - centre, axis=1) > r_in + 0.5 * s
        worst = max(worst, int(np.sum(below_rim & outside_cavity)))
    assert worst == 0
    assert f.positions[:, 1].min() > 0.04 - 0.5 * s       # resting on the cavity's bottom (y = 0.04)


def test_mirror_particles_need_planar_walls():
    st, f = fluid_stage("mirror_particles", Sphere(radius=0.5), 10, 0.05)
    f.add_points([[0.0, 0.0, 0.0]], mass=0.1)
    with pytest.raises(GeometryError, match="mirror particles need planar walls"):
        st.step(1 / 30)


def test_a_mirror_is_made_for_each_wall_of_a_corner():
    s = 0.05
    box = Box(size=(1, 1, 1), center=(0.5, 0.5, 0.5))
    st, f = fluid_stage("mirror_particles", box, 10, s)
    f.add_points([[0.02, 0.03, 0.04], [0.5, 0.5, 0.5]], mass=block_mass(1000.0, s, 2 * s))
    st.prime()
    m = f.behaviors["walls"].mirrors
    assert m.n == 3                                  # three walls near the corner agent, none for the other
    got = np.sort(m.positions, axis=0)
    want = np.sort(np.array([[-0.02, 0.03, 0.04], [0.02, -0.03, 0.04], [0.02, 0.03, -0.04]]), axis=0)
    np.testing.assert_allclose(got, want, atol=1e-3)   # mirrored at the state the step sums over
