"""SPH fluid (ISO report sections 2-3): conservation, symmetry, stability, live parameters."""
import numpy as np
import pytest

from isoflow import Stage
from isoflow.behaviors.fluid import Fluid, _force_pass, block_mass, lattice_density
from isoflow.kernels import poly6_at_zero


def cloud_stage(n=600, seed=0, **fluid):
    rng = np.random.default_rng(seed)
    st = Stage()
    f = st.swarm("fluid", n)
    pts = rng.uniform(0, 0.5, (n, 3))
    vel = rng.normal(0, 0.3, (n, 3))
    f.add_points(pts, vel, mass=rng.uniform(0.05, 0.15, n))
    f.behave(Fluid(smoothing=0.06, rest_density=600.0, **fluid))
    return st, f


def momentum(f):
    return (f.get("mass")[:, None].astype(np.float64) * f.velocities).sum(0)


@pytest.mark.parametrize("eos", ["linear", "tait"])
def test_internal_forces_conserve_linear_momentum(eos):
    st, f = cloud_stage(eos=eos, stiffness=200.0 if eos == "linear" else 2000.0, viscosity=2.0,
                        clamp_pressure=False)
    st.sim.timestep = "fixed"
    st.sim.dt = 2e-4
    p0 = momentum(f)
    scale = float((f.get("mass")[:, None] * np.abs(f.velocities)).sum())
    for _ in range(200):
        st.substep(2e-4)
    assert np.abs(f.get("density") - 600).max() > 1  # the forces were not trivial
    drift = np.abs(momentum(f) - p0).max()
    assert drift < 2e-5 * scale


def test_two_identical_drops_colliding_head_on_stay_mirror_symmetric():
    st = Stage()
    f = st.swarm("fluid", 2000)
    s, h = 0.05, 0.1
    m = block_mass(1000.0, s, h)
    a = f.add_block(origin=(-0.15, -0.15, 0.05), size=0.3, spacing=s, velocity=(0, 0, -1.5), mass=m,
                    jitter=0.1)
    pa = f.positions[a]
    f.add_points(pa * np.array([1, 1, -1]), (0, 0, 1.5), mass=m)
    half = len(pa)
    f.behave(Fluid(smoothing=h, stiffness=20000.0, viscosity=1.0))
    st.run(0.4)
    order = np.argsort(f.get("id"))
    p, v = f.positions[order], f.velocities[order]
    assert v[:half, 2].mean() > -1.0                  # they collided: the approach slowed down
    assert np.ptp(p[:, 0]) > 0.5                      # ... and splashed sideways
    mirror = p[half:] * np.array([1, 1, -1])
    assert np.abs(mirror - p[:half]).max() < 1e-3


@pytest.mark.parametrize("clamp,normalize,ke_max", [(True, False, 2e-3), (True, True, 2e-3)])
def test_block_at_rest_with_tait_stays_at_rest(clamp, normalize, ke_max):
    st = Stage()
    f = st.swarm("fluid", 1200)
    s, h = 0.05, 0.1
    f.add_block(origin=(0, 0, 0), size=0.5, spacing=s, mass=block_mass(1000.0, s, h), jitter=0.02)
    f.behave(Fluid(smoothing=h, eos="tait", stiffness=50000.0, viscosity=2.0, clamp_pressure=clamp,
                   normalize_density=normalize))
    kes = []
    for _ in range(60):  # 2 s of 1/30 s frames
        st.step(1 / 30)
        kes.append(f.kinetic_energy() / f.get("mass").sum())
    assert np.all(np.isfinite(f.positions))
    assert max(kes) < ke_max                   # (m/s)^2: the jitter's energy, no explosion
    assert kes[-1] < kes[0]                    # free surface: jitter pressure relaxes, energy decays


def test_interior_lattice_density_is_rest_density():
    s, h = 0.05, 0.1
    m = block_mass(1000.0, s, h)
    st = Stage()
    f = st.swarm("fluid", 4000)
    f.add_block(size=0.75, spacing=s, mass=m)
    fl = Fluid(smoothing=h)
    f.behave(fl)
    st.prime()
    p, rho = f.positions, f.get("density")
    centre = np.all(np.abs(p - 0.375) < 0.1, axis=1)
    assert rho[centre] == pytest.approx(1000.0, rel=1e-4)
    assert lattice_density(s, h, m) == pytest.approx(1000.0)


def test_seed_demo_rest_density_gives_no_initial_pressure():
    # ISO report appendix: h = 1/3 - 0.01 below the spacing 1/3, rho0 = m W(0): agents see only themselves
    h, m = 1 / 3 - 0.01, 0.1
    st = Stage()
    f = st.swarm("fluid", 432)
    f.add_block(origin=(0.3, 0.0, 3.5), size=2, spacing=1 / 3, mass=m)
    f.behave(Fluid(smoothing=h, rest_density=m * poly6_at_zero(h), eos="linear", stiffness=0.1013))
    st.prime()
    assert f.n == 216
    assert np.abs(f.get("pressure")).max() < 1e-4
    assert np.abs(f.get("acc")).max() < 1e-4


def test_normalized_density_keeps_the_interior_and_lifts_the_corners():
    s, h = 0.05, 0.1
    st = Stage()
    f = st.swarm("fluid", 2000)
    f.add_block(size=0.5, spacing=s, mass=block_mass(1000.0, s, h))
    fl = Fluid(smoothing=h)
    f.behave(fl)
    st.prime()
    raw = f.get("density")
    fl.normalize_density = True
    st.prime()
    rho = f.get("density")
    p = f.positions
    interior = np.all(np.abs(p - 0.25) < 0.1, axis=1)
    assert rho[interior] == pytest.approx(1000.0, rel=1e-4)   # a uniform field is reproduced
    corner = np.argmin(raw)
    assert rho[corner] > raw[corner] * 1.1                    # the free surface deficiency shrinks


def test_parameters_change_between_frames_without_recompiling():
    st, f = cloud_stage(n=300)
    st.step(1 / 30)
    compiled = len(_force_pass._primal.compiled_kernel_data_by_key) \
        if hasattr(_force_pass._primal, "compiled_kernel_data_by_key") else len(_force_pass._primal.compiled_kernels)
    fl = f.behaviors["fluid"]
    for k, v in [("stiffness", 123.0), ("viscosity", 0.5), ("smoothing", 0.08), ("rest_density", 700.0),
                 ("eos", "linear"), ("gamma", 5.0)]:
        setattr(fl, k, v)
        st.step(1 / 30)
    after = len(_force_pass._primal.compiled_kernel_data_by_key) \
        if hasattr(_force_pass._primal, "compiled_kernel_data_by_key") else len(_force_pass._primal.compiled_kernels)
    assert after == compiled


def test_unknown_and_out_of_range_fluid_parameters_fail_clearly():
    with pytest.raises(Exception, match=r"unknown parameter .fluid.stifness.*did you mean 'stiffness'"):
        Fluid(stifness=1.0)
    with pytest.raises(Exception, match=r"smoothing = -1: is below the minimum; expected a number in"):
        Fluid(smoothing=-1.0)
    with pytest.raises(Exception, match=r"eos = 'tate' is not valid \(did you mean 'tait'\?\)"):
        Fluid(eos="tate")


@pytest.mark.parametrize("eos", ["linear", "tait"])
def test_density_pressure_and_accelerations_equal_the_seed_equations(eos):
    """eqs. 6+13 (density), 9/10 (pressure), 8+14 (pressure), 11+15 and 12 (viscosity), brute force."""
    rng = np.random.default_rng(0)
    n, h, mu, rho0, k = 400, 0.1, 2.0, 500.0, 1000.0
    x, v = rng.uniform(0, 0.4, (n, 3)), rng.normal(0, 1, (n, 3))
    m = rng.uniform(0.05, 0.15, n)
    st = Stage()
    f = st.swarm("fluid", n)
    f.add_points(x, v, mass=m)
    f.behave(Fluid(smoothing=h, rest_density=rho0, eos=eos, stiffness=k, viscosity=mu, clamp_pressure=False,
                   gradient_correction=False))
    st.prime()
    ids = f.get("id")
    X, V, M = x[ids], v[ids], m[ids]
    d = X[:, None] - X[None]
    r = np.linalg.norm(d, axis=-1)
    inside = r < h
    W = np.where(inside, 315 / (64 * np.pi * h ** 9) * (h * h - r * r) ** 3, 0)
    rho = (M[None] * W).sum(1)
    p = k * (rho - rho0) if eos == "linear" else k * ((rho / rho0) ** 7 - 1)
    pair = inside & (r > 0)
    with np.errstate(invalid="ignore", divide="ignore"):
        gw = np.where(pair[..., None], (-45 / (np.pi * h ** 6) * (h - r) ** 2 / r)[..., None] * d, 0)
    lap = np.where(pair, 45 / (np.pi * h ** 6) * (h - r), 0)
    a_p = -(M[None, :, None] * (p[:, None] / rho[:, None] ** 2 + p[None, :] / rho[None, :] ** 2)[..., None]
            * gw).sum(1)
    a_v = mu / rho[:, None] * (M[None, :, None] / rho[None, :, None] * lap[..., None]
                               * (V[None] - V[:, None])).sum(1)
    np.testing.assert_allclose(f.get("density"), rho, rtol=2e-6)
    np.testing.assert_allclose(f.get("pressure"), p, atol=2e-6 * np.abs(p).max())
    ref = a_p + a_v
    np.testing.assert_allclose(f.get("acc"), ref, atol=5e-6 * np.abs(ref).max())


@pytest.mark.parametrize("walls", ["none", "wall_weights", "virtual_particles", "mirror_particles"])
@pytest.mark.parametrize("cell_size", [None, 0.03])
def test_passes_grouped_by_cell_equal_one_agent_at_a_time(monkeypatch, walls, cell_size):
    """The CPU's cell-grouped passes (cells >= h: chunks of agents tested together against the
    cell's nine rows; finer cells: per-agent rows) sum the same neighbours in the same order as
    the GPU layout: the same results up to float rounding."""
    import isoflow.space as space_module
    from isoflow.behaviors import Gravity
    from isoflow.behaviors.boundary import MirrorParticles, VirtualParticles, WallWeights
    from isoflow.geometry import Box

    def run(by_cell, steps):
        monkeypatch.setattr(space_module, "BY_CELL", by_cell)
        st = Stage()
        st.space("space", bounds=((0.0, 0.0, 0.0), (0.5, 0.4, 0.3)), cell_size=cell_size)
        f = st.swarm("fluid", 600)
        s, h = 0.02, 0.04
        f.add_block(origin=(0.02, 0.02, 0.02), size=(0.2, 0.14, 0.16), spacing=s, mass=block_mass(1100.0, s, h))
        f.set("vel", np.random.default_rng(1).normal(0, 0.2, (f.n, 3)).astype(np.float32))
        f.behave(Fluid(smoothing=h, viscosity=1.0), Gravity())
        if walls != "none":
            method = {"wall_weights": WallWeights, "virtual_particles": VirtualParticles,
                      "mirror_particles": MirrorParticles}[walls]
            f.behave(method(Box(size=(0.5, 0.4, 0.3), center=(0.25, 0.2, 0.15))))
        for _ in range(steps):
            st.substep(2e-4)
        return {k: f.get(k) for k in ("id", "pos", "vel", "density", "pressure", "acc")}

    for steps, tol in ((1, 1e-5), (5, 1e-4)):
        a, b = run(True, steps), run(False, steps)
        assert np.array_equal(a["id"], b["id"])
        for k in ("pos", "vel", "density", "pressure", "acc"):
            scale = np.abs(b[k]).max()
            assert np.abs(a[k] - b[k]).max() <= tol * scale, (k, steps)
        assert b["pressure"].max() > 1.0 and np.abs(b["acc"]).max() > 1.0   # the sums were not trivial
