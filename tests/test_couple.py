"""Interactions between swarms in one space: SPH-interpolated fluid velocity, equal and opposite drag,
avoiding another swarm."""
import numpy as np
import pytest

from isoflow import ParamError, Stage
from isoflow.behaviors.couple import AvoidSwarm, CarriedByFluid
from isoflow.behaviors.fluid import Fluid, block_mass
from isoflow.behaviors.flock import Flock


def poly6(r2, h):
    return np.where(r2 < h * h, 315 / (64 * np.pi * h ** 9) * np.clip(h * h - r2, 0, None) ** 3, 0.0)


def fluid_and_fish(nf=600, nfish=80, seed=0, **carried):
    rng = np.random.default_rng(seed)
    st = Stage()
    water = st.swarm("water", nf, rest_density=800.0)
    xw, vw = rng.uniform(0, 0.5, (nf, 3)), rng.normal(0, 0.5, (nf, 3))
    mw, rw = rng.uniform(0.05, 0.15, nf), rng.uniform(600, 1000, nf)
    water.add_points(xw, vw, mass=mw, density=rw)
    fish = st.swarm("fish", nfish)
    xf, vf = rng.uniform(0.05, 0.45, (nfish, 3)), rng.normal(0, 0.3, (nfish, 3))
    mf = rng.uniform(0.5, 2.0, nfish)
    fish.add_points(xf, vf, mass=mf)
    c = CarriedByFluid(water, smoothing=0.08, **carried)
    fish.behave(c)
    return st, water, fish, c, (xw, vw, mw, rw), (xf, vf, mf)


@pytest.mark.parametrize("normalize", [False, True])
def test_interpolated_fluid_velocity_equals_brute_force(normalize):
    st, water, fish, c, (xw, vw, mw, rw), (xf, vf, mf) = fluid_and_fish(drag=1.0, reaction=0.0, normalize=normalize)
    fish.set("vel", np.zeros((fish.n, 3)))
    st.prime()
    got = fish.get("acc")[np.argsort(fish.get("id"))]          # drag 1, v = 0: acc = u(x)
    r2 = ((xf[:, None] - xw[None]) ** 2).sum(-1)
    W = (mw / rw)[None] * poly6(r2, 0.08)
    u = W @ vw
    if normalize:
        u = np.where(W.sum(1, keepdims=True) > 0, u / np.maximum(W.sum(1, keepdims=True), 1e-300), 0.0)
    assert np.abs(u).max() > 0.05
    np.testing.assert_allclose(got, u, atol=2e-5 * max(1.0, np.abs(u).max()))
    assert np.abs(water.get("acc")).max() == 0.0                 # one-way coupling


def test_coupling_forces_are_equal_and_opposite():
    st, water, fish, c, (xw, vw, mw, rw), (xf, vf, mf) = fluid_and_fish(drag=3.0)
    st.prime()
    fa = fish.get("acc") * fish.get("mass")[:, None]
    wa = water.get("acc") * water.get("mass")[:, None]
    assert np.abs(fa).sum() > 1.0
    np.testing.assert_allclose(fa.sum(0) + wa.sum(0), 0.0, atol=1e-5 * np.abs(fa).sum())


def test_momentum_of_fish_and_fluid_is_conserved_over_time():
    st, water, fish, c, *_ = fluid_and_fish(drag=3.0)
    water.behave(Fluid(smoothing=0.06, rest_density=800.0, stiffness=200.0, eos="linear", clamp_pressure=False))
    st.sim.timestep, st.sim.dt = "fixed", 5e-4

    def momentum():
        return sum((s.get("mass")[:, None].astype(np.float64) * s.velocities).sum(0) for s in (water, fish))

    p0 = momentum()
    scale = sum(float((s.get("mass")[:, None] * np.abs(s.velocities)).sum()) for s in (water, fish))
    v0 = fish.velocities.copy()
    for _ in range(100):
        st.substep(5e-4)
    assert np.abs(fish.velocities - v0).max() > 1e-3             # the coupling did something
    assert np.abs(momentum() - p0).max() < 1e-5 * scale


def test_fish_in_a_moving_block_are_carried_along():
    st = Stage()
    s, h = 0.04, 0.08
    water = st.swarm("water", 4000)
    water.add_block(origin=(0, 0, 0), size=(0.8, 0.4, 0.4), spacing=s, velocity=(0.5, 0, 0),
                    mass=block_mass(1000.0, s, h))
    water.behave(Fluid(smoothing=h, stiffness=20000.0, viscosity=2.0))
    fish = st.swarm("fish", 10)
    fish.add_points(np.column_stack([np.linspace(0.2, 0.6, 10), np.full(10, 0.2), np.full(10, 0.2)]), mass=0.01)
    fish.behave(CarriedByFluid("water", drag=6.0, normalize=True))
    st.run(0.6)
    v = fish.velocities
    assert v[:, 0].mean() == pytest.approx(0.5, abs=0.05) and np.abs(v[:, 1:]).max() < 0.05


def test_a_flock_steers_away_from_a_fluid_surface():
    st = Stage()
    s, h = 0.04, 0.1
    water = st.swarm("water", 4000, static=True)             # a still pond: V_j = m_j / rho_j = s^3
    water.add_block(origin=(-0.4, -0.4, -0.4), size=(0.8, 0.4, 0.8), spacing=s, mass=1000.0 * s ** 3,
                    density=1000.0)
    birds = st.swarm("birds", 3)
    birds.add_points([[0.0, 0.05, 0.0], [0.0, 0.5, 0.0], [0.1, -0.05, 0.1]])   # just above, far above, inside
    av = AvoidSwarm(water, strength=4.0, smoothing=h)
    birds.behave(av)
    st.prime()
    a = birds.get("acc")[np.argsort(birds.get("id"))]
    assert a[0, 1] > 1.0 and np.abs(a[0, [0, 2]]).max() < 0.1 * a[0, 1]   # pushed up, off the surface
    np.testing.assert_allclose(a[1], 0.0)                                 # out of reach
    # brute force of -strength h grad c
    xw, mw, rw = water.positions, water.get("mass"), water.get("density")
    x = birds.positions[np.argsort(birds.get("id"))]
    d = x[:, None] - xw[None]
    r2 = (d * d).sum(-1)
    gw = np.where((r2 < h * h)[..., None], -6 * 315 / (64 * np.pi * h ** 9) * ((h * h - r2) ** 2)[..., None] * d, 0)
    ref = -4.0 * h * ((mw / rw)[None, :, None] * gw).sum(1)
    np.testing.assert_allclose(a, ref, atol=1e-4 * np.abs(ref).max())
    # with a flock steering too, birds over the water keep out of it
    birds2 = st.swarm("flock", 200)
    rng = np.random.default_rng(0)
    birds2.add_points(rng.uniform([-0.3, 0.15, -0.3], [0.3, 0.4, 0.3], (200, 3)), (0, -0.6, 0))
    birds2.behave(Flock(min_speed=0.3), AvoidSwarm(water, strength=8.0, smoothing=h))
    deepest = 0.0
    for _ in range(30):
        st.step(1 / 30)
        p = birds2.positions
        over = np.all(np.abs(p[:, [0, 2]]) < 0.38, axis=1)          # above the pond (not beside it)
        if over.any():
            deepest = min(deepest, float(p[over, 1].min()))
    assert deepest > -0.05                                             # none dived into the water


def test_couplings_need_a_shared_space():
    st = Stage()
    water = st.swarm("water", 10, space="a")
    water.add_points(np.zeros((1, 3)))
    fish = st.swarm("fish", 10, space="b")
    fish.add_points(np.zeros((1, 3)))
    fish.behave(CarriedByFluid(water, smoothing=0.1))
    with pytest.raises(ParamError, match="share one grid space"):
        st.prime()
