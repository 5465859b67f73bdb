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
