"""Integrators (ISO report section 3.3) on a harmonic oscillator; adaptive substeps."""
import math

import pytest

from isoflow import Stage, behaviors as b
from isoflow.behaviors.fluid import Fluid, block_mass


def oscillator_error(integrator, dt, T=2.0, omega=2.0):
    st = Stage(integrator=integrator, timestep="fixed", dt=dt)
    s = st.swarm("p", 1, space=None)
    s.add_points([[1.0, 0.0, 0.0]], [[0.0, 0.0, 0.0]])
    s.behave(b.Spring(stiffness=omega * omega))
    steps = round(T / dt)
    for _ in range(steps):
        st.substep(dt)
    x = s.positions[0, 0]
    return abs(x - math.cos(omega * steps * dt))


@pytest.mark.parametrize("integrator,order", [("leapfrog", 2), ("symplectic_euler", 1)])
def test_integrator_order_on_harmonic_oscillator(integrator, order):
    errs = [oscillator_error(integrator, dt) for dt in (0.02, 0.01, 0.005)]
    rates = [math.log2(errs[i] / errs[i + 1]) for i in range(2)]
    assert all(abs(r - order) < 0.25 for r in rates), (errs, rates)


def test_leapfrog_conserves_oscillator_energy():
    st = Stage(timestep="fixed", dt=0.05)
    s = st.swarm("p", 1, space=None)
    s.add_points([[1.0, 0.0, 0.0]])
    s.behave(b.Spring(stiffness=1.0))
    for _ in range(2000):  # ~16 periods
        st.substep(0.05)
    x, v = s.positions[0, 0], s.velocities[0, 0]
    assert 0.5 * (x * x + v * v) == pytest.approx(0.5, rel=2e-3)


def test_adaptive_steps_split_a_frame_by_the_cfl_bound():
    st = Stage(cfl=0.4, dt=1.0)
    f = st.swarm("fluid", 500)
    s, h = 0.05, 0.1
    f.add_block(size=0.3, spacing=s, velocity=(20.0, 0, 0), mass=block_mass(1000.0, s, h))
    fl = Fluid(smoothing=h, stiffness=50000.0, viscosity=1.0)
    f.behave(fl)
    k = st.step(1 / 30)
    c = fl.sound_speed()
    bound = 0.4 * h / (c + 20.0)
    assert k == math.ceil((1 / 30) / bound - 1e-9) or k == math.ceil((1 / 30) / bound) + 1
    assert st.time == pytest.approx(1 / 30)
    st.sim.speed = 2.0
    st.step(1 / 30)
    assert st.time == pytest.approx(3 / 30)


def test_fixed_steps_carry_the_remainder_across_frames():
    st = Stage(timestep="fixed", dt=0.1)   # the ISO report's IntegrationTimeStep
    s = st.swarm("p", 1, space=None)
    s.add_points([[0.0, 0.0, 0.0]], [[1.0, 0.0, 0.0]])
    steps = [st.step(1 / 30) for _ in range(9)]
    assert steps == [0, 0, 1, 0, 0, 1, 0, 0, 1]
    assert s.positions[0, 0] == pytest.approx(0.3)


def test_blow_up_is_reported_with_the_parameters():
    from isoflow import SimulationBlowUp
    st = Stage(timestep="fixed", dt=1 / 30)
    f = st.swarm("fluid", 300)
    f.add_block(size=0.3, spacing=0.05, mass=block_mass(1000.0, 0.05, 0.1), jitter=0.3)
    f.behave(Fluid(smoothing=0.1, stiffness=1e9))
    with pytest.raises(SimulationBlowUp, match=r"blew up at frame \d+.*fluid\.fluid\(.*stiffness=1e\+09"):
        for _ in range(20):
            st.step(1 / 30)


def test_gravity_is_folded_into_the_kick():
    st = Stage(timestep="fixed", dt=0.01)
    s = st.swarm("p", 2, space=None)
    s.add_points([[0.0, 1.0, 0.0]])
    s.behave(b.Gravity())
    for _ in range(100):
        st.substep(0.01)
    assert s.positions[0, 1] == pytest.approx(1.0 - 0.5 * 9.81, rel=1e-4)
    s.behaviors.disable("gravity")
    v = s.velocities[0, 1]
    st.substep(0.01)
    assert s.velocities[0, 1] == pytest.approx(v)


def test_behavior_stack_runs_in_order_and_changes_live():
    from isoflow.behaviors.base import Behavior

    calls = []

    class Mark(Behavior):
        def apply(self, dt):
            calls.append(self.name)

    st = Stage(timestep="fixed", dt=0.01)
    s = st.swarm("p", 4, space=None)
    s.add_points([[0.0, 0.0, 0.0]])
    s.behave(Mark(name="a"), Mark(name="b"), Mark(name="c"))
    assert s.behaviors.names() == ["a", "b", "c"]
    st.substep(0.01)
    calls.clear()
    st.substep(0.01)
    assert calls == ["a", "b", "c"]
    s.behaviors.move("c", 0)
    s.behaviors.disable("a")
    calls.clear()
    st.substep(0.01)
    assert calls == ["c", "b"]
    s.behaviors.remove("b")
    s.behaviors.enable("a")
    calls.clear()
    st.substep(0.01)
    assert calls == ["c", "a"]
    with pytest.raises(Exception, match=r"no behavior 'x'"):
        s.behaviors["x"]


def test_a_behavior_needing_a_missing_parameter_fails_clearly():
    from isoflow.behaviors.base import Behavior

    class Hungry(Behavior):
        reads = ("hunger",)

    st = Stage()
    s = st.swarm("p", 4, space=None)
    with pytest.raises(Exception, match=r"needs swarm parameter\(s\) hunger"):
        s.behave(Hungry())
    s.add_param("hunger", 1, 0.5)
    s.behave(Hungry())
    s.add_points([[0.0, 0.0, 0.0]])
    assert s.get("hunger")[0] == pytest.approx(0.5)
