"""Grid space: counting-sort binning and neighbour search equal brute force."""
import numpy as np
import pytest

from isoflow import GridSpace, Stage


def brute_force(p, q, radius, same):
    d = np.linalg.norm(p[:, None, :] - q[None, :, :], axis=-1)
    out = []
    for i in range(len(p)):
        js = set(np.nonzero(d[i] < radius)[0].tolist())
        if same:
            js.discard(i)
        out.append(js)
    return out


def lists(offsets, idx):
    return [set(idx[offsets[i]:offsets[i + 1]].tolist()) for i in range(len(offsets) - 1)]


@pytest.mark.parametrize("bounds", [None, ((-1, -1, -1), (1, 1, 1))])
@pytest.mark.parametrize("radius", [0.15, 0.4])
def test_neighbors_equal_brute_force(bounds, radius):
    rng = np.random.default_rng(7)
    pts = rng.uniform(-1, 1, (1500, 3))
    pts[:100] *= 4.0                               # well outside a fixed grid
    pts[100:200] = np.round(pts[100:200] / 0.2) * 0.2  # exactly on cell borders
    st = Stage()
    sp = st.space("s", bounds=bounds, cell_size=0.2)
    a = st.swarm("a", 2000, space=sp)
    a.add_points(pts)
    sp.bin()
    p = a.positions
    off, idx = sp.neighbor_lists(a, radius)
    assert lists(off, idx) == brute_force(p, p, radius, True)


def test_two_swarms_share_a_space_and_radius_larger_than_cell():
    rng = np.random.default_rng(8)
    st = Stage()
    sp = st.space("s", cell_size=0.1)
    a = st.swarm("a", 500, space=sp)
    b = st.swarm("b", 800, space=sp)
    a.add_points(rng.uniform(0, 1, (400, 3)))
    b.add_points(rng.uniform(-0.5, 1.5, (700, 3)))
    sp.bin()
    off, idx = sp.neighbor_lists(a, 0.25, other=b)
    assert lists(off, idx) == brute_force(a.positions, b.positions, 0.25, False)


def test_sort_is_by_cell_and_keeps_every_agent():
    rng = np.random.default_rng(9)
    st = Stage()
    sp = st.space("s", bounds=((0, 0, 0), (1, 1, 1)), cell_size=0.25)
    a = st.swarm("a", 300, space=sp)
    pts = rng.uniform(0, 1, (300, 3))
    a.add_points(pts, color=np.tile([0.1, 0.2, 0.3], (300, 1)))
    a.set("mass", np.arange(300, dtype=np.float32))
    sp.bin()
    ids = a.get("id")
    assert sorted(ids.tolist()) == list(range(300))
    # every parameter travelled with its agent
    np.testing.assert_allclose(a.positions, pts[ids].astype(np.float32))
    np.testing.assert_allclose(a.get("mass"), ids.astype(np.float32))
    cells = np.minimum((a.positions // 0.25).astype(int), 3)
    lin = cells[:, 0] + 4 * (cells[:, 1] + 4 * cells[:, 2])
    assert np.all(np.diff(lin) >= 0)


def test_sort_is_deterministic_and_parallel_path_agrees():
    rng = np.random.default_rng(10)
    pts = rng.uniform(0, 1, (1000, 3))
    orders = []
    for serial in (True, False):
        st = Stage()
        sp = st.space("s", bounds=((0, 0, 0), (1, 1, 1)), cell_size=0.1)
        sp.serial = serial
        a = st.swarm("a", 1000, space=sp)
        a.add_points(pts)
        sp.bin()
        orders.append(a.get("id"))
        off, idx = sp.neighbor_lists(a, 0.1)
        assert lists(off, idx) == brute_force(a.positions, a.positions, 0.1, True)
    cells = [np.floor(pts[o] / 0.1).astype(int) for o in orders]
    np.testing.assert_array_equal(cells[0], cells[1])


def test_dead_agents_are_dropped_and_nan_never_indexes_out_of_range():
    st = Stage()
    sp = st.space("s", bounds=((0, 0, 0), (1, 1, 1)), cell_size=0.2)
    a = st.swarm("a", 100, space=sp)
    pts = np.random.default_rng(1).uniform(0, 1, (50, 3))
    a.add_points(pts)
    mask = np.zeros(50, bool)
    mask[::5] = True
    a.kill(mask)
    sp.bin()
    assert a.n == 40
    assert not set(a.get("id").tolist()) & set(np.nonzero(mask)[0].tolist())
    b = st.swarm("b", 10, space=sp)
    b.add_points(np.zeros((3, 3)))
    # a NaN position (from outside isoflow) must bin into a valid cell
    p = b.positions
    p[1] = np.nan
    from isoflow.swarm import _write_f3
    _write_f3(b.f3, 0, 0, p.astype(np.float32))
    sp.bin()
    assert b.n == 3


def test_space_bounds_must_be_ordered():
    with pytest.raises(Exception, match="hi > lo"):
        GridSpace(bounds=((0, 0, 0), (1, -1, 1)))
