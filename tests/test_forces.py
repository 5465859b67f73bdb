"""Forces: drag, attractors and repulsors, jitter (counter RNG), speed limit, damping."""
import math

import numpy as np
import pytest

from isoflow import ParamError, Stage
from isoflow import rng
from isoflow.behaviors.forces import (_attract, Attractor, Damping, Drag, Gravity, Jitter, Repulsor,
                                      SpeedLimit)


def one_swarm(points, vel=None, space=None, **stage):
    st = Stage(**stage)
    s = st.swarm("p", len(points), space=space)
    s.add_points(np.asarray(points, float), None if vel is None else np.asarray(vel, float))
    return st, s


def by_id(s, name):
    return s.get(name)[np.argsort(s.get("id"))]


# -- drag --------------------------------------------------------------------------------
def test_linear_drag_decays_velocity_exponentially():
    st, s = one_swarm([[0, 0, 0]], [[2.0, 0, -1.0]], timestep="fixed", dt=1e-3)
    s.behave(Drag(linear=1.5))
    for _ in range(1000):
        st.substep(1e-3)
    # leap-frog sees velocity-dependent forces at half-step velocities: first order, error ~ k dt
    np.testing.assert_allclose(s.velocities[0], np.array([2.0, 0, -1.0]) * math.exp(-1.5), rtol=2e-3)


def test_quadratic_drag_reaches_terminal_velocity_under_gravity():
    st, s = one_swarm([[0, 0, 0]])
    s.behave(Gravity(), Drag(linear=0.0, quadratic=0.4))
    st.run(5.0)
    assert s.velocities[0, 1] == pytest.approx(-math.sqrt(9.81 / 0.4), rel=1e-3)


def test_agents_drift_with_the_wind():
    st, s = one_swarm(np.zeros((3, 3)))
    s.behave(Drag(linear=2.0, wind=(1.0, 0.5, 0.0)))
    st.run(4.0)
    np.testing.assert_allclose(s.velocities, np.tile([1.0, 0.5, 0.0], (3, 1)), atol=1e-3)


# -- attractors ----------------------------------------------------------------------------
@pytest.mark.parametrize("falloff", ["constant", "linear", "smooth", "inverse_square"])
def test_attractor_acceleration_equals_the_formula(falloff):
    rng_ = np.random.default_rng(0)
    x = rng_.uniform(-1, 1, (200, 3))
    st, s = one_swarm(x)
    a = Attractor(point=(0.2, -0.1, 0.3), strength=3.0, reach=0.9, falloff=falloff, softening=0.2)
    s.behave(a)
    st.prime()
    e = np.array(a.point) - x
    r = np.linalg.norm(e, axis=1)
    q = r / 0.9
    f = {"constant": np.ones_like(q), "linear": 1 - q, "smooth": (1 - q * q) ** 2,
         "inverse_square": 0.04 / (r * r + 0.04)}[falloff]
    want = np.where((r < 0.9)[:, None], 3.0 * f[:, None] * e / r[:, None], 0.0)
    np.testing.assert_allclose(by_id(s, "acc"), want, atol=1e-5)


def test_attractor_point_is_live_and_repulsor_pushes_away():
    st, s = one_swarm([[0, 0, 0]])
    a = Attractor(point=(1, 0, 0), reach=0.0, falloff="constant", strength=2.0)
    s.behave(a)
    st.prime()
    np.testing.assert_allclose(s.get("acc")[0], [2, 0, 0], atol=1e-6)
    compiled = len(_attract._primal.compiled_kernel_data_by_key) if hasattr(
        _attract._primal, "compiled_kernel_data_by_key") else len(_attract._primal.compiled_kernels)
    a.point = (0, -3, 0)                 # the mouse moved
    st.prime()
    np.testing.assert_allclose(s.get("acc")[0], [0, -2, 0], atol=1e-6)
    s.behaviors.remove("attractor")
    s.behave(Repulsor(point=(0.1, 0, 0), strength=4.0, reach=0.5, falloff="constant"))
    st.prime()
    np.testing.assert_allclose(s.get("acc")[0], [-4, 0, 0], atol=1e-6)
    after = len(_attract._primal.compiled_kernel_data_by_key) if hasattr(
        _attract._primal, "compiled_kernel_data_by_key") else len(_attract._primal.compiled_kernels)
    assert after == compiled


def test_attractor_without_radius_needs_a_global_falloff():
    st, s = one_swarm([[0, 0, 0]])
    s.behave(Attractor(point=(1, 0, 0), reach=0.0, falloff="smooth"))
    with pytest.raises(ParamError, match="needs a reach"):
        st.prime()


# -- jitter --------------------------------------------------------------------------------
def jitter_run(seed, space=None, cell=None, n=64):
    rng_ = np.random.default_rng(1)
    st = Stage()
    if space is not None:
        st.space(space, cell_size=cell)
    s = st.swarm("p", n, space=space)
    s.add_points(rng_.uniform(-1, 1, (n, 3)))
    s.behave(Jitter(strength=0.5, seed=seed))
    st.run(0.5)
    return by_id(s, "pos"), by_id(s, "vel")


def test_jitter_is_reproducible_with_the_same_seed():
    a = jitter_run(seed=3)
    b = jitter_run(seed=3)
    np.testing.assert_array_equal(a[0], b[0])
    c = jitter_run(seed=4)
    assert np.abs(c[0] - a[0]).max() > 1e-3


def test_jitter_does_not_depend_on_the_agents_memory_order():
    a = jitter_run(seed=3)                                     # never re-sorted
    b = jitter_run(seed=3, space="grid", cell=0.21)            # re-sorted by cell every step
    np.testing.assert_allclose(a[0], b[0], atol=1e-6)
    np.testing.assert_allclose(a[1], b[1], atol=1e-6)


def test_jitter_is_a_velocity_random_walk_independent_of_the_step():
    out = []
    for dt in (1 / 120, 1 / 30):
        st = Stage(timestep="fixed", dt=dt)
        s = st.swarm("p", 4000, space=None)
        s.add_points(np.zeros((4000, 3)))
        s.behave(Jitter(strength=0.5, axes=(1, 1, 0)))
        st.run(1.0)
        v = s.velocities
        out.append(v[:, :2].std())
        assert np.abs(v[:, 2]).max() == 0.0
    # std of the velocity after t = 1 s is strength * sqrt(t), whatever the step
    assert out[0] == pytest.approx(0.5, rel=0.05) and out[1] == pytest.approx(0.5, rel=0.05)


def test_counter_rng_matches_its_numpy_twin():
    import taichi as ti

    @ti.kernel
    def draw(out: ti.types.ndarray(dtype=ti.f32, ndim=1)):
        for i in range(out.shape[0]):
            out[i] = rng.uniform(i, 17, 99, 2)

    out = ti.ndarray(ti.f32, 1000)
    draw(out)
    np.testing.assert_array_equal(out.to_numpy(), rng.uniform_np(np.arange(1000), 17, 99, 2).astype(np.float32))
    u = out.to_numpy()
    assert 0.45 < u.mean() < 0.55 and 0 <= u.min() and u.max() < 1


# -- speed limit, damping -----------------------------------------------------------------
def test_speed_limit_holds_under_a_strong_pull():
    rng_ = np.random.default_rng(2)
    st, s = one_swarm(rng_.uniform(-1, 1, (100, 3)), rng_.normal(0, 0.1, (100, 3)))
    s.behave(Attractor(strength=50.0, reach=0.0, falloff="constant"), SpeedLimit(max_speed=0.7, min_speed=0.2))
    for _ in range(20):
        st.step(1 / 30)
        sp = np.linalg.norm(s.velocities, axis=1)
        assert sp.max() <= 0.7 * (1 + 1e-6) and sp.min() >= 0.2 * (1 - 1e-6)


def test_damping_is_exact_exponential_decay():
    st, s = one_swarm([[0, 0, 0]], [[1.0, 2.0, 0.0]], timestep="fixed", dt=0.01)
    s.behave(Damping(rate=0.8))
    st.run(1.0)
    np.testing.assert_allclose(s.velocities[0], np.array([1.0, 2.0, 0.0]) * math.exp(-0.8), rtol=1e-5)
