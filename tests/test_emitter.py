"""Emitters (ISO report 6.2, the water tap): counts per second, recycling the oldest at capacity, kill volumes."""
import math

import numpy as np
import pytest

from isoflow import Stage
from isoflow.behaviors.emitter import Emitter, KillVolume, disc_lattice
from isoflow.behaviors.fluid import Fluid
from isoflow.behaviors.forces import Gravity


def tap_stage(capacity=2000, space="space", **params):
    st = Stage(timestep="fixed", dt=1 / 120)
    s = st.swarm("drops", capacity, space=space)
    e = Emitter(**params)
    s.behave(e)
    return st, s, e


@pytest.mark.parametrize("timestep", ["fixed", "adaptive"])
def test_emits_the_requested_count_per_second(timestep):
    st, s, e = tap_stage(rate=300.0)
    st.sim.timestep = timestep
    s.behave(Gravity())
    st.run(2.0)
    assert abs(s.n - 600) <= 1 and e.emitted == s.n
    np.testing.assert_array_equal(np.sort(s.get("id")), np.arange(s.n))


def test_fractional_rates_accumulate_across_steps():
    st, s, e = tap_stage(rate=7.5)
    st.sim.dt = 1 / 60
    st.run(4.0)
    assert s.n == 30


def test_at_capacity_the_oldest_agents_are_recycled():
    st, s, e = tap_stage(capacity=100, rate=300.0)
    st.run(1.0)                                           # 300 emitted into 100 slots
    ids = np.sort(s.get("id"))
    assert s.n == 100 and e.emitted == 300 and e.recycled == 200
    np.testing.assert_array_equal(ids, np.arange(200, 300))   # exactly the newest survive
    age = s.get("age")[np.argsort(s.get("id"))]
    assert np.all(np.diff(age) <= 1e-6)                    # older ids are older agents


def test_recycling_fills_dead_slots_first_then_the_oldest():
    st, s, e = tap_stage(capacity=60, rate=120.0)
    st.sim.dt = 1 / 60
    st.run(0.5)                                           # 60 agents, ids 0..59, at capacity
    assert s.n == 60
    ids = s.get("id")
    s.kill((ids % 3 == 0) & (ids >= 30))                  # kill 10 younger agents: holes in the ids
    st.substep(1 / 60)                                    # 2 new ones reuse 2 of the 10 dead slots
    alive = np.sort(s.get("id"))
    assert s.n == 52                                      # 8 dead dropped by the binning, 2 emitted
    assert set(alive) == (set(range(60)) - {i for i in range(30, 60) if i % 3 == 0}) | {60, 61}
    for _ in range(12):                                   # 24 more: the 8 free slots, then the 16 oldest
        st.substep(1 / 60)
    alive = np.sort(s.get("id"))
    assert s.n == 60 and alive[-1] == 85
    assert alive[0] == 16                                 # ids 0..15 (the oldest) were recycled


def test_without_recycling_the_emitter_stops_at_capacity():
    st, s, e = tap_stage(capacity=50, rate=300.0, recycle=False)
    st.run(0.5)
    assert s.n == 50
    np.testing.assert_array_equal(np.sort(s.get("id")), np.arange(50))


def test_jet_geometry_speed_spread_and_looks():
    st, s, e = tap_stage(rate=2000.0, position=(0.5, 1.0, -0.2), direction=(1.0, 1.0, 0.0), nozzle_radius=0.1,
                         speed=2.0, spread=10.0, color=(1.0, 0.5, 0.0), size=0.03, lifetime=5.0)
    s.add_param("hunger", 1, 0.7)
    st.substep(1 / 120)
    x, v = s.positions, s.velocities
    assert s.n == 16
    d = np.array([1.0, 1.0, 0.0]) / math.sqrt(2)
    np.testing.assert_allclose(np.linalg.norm(v, axis=1), 2.0, rtol=1e-5)
    assert np.all(v @ d / 2.0 >= math.cos(math.radians(10)) - 1e-6)
    r = x - np.array([0.5, 1.0, -0.2])
    along = r @ d
    assert np.all(along > -1e-6) and np.all(along <= 2.0 / 120 + 1e-5)   # out of the nozzle within a step
    assert np.all(np.linalg.norm(r - np.outer(along, d), axis=1) <= 0.1 + 2.0 / 120 * math.sin(math.radians(10)) + 1e-5)
    np.testing.assert_allclose(s.get("color"), np.tile([1.0, 0.5, 0.0], (16, 1)))
    assert np.all(s.get("size") == pytest.approx(0.03))
    assert np.all(s.get("lifetime") == pytest.approx(5.0)) and s.may_die
    np.testing.assert_allclose(s.get("hunger"), 0.7)                      # the sketch's own parameters
    assert np.all(s.get("mass") == 1.0)


def test_streams_are_continuous_at_high_speed():
    st, s, e = tap_stage(rate=600.0, speed=5.0, nozzle_radius=0.0, direction=(0.0, -1.0, 0.0))
    for _ in range(12):
        st.substep(1 / 120)
    y = np.sort(s.positions[:, 1])
    gaps = np.diff(y)
    # 600/s at 5 units/s: one agent every 1/120 unit, evenly spaced (no bands of a step)
    np.testing.assert_allclose(gaps, 5.0 / 600.0, rtol=1e-3)


def test_lifetimes_bound_the_population():
    st, s, e = tap_stage(rate=200.0, lifetime=0.5)
    st.run(2.0)
    assert abs(s.n - 100) <= 2
    assert s.get("age").max() < 0.5 + 1 / 120 + 1e-6     # agents that died this step go at the next binning


def test_same_seed_same_stream():
    out = []
    for seed in (1, 1, 2):
        st, s, e = tap_stage(rate=500.0, nozzle_radius=0.2, spread=30.0, speed_jitter=0.3, seed=seed)
        st.run(0.2)
        out.append(s.positions[np.argsort(s.get("id"))])
    np.testing.assert_array_equal(out[0], out[1])
    assert np.abs(out[0] - out[2]).max() > 1e-3


@pytest.mark.parametrize("shape,params,inside", [
    ("box", dict(lo=(-1, -1, -1), hi=(0, 0, 0)), lambda p: np.all((p >= -1) & (p <= 0), axis=1)),
    ("sphere", dict(center=(0.2, 0.1, 0.0), sphere_radius=0.4), lambda p: np.linalg.norm(p - [0.2, 0.1, 0], axis=1) <= 0.4),
    ("halfspace", dict(point=(0, 0.3, 0), normal=(0, 1, 0)), lambda p: p[:, 1] < 0.3),
])
@pytest.mark.parametrize("invert", [False, True])
def test_kill_volumes_remove_agents(shape, params, inside, invert):
    st = Stage()
    s = st.swarm("p", 500)
    p = np.random.default_rng(0).uniform(-1, 1, (500, 3))
    s.add_points(p)
    kv = KillVolume(shape=shape, invert=invert, **params)
    s.behave(kv)
    st.substep(1e-4)
    st.substep(1e-4)
    want = ~inside(p) if not invert else inside(p)
    assert s.n == int(want.sum()) and kv.killed == 500 - s.n
    np.testing.assert_allclose(np.sort(s.positions[:, 0]), np.sort(p[want, 0]), atol=1e-6)


def test_fluid_tap_emits_lattice_layers_at_rest_density():
    st = Stage()
    s = st.swarm("water", 4000, rest_density=1000.0)
    tap = Emitter.tap(position=(0, 0.5, 0), direction=(0, -1, 0), nozzle_radius=0.05, speed=1.0, spacing=0.02)
    s.behave(tap, Fluid(smoothing=0.04), Gravity(), KillVolume(shape="halfspace", point=(0, -0.5, 0)))
    per_layer = len(disc_lattice(0.05, 0.02))
    assert per_layer == 21 and tap.flow_rate() == pytest.approx(21 * 1.0 / 0.02)
    st.run(0.2)
    assert abs(tap.emitted - 0.2 * tap.flow_rate()) <= per_layer
    assert np.all(s.get("mass") == pytest.approx(1000.0 * 0.02 ** 3))
    assert np.all(s.get("size") == pytest.approx(0.01))
    assert np.isfinite(s.positions).all() and s.positions[:, 1].max() <= 0.5 + 1e-6
