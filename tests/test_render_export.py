"""PLY particle export round trip through trimesh."""
import numpy as np
import trimesh

from isoflow import Stage
from isoflow.render import ParticleExporter, read_particles


def test_ply_round_trip(tmp_path):
    rng = np.random.default_rng(5)
    st = Stage()
    a = st.swarm("water", 50, space=None)
    pos = rng.uniform(-1, 1, (37, 3))
    vel = rng.normal(0, 1, (37, 3))
    col = rng.uniform(0, 1, (37, 3))
    a.add_points(pos, vel, color=col, size=0.05)
    a.set("density", rng.uniform(900, 1100, 37))
    b = st.swarm("smoke", 5, space=None)
    b.add_points(np.zeros((2, 3)))
    ex = ParticleExporter(tmp_path / "ply")
    files = ex.export(st, 7)
    assert sorted(f.name for f in files) == ["smoke_00007.ply", "water_00007.ply"]
    cloud = trimesh.load(tmp_path / "ply" / "water_00007.ply")
    assert isinstance(cloud, trimesh.PointCloud) and len(cloud.vertices) == 37
    got = read_particles(tmp_path / "ply" / "water_00007.ply")
    assert np.allclose(got["pos"], pos, atol=1e-6)
    assert np.allclose(got["vel"], vel, atol=1e-6)
    assert np.allclose(got["density"], a.get("density"))
    assert np.abs(got["color"] - col).max() <= 0.5 / 255 + 1e-6
    assert np.array_equal(got["id"], np.arange(37))
    assert sorted(p.name for p in (tmp_path / "ply").iterdir()) == ["smoke_00007.ply", "water_00007.ply"]


def test_an_empty_swarm_exports_an_empty_cloud(tmp_path):
    """A swarm with no agents on a frame (a tap before it opens) used to crash trimesh."""
    st = Stage()
    st.swarm("tap", 10, space=None)
    full = st.swarm("full", 4, space=None)
    full.add_points(np.ones((3, 3)))
    files = ParticleExporter(tmp_path).export(st, 0)
    got = read_particles(tmp_path / "tap_00000.ply")
    assert got["pos"].shape == (0, 3) and got["density"].shape == (0,) and got["id"].shape == (0,)
    head = (tmp_path / "tap_00000.ply").read_bytes().split(b"end_header\n")
    assert head[1] == b"" and b"element vertex 0\n" in head[0]
    assert head[0] == (tmp_path / "full_00000.ply").read_bytes().split(b"end_header\n")[0].replace(
        b"vertex 3", b"vertex 0")                                 # the same properties in every file
    assert np.allclose(read_particles(tmp_path / "full_00000.ply")["pos"], 1.0) and len(files) == 2
