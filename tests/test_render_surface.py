"""The surface style and --export-surface: pysplashsurf meshes, drawn and written as PLY."""
import numpy as np
import pytest
import trimesh

from isoflow import Stage
from isoflow.errors import RenderError
from isoflow.render import Camera, DrawList, RenderSettings, Renderer, render_frames
from isoflow.render.surface import reconstruct

SPACING = 0.05


def blob(radius=0.5, velocity=(1.0, -2.0, 0.5)):
    g = np.stack(np.meshgrid(*[np.arange(-12, 13)] * 3, indexing="ij"), -1).reshape(-1, 3) * SPACING
    g = g[np.linalg.norm(g, axis=1) < radius]
    st = Stage()
    s = st.swarm("water", len(g), space=None)
    s.add_points(g, np.tile(velocity, (len(g), 1)), size=SPACING / 2)
    return s


def test_blob_surface_is_closed_with_the_blob_volume():
    s = blob()
    v, f, vel = reconstruct(s, RenderSettings())
    tm = trimesh.Trimesh(v, f, process=False)
    assert tm.is_watertight
    volume = s.n * SPACING ** 3               # the volume the agents stand for
    assert abs(tm.volume - volume) < 0.1 * volume
    assert abs(tm.volume - 4 / 3 * np.pi * 0.5 ** 3) < 0.1 * volume
    assert np.allclose(vel, [1.0, -2.0, 0.5], atol=1e-4)   # uniform velocity interpolates to itself


def test_surface_style_draws_the_mesh():
    s = blob()
    r = Renderer(120, 90)
    cam = Camera(position=(0.0, 0.0, 3.0), target=(0.0, 0.0, 0.0))
    st = RenderSettings(width=120, height=90, background=(0.0, 0.0, 0.0), style="surface",
                        surface_color=(0.0, 0.5, 1.0), ambient=1.0, specular=0.0)
    dl = DrawList()
    dl.particles(s)
    r.render(dl, cam, st)
    img = r.to_numpy()
    assert tuple(img[45, 60]) == (0, 128, 255)
    lit = img.sum(axis=2) > 0
    # the disc of a radius-0.5 sphere seen from 3 units away
    k = cam.pixels_per_unit(90)
    assert abs(lit.sum() - np.pi * (0.5 * k / np.sqrt(3.0 ** 2 - 0.25)) ** 2) < 0.15 * lit.sum()


def test_export_surface_writes_ply_with_velocity(tmp_path):
    s = blob(velocity=(0.25, 0.0, -1.0))
    st = RenderSettings(width=64, height=48, style="liquid")
    cam = Camera(position=(0.0, 0.0, 3.0), target=(0.0, 0.0, 0.0))

    def draw(i):
        dl = DrawList()
        dl.particles(s)
        return dl

    res = render_frames(tmp_path / "f_%03d.png", draw, cam, st, frames=2, progress=False,
                        surface_dir=tmp_path / "mesh")
    files = sorted((tmp_path / "mesh").glob("*.ply"))
    assert [p.name for p in files] == ["water_00000.ply", "water_00001.ply"]
    assert set(files) <= set(res.exported)
    m = trimesh.load(files[0], process=False)
    assert len(m.faces) > 100 and m.is_watertight
    raw = m.metadata["_ply_raw"]["vertex"]["data"]
    vel = np.stack([raw["velocity_x"], raw["velocity_y"], raw["velocity_z"]], axis=1)
    assert vel.shape == (len(m.vertices), 3) and np.allclose(vel, [0.25, 0.0, -1.0], atol=1e-4)


def test_failed_render_leaves_no_surface_files(tmp_path):
    s = blob()
    st = RenderSettings(width=64, height=48)
    cam = Camera(position=(0.0, 0.0, 3.0), target=(0.0, 0.0, 0.0))

    def draw(i):
        if i == 1:
            raise RenderError("boom")
        dl = DrawList()
        dl.particles(s)
        return dl

    with pytest.raises(RenderError, match="boom"):
        render_frames(tmp_path / "v.mp4", draw, cam, st, frames=3, progress=False, surface_dir=tmp_path / "m")
    assert list((tmp_path / "m").glob("*")) == [] and not (tmp_path / "v.mp4").exists()


def test_cli_export_surface(tmp_path):
    import os
    import subprocess
    import sys
    env = {**os.environ, "ISOFLOW_ARCH": "cpu"}
    r = subprocess.run([sys.executable, "-m", "isoflow", "render", "dam_break", "--frames", "2", "--size", "64x48",
                        "-o", str(tmp_path / "f_%02d.png"), "--export-surface", str(tmp_path / "mesh"), "-q"],
                       capture_output=True, text=True, env=env, timeout=300)
    assert r.returncode == 0, r.stderr
    files = sorted(p.name for p in (tmp_path / "mesh").iterdir())
    assert files == ["fluid_00000.ply", "fluid_00001.ply"]
    m = trimesh.load(tmp_path / "mesh" / "fluid_00001.ply", process=False)
    assert len(m.faces) > 100
    assert {"velocity_x", "velocity_y", "velocity_z"} <= set(m.metadata["_ply_raw"]["vertex"]["data"].dtype.names)
