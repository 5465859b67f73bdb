"""Shaders: loading, errors, uniforms, palettes, user shader folders."""
import textwrap

import numpy as np
import pytest
import taichi as ti

from isoflow import Stage
from isoflow.errors import ParamError, RenderError
from isoflow.render import (Camera, DrawList, RenderSettings, Renderer, list_shaders, load_shader,
                            shader_descriptions)
from isoflow.render.raster import colorize_kernel
from isoflow.render.shading import (D_DEFAULT_SIZE, D_RADIUS, D_REST, PALETTE_NAMES, PALETTES,
                                    builtin_dir, palette, palette_np, shader_dirs)
from isoflow.uniforms import Uniforms

REQUIRED = {"constant", "velocity", "density", "pressure", "depth_fog", "gradient"}


@pytest.fixture(scope="module")
def fluid():
    rng = np.random.default_rng(3)
    n = 200
    st = Stage()
    s = st.swarm("f", n, space=None)
    s.add_points(rng.uniform(-1, 1, (n, 3)), rng.normal(0, 2, (n, 3)), color=rng.uniform(0, 1, (n, 3)),
                 size=0.05, lifetime=np.where(np.arange(n) % 2, np.inf, 3.0))
    s.set("density", rng.uniform(900, 1100, n))
    s.set("pressure", rng.uniform(-2000, 2000, n))
    s.set("age", rng.uniform(0, 2, n))
    return s


def test_builtin_shaders_listed_with_descriptions():
    infos = {s.name: s for s in list_shaders()}
    assert REQUIRED <= set(infos)
    for s in infos.values():
        assert s.description and not s.description.startswith("("), s
        assert s.path.parent == builtin_dir()
    assert shader_descriptions()["velocity"] == infos["velocity"].description


@pytest.mark.parametrize("name", sorted(REQUIRED))
def test_every_shader_compiles_and_gives_finite_colors(name, fluid):
    sh = load_shader(name)
    n = fluid.n
    pos, col, rad = ti.Vector.field(3, ti.f32, n), ti.Vector.field(3, ti.f32, n), ti.field(ti.f32, n)
    fu = Uniforms(32)
    fu.set(0, [1, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1, -5])            # view: camera at z = 5
    du = Uniforms(sh.size + 8)
    du.set(D_RADIUS, 1.0)
    du.set(D_DEFAULT_SIZE, 0.02)
    du.set(D_REST, 1000.0)
    sh.pack({}, du.host)
    colorize_kernel(sh)(fluid.f3, fluid.f1, fluid.i1, n, fu.sync(), du.sync(), pos, col, rad)
    c = col.to_numpy()
    assert np.isfinite(c).all() and c.min() >= 0.0 and c.max() <= 1.0
    assert c.std(axis=0).max() > 0.01 or name == "constant" and c.std() > 0.01   # colors vary


def test_shader_params_validate_and_change_without_recompiling(fluid):
    sh = load_shader("velocity")
    assert set(sh.params) >= {"max_speed", "palette"}
    r = Renderer(64, 48)
    cam = Camera(position=(0, 0, 4), target=(0, 0, 0))
    s = RenderSettings(width=64, height=48, shader="velocity")
    imgs = []
    for vals in ({"max_speed": 0.5}, {"max_speed": 50.0}, {"palette": "fire"}):
        dl = DrawList()
        dl.particles(fluid, params=vals)
        r.render(dl, cam, s)
        imgs.append(r.to_numpy())
    kern = sh.kernels["splat"]
    assert not np.array_equal(imgs[0], imgs[1]) and not np.array_equal(imgs[1], imgs[2])
    assert sh.kernels["splat"] is kern                                    # one kernel per shader
    with pytest.raises(ParamError, match="shader.max_sped"):
        sh.resolve({"max_sped": 1.0})
    with pytest.raises(ParamError, match="shader.palette"):
        sh.resolve({"palette": "nope"})
    v = sh.make_values({"palette": "magma"})
    assert v.palette == "magma" and sh.resolve(v)["palette"] == "magma"


def test_unknown_shader_error_names_valid_ones():
    with pytest.raises(RenderError) as e:
        load_shader("velocty")
    msg = str(e.value)
    assert "velocty" in msg and "did you mean 'velocity'" in msg
    for name in REQUIRED:
        assert name in msg


def test_unknown_shader_at_render_time(fluid):
    r = Renderer(32, 24)
    dl = DrawList()
    dl.particles(fluid, shader="does_not_exist")
    with pytest.raises(RenderError, match="valid shaders: .*velocity"):
        r.render(dl, Camera(), RenderSettings(width=32, height=24))


def test_broken_and_user_shaders(tmp_path, monkeypatch, fluid):
    sketch = tmp_path / "sketch"
    (sketch / "shaders").mkdir(parents=True)
    (sketch / "sketch.py").write_text("")
    (sketch / "shaders" / "broken.py").write_text('"""Broken."""\ndef shade(p, u)\n    return p\n')
    (sketch / "shaders" / "noshade.py").write_text('"""No shade here."""\nparams = {}\n')
    (sketch / "shaders" / "flatred.py").write_text(textwrap.dedent('''
        """Everything red, unlit."""
        import taichi as ti
        from isoflow.params import Param
        LIGHTING = False
        params = {"level": Param(1.0, min=0.0, max=1.0, doc="red level"),
                  "tint": Param((0.0, 0.0, 0.0), min=0.0, max=1.0, doc="added color"),
                  "on": Param(True, doc="switch")}

        @ti.func
        def shade(p, u):
            c = ti.math.vec3(0.0)
            if u.on:
                c = ti.math.vec3(u.level, 0.0, 0.0) + u.tint
            return c
        '''))
    with pytest.raises(RenderError, match=r"broken.py.*SyntaxError"):
        load_shader("broken", sketch / "sketch.py")
    with pytest.raises(RenderError, match=r"noshade.py.*shade\(p, u\)"):
        load_shader("noshade", sketch)
    names = {s.name: s for s in list_shaders(sketch)}
    assert names["broken"].description.startswith("(broken: SyntaxError") and "flatred" in names
    assert shader_dirs(sketch)[0] == sketch / "shaders"
    # the sketch's own shader renders, unlit, with its uniforms
    r = Renderer(40, 30, sketch_dir=sketch)
    dl = DrawList()
    dl.particles(fluid, shader="flatred", params={"level": 0.5, "tint": (0.0, 0.2, 0.0)})
    r.render(dl, Camera(position=(0, 0, 4), target=(0, 0, 0)),
             RenderSettings(width=40, height=30, background=(0, 0, 0)))
    img = r.to_numpy().reshape(-1, 3)
    drawn = img[img.sum(axis=1) > 0]
    assert len(drawn) and (drawn == [128, 51, 0]).all()
    # ISOFLOW_SHADERS adds folders
    extra = tmp_path / "extra"
    extra.mkdir()
    (extra / "flatred2.py").write_text((sketch / "shaders" / "flatred.py").read_text())
    monkeypatch.setenv("ISOFLOW_SHADERS", str(extra))
    assert load_shader("flatred2").path == extra / "flatred2.py"


def test_palettes_match_numpy_twin():
    n = 33
    out = ti.Vector.field(3, ti.f32, (len(PALETTE_NAMES), n))

    @ti.kernel
    def fill():
        for k, i in out:
            out[k, i] = palette(i / (n - 1.0), k)

    fill()
    got = out.to_numpy()
    t = np.linspace(0, 1, n)
    for k, name in enumerate(PALETTE_NAMES):
        assert np.allclose(got[k], palette_np(name, t), atol=1e-4), name
    # viridis close to matplotlib's at the middle
    assert np.allclose(palette_np("viridis", 0.5), (0.127568, 0.566949, 0.550556), atol=0.01)
    assert set(PALETTES) == set(PALETTE_NAMES) and {"viridis", "magma", "ocean", "fire"} <= set(PALETTE_NAMES)
