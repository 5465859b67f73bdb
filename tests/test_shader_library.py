"""A shader name is resolved once, by the render settings' ShaderLibrary; draws carry the Shader."""
import numpy as np
import pytest

from isoflow import Sketch
from isoflow.errors import PresetError, RenderError
from isoflow.render import Camera, DrawList, RenderSettings, Renderer
from isoflow.render import shading
from isoflow.render.shading import Shader, ShaderLibrary


class Dot(Sketch):
    def setup(self):
        self.a = self.swarm("a", 4, space=None)
        self.a.add_points([[0.0, 0.0, 0.0]], size=0.3)


def test_shader_for_falls_back_to_the_setting():
    s = RenderSettings(shader="density")
    assert s.shader_for().name == "density" and s.shader_for(None) is s.shader_for("density")
    v = s.shader_for("velocity")
    assert v.name == "velocity" and s.shader_for(v) is v
    with pytest.raises(RenderError, match=r"unknown shader 'velocty' \(did you mean 'velocity'\?\)"):
        s.shader_for("velocty")


def test_a_name_is_resolved_once_per_sketch_and_the_draw_holds_the_shader(monkeypatch):
    looked_up = []
    real = shading.load_shader
    monkeypatch.setattr(shading, "load_shader", lambda name, d=None: looked_up.append(name) or real(name, d))
    sk = Dot()
    sk.setup()
    sk.draw(0)
    item = sk.drawlist.items[0]
    assert isinstance(item.shader, Shader) and item.shader.name == "velocity"
    r = Renderer(32, 24)
    cam = Camera(position=(0, 0, 3), target=(0, 0, 0))
    r.render(sk.drawlist, cam, sk.render)
    sk.drawlist.clear()
    sk.particles(sk.a, shader="density")
    sk.particles(sk.a)
    sk.shader_values("density")
    r.render(sk.drawlist, cam, sk.render)
    assert looked_up == ["velocity", "density"]
    assert r.to_numpy().reshape(-1, 3).sum(axis=1).max() > 0
    # a new folder is a new search: the library forgets what it resolved
    sk.directory = "/nonexistent/sketch"
    assert sk.render.shaders.sketch_dir == "/nonexistent/sketch"
    sk.render.shader_for("velocity")
    assert looked_up == ["velocity", "density", "velocity"]


def test_preset_check_of_render_shader_uses_the_library():
    from isoflow import presets as pr
    sk = Dot()
    sk.setup()
    lib = sk.render.shaders
    assert isinstance(lib, ShaderLibrary)
    with pytest.raises(PresetError, match=r"p.toml: render.shader: unknown shader 'nosuch'"):
        pr.check_known_early(sk, [pr.Source("p.toml", {"render.shader": "nosuch"})])
    pr.check_known_early(sk, [pr.Source("p.toml", {"render.shader": "density"})])
    assert lib.get("density") is sk.render.shader_for("density")


def test_frame_uniform_array_is_what_frame_uniforms_uploaded():
    r = Renderer(16, 16)
    host = r.frame_uniforms(Camera(position=(0, 0, 3), target=(0, 0, 0)), RenderSettings(width=16, height=16))
    assert np.array_equal(r.frame_uniform_array.to_numpy(), host)


def test_a_draw_list_name_resolves_in_the_renderers_folder(tmp_path):
    (tmp_path / "shaders").mkdir()
    (tmp_path / "shaders" / "flat.py").write_text(
        '"""Flat green."""\nimport taichi as ti\nLIGHTING = False\nparams = {}\n\n@ti.func\ndef shade(p, u):\n'
        '    return ti.math.vec3(0.0, 1.0, 0.0)\n')
    sk = Dot()
    sk.setup()
    dl = DrawList()
    dl.particles(sk.a, shader="flat")
    settings = RenderSettings(width=16, height=16, background=(0, 0, 0))
    with pytest.raises(RenderError, match=r"unknown shader 'flat'"):
        Renderer(16, 16).render(dl, Camera(position=(0, 0, 3), target=(0, 0, 0)), settings)
    r = Renderer(16, 16, sketch_dir=tmp_path)
    r.render(dl, Camera(position=(0, 0, 3), target=(0, 0, 0)), settings)
    px = r.to_numpy().reshape(-1, 3)
    assert (px[:, 1] > 0).any() and not px[:, 0].any()
