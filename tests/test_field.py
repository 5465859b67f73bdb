"""Force fields (ISO report 1.1.2): trilinear sampling, static fields, images, dynamic and stirred fields."""
import math

import numpy as np
import pytest

from isoflow import ParamError, Stage
from isoflow.behaviors.field import (ForceField, StirField, VectorGrid, _field_force, divergence,
                                     node_positions)


def agents(points, vel=None, capacity=None):
    st = Stage()
    s = st.swarm("p", capacity or len(points), space=None)
    s.add_points(np.asarray(points, float), None if vel is None else np.asarray(vel, float))
    return st, s


def by_id(s, name):
    return s.get(name)[np.argsort(s.get("id"))]


# -- sampling ------------------------------------------------------------------------------
def test_sampling_is_exact_on_a_linear_field_in_3d():
    rng = np.random.default_rng(0)
    A, b = rng.normal(size=(3, 3)), rng.normal(size=3)
    origin, cell, dims = (-1.0, -0.5, 0.2), (0.1, 0.2, 0.15), (21, 8, 10)
    grid = VectorGrid(node_positions(origin, cell, dims) @ A.T + b, origin, cell)
    lo, hi = grid.bounds()
    x = rng.uniform(lo, hi, (500, 3))
    np.testing.assert_allclose(grid.sample(x), x @ A.T + b, atol=2e-5)
    st, s = agents(x)
    s.behave(ForceField(grid))
    st.prime()
    np.testing.assert_allclose(by_id(s, "acc"), x @ A.T + b, atol=2e-5)


def test_sampling_is_exact_on_a_linear_field_in_2d():
    rng = np.random.default_rng(1)
    A, b = rng.normal(size=(2, 2)), rng.normal(size=2)
    origin, cell = (0.0, 0.0, 0.0), (0.05, 0.1, 1.0)
    X = node_positions(origin, cell, (30, 12, 1))[:, :, 0, :2]
    grid = VectorGrid(X @ A.T + b, origin, cell)          # (nx, ny, 2): the x-y plane
    assert grid.is_2d and grid.dims == (30, 12, 1)
    x = np.column_stack([rng.uniform(0, 1.45, 400), rng.uniform(0, 1.1, 400), rng.uniform(-5, 5, 400)])
    st, s = agents(x)
    s.behave(ForceField(grid, strength=2.0))
    st.prime()
    want = 2.0 * np.column_stack([x[:, :2] @ A.T + b, np.zeros(400)])
    np.testing.assert_allclose(by_id(s, "acc"), want, atol=3e-5)       # extruded along z


def test_outside_the_grid_clamp_zero_or_repeat():
    v = node_positions((0, 0, 0), 0.25, (5, 5, 5))             # F(x) = x on [0, 1]^3
    far = np.array([[2.0, 0.5, 0.5], [-1.0, 0.5, 0.5]])
    np.testing.assert_allclose(VectorGrid(v, cell=0.25).sample(far), [[1, 0.5, 0.5], [0, 0.5, 0.5]], atol=1e-6)
    np.testing.assert_allclose(VectorGrid(v, cell=0.25, outside="zero").sample(far), 0.0)
    noise = VectorGrid.curl_noise(lo=(0, 0, 0), hi=(1, 1, 1), cell=0.1, outside="repeat", seed=3)
    period = np.asarray(noise.cell) * np.asarray(noise.dims)
    p = np.random.default_rng(2).uniform(0, 1, (100, 3))
    np.testing.assert_allclose(noise.sample(p + period * [1, -2, 3]), noise.sample(p), atol=1e-5)
    # the repeating noise tiles without a seam: the wrap-around step is like any other step
    vals = noise.values
    jump = np.abs(vals[0] - vals[-1]).mean()
    step = np.abs(np.diff(vals, axis=0)).mean()
    assert jump < 1.5 * step


# -- static fields ----------------------------------------------------------------------------
@pytest.mark.parametrize("plane", [False, True])
def test_curl_noise_is_divergence_free(plane):
    g = VectorGrid.curl_noise(lo=(0, 0, 0), hi=(1, 1, 1), cell=0.01 if plane else 0.02, scale=0.5, octaves=1,
                              plane=plane, amplitude=1.5)
    v = g.values.astype(np.float64)
    speed = np.sqrt((v * v).sum(-1).mean())
    assert speed == pytest.approx(1.5, rel=1e-3)
    div = divergence(v, g.cell)
    axes = 2 if plane else 3
    grad = np.sqrt(sum(np.gradient(v[..., i], g.cell[i], axis=i) ** 2 for i in range(axes)).mean())
    assert np.sqrt((div ** 2).mean()) < 0.01 * grad


def test_vortex_swirls_and_sink_pulls():
    vx = VectorGrid.vortex(center=(0, 0, 0), axis=(0, 0, 1), strength=1.0, core=0.1, cell=0.05)
    p = np.array([[0.5, 0.0, 0.3], [0.0, -0.4, -0.2]])
    v = vx.sample(p)
    np.testing.assert_allclose(v[0], [0, 0.5 / (0.25 + 0.01), 0], rtol=2e-2, atol=1e-3)
    assert abs(v[1] @ [0, -0.4, 0]) < 1e-3 and v[1][0] > 0      # counter-clockwise about +z
    sk = VectorGrid.sink(center=(0.2, 0, 0), strength=1.0, core=0.1, cell=0.05)
    d = sk.sample([[0.7, 0.3, -0.1]])[0]
    r = np.array([0.5, 0.3, -0.1])
    assert d @ r / (np.linalg.norm(d) * np.linalg.norm(r)) < -0.999
    src = VectorGrid.sink(center=(0.2, 0, 0), strength=-1.0, core=0.1, cell=0.05)
    assert src.sample([[0.7, 0.3, -0.1]])[0] @ r > 0


def test_velocity_mode_carries_agents_at_the_field_velocity():
    st, s = agents(np.random.default_rng(0).uniform(-0.5, 0.5, (20, 3)))
    s.behave(ForceField(VectorGrid.uniform((0.5, -0.2, 0.1)), mode="velocity", drag=4.0))
    st.run(3.0)
    np.testing.assert_allclose(s.velocities, np.tile([0.5, -0.2, 0.1], (20, 1)), atol=1e-4)


def test_fields_from_npy_and_images(tmp_path):
    import imageio.v3 as iio
    v = np.random.default_rng(0).normal(size=(6, 5, 4, 3)).astype(np.float32)
    np.save(tmp_path / "f.npy", v)
    g = VectorGrid.load(tmp_path / "f.npy", origin=(1, 2, 3), cell=0.5)
    np.testing.assert_allclose(g.sample([[1.5, 2.0, 3.5]])[0], v[1, 0, 1], atol=1e-6)
    # RGB flow map: red 255, green 128 is (+1, ~0); the top row of the image is at high y
    img = np.zeros((4, 8, 3), np.uint8)
    img[..., 0], img[..., 1] = 255, 128
    img[0, :, 1] = 255                                     # top row: green full
    iio.imwrite(tmp_path / "flow.png", img)
    g = VectorGrid.from_image(tmp_path / "flow.png", lo=(0, 0, 0), hi=(7, 3, 0), mode="rgb", scale=2.0)
    assert g.dims == (8, 4, 1)
    np.testing.assert_allclose(g.sample([[3.0, 0.0, 9.0]])[0], [2.0, 2 * (2 * 128 / 255 - 1), 0], atol=1e-5)
    np.testing.assert_allclose(g.sample([[3.0, 3.0, 0.0]])[0], [2.0, 2.0, 0], atol=1e-5)
    # grayscale ramp brighter to the right: the gradient pushes right, the curl flows down
    ramp = np.tile(np.linspace(0, 255, 11).astype(np.uint8), (6, 1))
    iio.imwrite(tmp_path / "ramp.png", ramp)
    lo, hi = (0, 0, 0), (1, 0.5, 0)
    slope = 1.0                                            # brightness 0..1 over x in 0..1
    grad = VectorGrid.from_image(tmp_path / "ramp.png", lo, hi, mode="gradient", scale=3.0)
    np.testing.assert_allclose(grad.sample([[0.5, 0.25, 0]])[0], [3.0 * slope, 0, 0], atol=0.02)
    curl = VectorGrid.from_image(tmp_path / "ramp.png", lo, hi, mode="curl", scale=3.0)
    np.testing.assert_allclose(curl.sample([[0.5, 0.25, 0]])[0], [0, -3.0 * slope, 0], atol=0.02)


# -- dynamic fields -----------------------------------------------------------------------------
def _ncompiled(k):
    p = k._primal
    return len(p.compiled_kernel_data_by_key) if hasattr(p, "compiled_kernel_data_by_key") \
        else len(p.compiled_kernels)


def test_set_and_update_change_the_field_between_frames_without_recompiling():
    st, s = agents([[0.1, 0.2, 0.3]])
    g = VectorGrid.uniform((1, 0, 0))
    f = ForceField(g)
    s.behave(f)
    st.prime()
    np.testing.assert_allclose(s.get("acc")[0], [1, 0, 0], atol=1e-6)
    before = _ncompiled(_field_force)
    g.set(np.broadcast_to([0.0, 2.0, 0.0], (2, 2, 2, 3)))
    st.prime()
    np.testing.assert_allclose(s.get("acc")[0], [0, 2, 0], atol=1e-6)
    g.update(lambda v: v * 0.5 + g.nodes * 0.0 + [0, 0, 1])
    st.prime()
    np.testing.assert_allclose(s.get("acc")[0], [0, 1, 1], atol=1e-6)
    g.set(np.broadcast_to([3.0, 0.0, 0.0], (4, 3, 5, 3)))   # another resolution
    f.mode, f.offset = "velocity", (0.5, 0.5, 0.5)
    st.prime()
    np.testing.assert_allclose(s.get("acc")[0], [6, 0, 0], atol=1e-5)
    assert _ncompiled(_field_force) == before


def test_stirred_field_follows_agent_motion_and_moves_another_swarm():
    st = Stage()
    grid = VectorGrid(np.zeros((21, 21, 1, 3)), origin=(-1, -1, 0), cell=0.1)   # 2D, 2 x 2 units
    walkers = st.swarm("walkers", 200, space=None)
    rng = np.random.default_rng(0)
    walkers.add_points(np.column_stack([rng.uniform(-0.8, -0.2, 200), rng.uniform(-0.3, 0.3, 200),
                                        np.zeros(200)]), (0.6, 0.0, 0.0))
    walkers.behave(StirField(grid, stir=10.0, decay=0.2, diffusion=0.0))
    dust = st.swarm("dust", 50, space=None)
    dust.add_points(np.column_stack([np.full(50, -0.3), rng.uniform(-0.2, 0.2, 50), np.zeros(50)]))
    dust.behave(ForceField(grid, mode="velocity", drag=3.0))
    st.run(0.6)
    at = grid.sample(walkers.positions)
    assert np.median(at[:, 0]) > 0.5 and np.abs(at[:, 1:]).max() < 0.05     # the field moves with them
    far = grid.sample([[0.0, 0.9, 0.0], [-0.9, -0.9, 0.0]])
    assert np.abs(far).max() < 1e-3                                          # nothing stirred there
    assert dust.velocities[:, 0].mean() > 0.3                                # the stirred field carries dust
    # once the walkers stop, the field decays at `decay` (and diffusion spreads it)
    walkers.behaviors["stir"].stir = 0.0
    v0 = grid.values.copy()
    st.run(1.0)
    np.testing.assert_allclose(grid.values, v0 * math.exp(-0.2 * 1.0), atol=1e-4)
    walkers.behaviors["stir"].diffusion = 0.05
    peak = np.abs(grid.values).max()
    st.run(0.5)
    assert np.abs(grid.values).max() < peak * math.exp(-0.2 * 0.5) * 0.999   # diffusion flattens the peak


def test_field_rejects_bad_shapes():
    with pytest.raises(ParamError, match="shape"):
        VectorGrid(np.zeros((4, 4)))
    with pytest.raises(ParamError, match="StirField needs"):
        StirField(np.zeros((2, 2, 2, 3)))
