"""Presets: precedence, validation messages, TOML errors, saving (isoflow.presets, Runner, the CLI)."""
import os
import textwrap
from pathlib import Path

import pytest

from isoflow import presets as pr
from isoflow.cli import main
from isoflow.errors import PresetError
from isoflow.runner import Runner

SKETCH = '''\
"""A test sketch: one dot on a spring."""
from isoflow import Param, Sketch, behaviors as b


class Dot(Sketch):
    """One dot on a spring."""

    a = Param(1.0, min=0.0, max=10.0, doc="a number")
    k = Param(2.0, min=0.0, max=100.0, doc="spring stiffness, linked")
    n = Param(1, min=1, max=8, doc="how many dots")
    untouched = Param(0.5, min=0.0, max=1.0, doc="no default, no preset")

    defaults = {"a": 2.0, "render.fps": 20, "render.shader": "constant", "shader.brightness": 0.5,
                "render.width": 64, "render.height": 48, "render.backend": "raster", "render.frames": 2}

    def setup(self):
        s = self.swarm("dot", 8, space=None, color=(1.0, 0.0, 0.0), size=0.1)
        s.add_points([(0.1 * i, 0.0, 0.0) for i in range(int(self.n))])
        s.behave(b.Spring(stiffness=self.k))

    def draw(self, frame):
        self.particles(self.stage["dot"])
'''


@pytest.fixture
def sketch(tmp_path):
    p = tmp_path / "dot.py"
    p.write_text(SKETCH)
    return p


def preset(tmp_path, text, name="p.toml", sketch="dot"):
    p = tmp_path / name
    head = f'sketch = "{sketch}"\n' if sketch else ""
    p.write_text(head + textwrap.dedent(text))
    return p


def value(run, key):
    return pr.current_values(run.sketch)[key]


def err(excinfo) -> str:
    return str(excinfo.value)


# -- precedence ----------------------------------------------------------------------------
def test_precedence_set_over_preset_over_defaults_over_param_default(tmp_path, sketch):
    plain = Runner(str(sketch))
    assert value(plain, "a") == 2.0                   # the sketch's defaults over the Param's 1.0
    assert value(plain, "untouched") == 0.5           # the Param's default
    assert value(plain, "render.fps") == 20 and value(plain, "shader.brightness") == 0.5
    assert value(plain, "render.ambient") == 0.3      # RenderSettings' own default

    p = preset(tmp_path, """
        a = 3.0
        [render]
        fps = 25
        [dot.spring]
        center = [1, 2, 3]
    """)
    with_preset = Runner(preset=str(p))               # the sketch comes from the preset (a name, found beside it)
    assert with_preset.sketch_path == sketch.resolve()
    assert value(with_preset, "a") == 3.0 and value(with_preset, "render.fps") == 25
    assert value(with_preset, "dot.spring.center") == (1.0, 2.0, 3.0)
    assert value(with_preset, "shader.brightness") == 0.5   # not in the preset: the sketch's default

    both = Runner(preset=str(p), sets=["a=4", "dot.spring.center=0,0,1", "shader.brightness=2"])
    assert value(both, "a") == 4.0 and value(both, "render.fps") == 25
    assert value(both, "dot.spring.center") == (0.0, 0.0, 1.0)
    assert value(both, "shader.brightness") == 2.0
    # command-line flags (--fps, --size) over --set
    flags = Runner(preset=str(p), sets=["render.fps=30"], overrides={"render.fps": 12})
    assert value(flags, "render.fps") == 12


def test_sketch_param_values_reach_setup_and_links(tmp_path, sketch):
    run = Runner(str(sketch), sets=["n=3", "k=7.5"])
    sk = run.sketch
    assert sk.stage["dot"].n == 3                      # set before setup()
    spring = sk.stage["dot"].behaviors["spring"]
    assert spring.stiffness == 7.5 and sk.linked("k") == [(spring, "stiffness")]
    sk.k = 9.0
    assert spring.stiffness == 9.0


def test_preset_switching_shader_sets_the_new_shaders_uniforms(tmp_path, sketch):
    p = preset(tmp_path, """
        [render]
        shader = "velocity"
        [shader]
        max_speed = 3.5
    """)
    run = Runner(preset=str(p))
    assert run.sketch.render.shader == "velocity" and value(run, "shader.max_speed") == 3.5


# -- unknown keys ----------------------------------------------------------------------------
@pytest.mark.parametrize("text, key, close", [
    ("aa = 1.0\n", "'aa'", "'a'"),                                   # sketch param
    ("stifness = 1.0\n", "'stifness'", None),                       # no close sketch name: list them
    ("shader = 'velocity'\n", "'shader'", "'render.shader'"),       # top-level, meant a table key
    ("[render]\nfsp = 24\n", "'render.fsp'", "'render.fps'"),
    ("[camera]\nfov_y = 30.0\n", "'camera.fov_y'", "'camera.fov'"),
    ("[sim]\nsped = 2.0\n", "'sim.sped'", "'sim.speed'"),
    ("[shader]\nbrightnes = 1.0\n", "'shader.brightnes'", "'shader.brightness'"),
    ("[dot.spring]\nstifness = 1.0\n", "'dot.spring.stifness'", "'dot.spring.stiffness'"),
    ("[dot.sprung]\nstiffness = 1.0\n", "'dot.sprung.stiffness'", "'dot.spring.stiffness'"),
    ("[dott.spring]\ncenter = [0, 0, 0]\n", "'dott.spring.center'", "'dot.spring.center'"),
    ("[rendr]\nfps = 24\n", "'rendr.fps'", "'render.fps'"),
])
def test_unknown_key_names_file_key_and_closest(tmp_path, sketch, text, key, close):
    p = preset(tmp_path, text)
    with pytest.raises(PresetError) as e:
        Runner(preset=str(p))
    msg = err(e)
    assert str(p) in msg and key in msg, msg
    if close:
        assert f"did you mean {close}" in msg or close in msg.split("did you mean", 1)[-1], msg
    else:
        assert "valid names: a, k, n, untouched" in msg, msg


def test_unknown_key_from_set_names_set(sketch):
    with pytest.raises(PresetError) as e:
        Runner(str(sketch), sets=["render.fsp=24"])
    assert err(e).startswith("--set: unknown key 'render.fsp'") and "'render.fps'" in err(e)
    with pytest.raises(PresetError) as e:
        Runner(str(sketch), sets=["render.fps"])
    assert "expected key=value" in err(e)
    with pytest.raises(PresetError) as e:
        Runner(str(sketch), sets=["=3"])
    assert "the key is empty" in err(e)


def test_unknown_key_in_sketch_defaults_names_the_sketch(tmp_path):
    p = tmp_path / "bad_defaults.py"
    p.write_text(SKETCH.replace('"render.fps": 20', '"render.fsp": 20'))
    with pytest.raises(PresetError) as e:
        Runner(str(p))
    assert f"{p.resolve()}: defaults: unknown key 'render.fsp'" in err(e) and "'render.fps'" in err(e)


# -- wrong types and ranges --------------------------------------------------------------------
@pytest.mark.parametrize("text, expect", [
    ('a = "big"\n', ["a = 'big'", "is text", "expected a number in [0, 10]"]),
    ("a = 11.0\n", ["a = 11", "above the maximum", "expected a number in [0, 10]"]),
    ("a = -1\n", ["a = -1", "below the minimum", "in [0, 10]"]),
    ("n = 2.0\n", ["n = 2", "not an integer", "expected an integer in [1, 8]"]),
    ("n = true\n", ["n = True", "is a boolean", "an integer in [1, 8]"]),
    ("[render]\nfps = 1000\n", ["render.fps = 1000", "above the maximum", "an integer in [1, 240]"]),
    ("[render]\nbackend = 'gguii'\n", ["render.backend = 'gguii'", "did you mean 'ggui'",
                                       "one of 'ggui', 'raster', 'ggui-scene'"]),
    ("[camera]\nposition = [1, 2]\n", ["camera.position = (1, 2)", "has 2 components", "3 numbers"]),
    ("[camera]\nfov = 0.5\n", ["camera.fov = 0.5", "below the minimum", "in [1, 170]"]),
    ("[sim]\nintegrator = 'euler'\n", ["sim.integrator = 'euler'", "one of 'leapfrog', 'symplectic_euler'"]),
    ("[shader]\nbrightness = 5.0\n", ["shader.brightness = 5", "above the maximum", "in [0, 4]"]),
    ("[dot.spring]\nstiffness = -2.0\n", ["dot.spring.stiffness = -2", "below the minimum"]),
    ("[render]\nshader = 'velocty'\n", ["render.shader", "unknown shader 'velocty'", "did you mean 'velocity'"]),
])
def test_bad_values_name_key_value_and_valid_range(tmp_path, sketch, text, expect):
    p = preset(tmp_path, text)
    with pytest.raises(PresetError) as e:
        Runner(preset=str(p))
    msg = err(e)
    assert msg.startswith(str(p)), msg
    for part in expect:
        assert part in msg, (part, msg)


@pytest.mark.parametrize("item, expect", [
    ("a=lots", ["--set: a = 'lots': cannot be read", "expected a number in [0, 10]"]),
    ("a=20", ["--set: a = 20: is above the maximum"]),
    ("render.fps=2.5", ["render.fps = '2.5': cannot be read", "an integer"]),
    ("camera.position=1,2", ["camera.position = (1, 2): has 2 components"]),
    ("dot.spring.stiffness=x", ["dot.spring.stiffness = 'x': cannot be read"]),
])
def test_bad_set_values(sketch, item, expect):
    with pytest.raises(PresetError) as e:
        Runner(str(sketch), sets=[item])
    for part in expect:
        assert part in err(e), (part, err(e))


# -- reading files ----------------------------------------------------------------------------
def test_toml_syntax_error_names_file_and_line(tmp_path, sketch):
    p = preset(tmp_path, "a = 1.0\n[render]\nfps = = 3\n")
    with pytest.raises(PresetError) as e:
        pr.load(p)
    assert err(e).startswith(f"{p}, line 4: not valid TOML"), err(e)
    with pytest.raises(PresetError) as e:
        Runner(preset=str(p))
    assert "line 4" in err(e)


def test_preset_file_problems(tmp_path, sketch):
    with pytest.raises(PresetError, match="no such preset file"):
        pr.load(tmp_path / "nope.toml")
    with pytest.raises(PresetError) as e:
        Runner(preset="nope_not_a_preset")
    assert "preset 'nope_not_a_preset' not found" in err(e)
    p = preset(tmp_path, "", sketch=None)
    p.write_text("sketch = 3\n")
    with pytest.raises(PresetError, match="must be a string"):
        pr.load(p)
    p.write_bytes(b"a = \xff\xfe\n")
    with pytest.raises(PresetError):
        pr.load(p)
    p.write_text("[render]\n")
    with pytest.raises(PresetError, match=r"table \[render\] is empty"):
        pr.load(p)


def test_a_preset_runs_no_code(tmp_path, sketch):
    marker = tmp_path / "ran"
    p = preset(tmp_path, f'a = "__import__(\'os\').system(\'touch {marker}\')"\n')
    with pytest.raises(PresetError, match="is text"):
        Runner(preset=str(p))
    assert not marker.exists()


def test_typo_fails_before_any_frame_and_leaves_no_output(tmp_path, sketch, monkeypatch, capsys):
    import isoflow.render as render
    called = []
    monkeypatch.setattr(render, "render_frames", lambda *a, **k: called.append(1))
    p = preset(tmp_path, "[render]\nfsp = 12\n")
    out = tmp_path / "out" / "video.mp4"
    rc = main(["render", "--preset", str(p), "-o", str(out), "-q"])
    last = capsys.readouterr().err.strip().splitlines()[-1]
    assert rc == 1 and not called
    assert last.startswith(f"isoflow: error: {p}: unknown key 'render.fsp'") and "'render.fps'" in last
    assert not out.exists() and not out.parent.exists()
    # the default output too
    monkeypatch.chdir(tmp_path)
    assert main(["render", "--preset", str(p), "-q"]) == 1
    assert not (tmp_path / "renders").exists()


# -- saving -----------------------------------------------------------------------------------------
def test_save_then_load_gives_the_same_parameters(tmp_path, sketch):
    p = preset(tmp_path, "a = 3.0\nk = 5.0\n[camera]\nfov = 30.0\n")
    run = Runner(preset=str(p), sets=["render.fps=30", "dot.spring.center=0,1,0", "shader.brightness=1.0"])
    run.sketch.stage.sim.speed = 2.5            # changed after the build, as a slider would
    run.sketch.camera.orbit(0.3, 0.1)
    out = pr.save(run.snapshot("round trip"), tmp_path / "saved.toml")
    loaded = pr.load(out)
    assert loaded.description == "round trip" and loaded.values["a"] == 3.0
    # render.fps=30 is the Param default but not the sketch's (20): it must be written
    assert loaded.values["render.fps"] == 30 and loaded.values["shader.brightness"] == 1.0
    assert "dot.spring.stiffness" not in loaded.values      # follows k through the link
    assert "render.ambient" not in loaded.values            # unchanged values are left out
    again = Runner(preset=str(out))
    assert pr.current_values(again.sketch) == pr.current_values(run.sketch)
    assert oct(out.stat().st_mode & 0o777) == oct(0o666 & ~_umask())


def _umask():
    um = os.umask(0)
    os.umask(um)
    return um


def test_save_refuses_to_overwrite_and_is_atomic(tmp_path, sketch, monkeypatch):
    run = Runner(str(sketch))
    dest = tmp_path / "presets" / "mine.toml"
    pr.save(run.snapshot(), dest)
    before = dest.read_bytes()
    with pytest.raises(PresetError, match="exists already .use --force to overwrite"):
        pr.save(run.snapshot("other"), dest)
    assert dest.read_bytes() == before
    import tomli_w

    def broken(data, fh):
        fh.write(b"half a file")
        raise OSError("disk full")
    monkeypatch.setattr(tomli_w, "dump", broken)
    with pytest.raises(OSError):
        pr.save(run.snapshot("other"), dest, overwrite=True)
    assert dest.read_bytes() == before                         # untouched
    assert sorted(f.name for f in dest.parent.iterdir()) == ["mine.toml"]   # no temp file left
    with pytest.raises(PresetError, match="must end in .toml"):
        pr.save({}, tmp_path / "x.txt")


def test_preset_save_command(tmp_path, sketch, capsys):
    dest = tmp_path / "saved.toml"
    assert main(["preset", "save", str(sketch), "--set", "a=4", "-o", str(dest), "-d", "four"]) == 0
    assert capsys.readouterr().out.strip().splitlines()[-1] == f"wrote {dest}"
    p = pr.load(dest)
    assert p.values["a"] == 4.0 and p.description == "four"
    assert p.sketch == "dot"                                  # by name, never a path
    assert Runner(preset=str(dest)).sketch_path == sketch.resolve()   # found beside the preset
    assert main(["preset", "save", str(sketch), "-o", str(dest)]) == 1
    assert "exists already (use --force to overwrite)" in capsys.readouterr().err.strip().splitlines()[-1]
    assert main(["preset", "save", str(sketch), "-o", str(dest), "--force"]) == 0
    assert pr.load(dest).values["a"] == 2.0


def test_preset_save_default_path(tmp_path, sketch, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    assert main(["preset", "save", str(sketch)]) == 0
    files = list((tmp_path / "presets").glob("dot_*.toml"))
    assert len(files) == 1
    assert pr.new_preset_path("dot", tmp_path / "presets") != files[0]     # never the taken name


def test_save_round_trip_with_another_shader(tmp_path, sketch):
    run = Runner(str(sketch), sets=["render.shader=velocity", "shader.max_speed=0.75", "shader.palette=magma"])
    out = pr.save(run.snapshot(), tmp_path / "shaded.toml")
    loaded = pr.load(out)
    assert loaded.values["render.shader"] == "velocity" and loaded.values["shader.palette"] == "magma"
    assert "shader.brightness" not in loaded.values        # the constant shader's: not current
    assert pr.current_values(Runner(preset=str(out)).sketch) == pr.current_values(run.sketch)


def test_live_values_are_highest_and_lenient(sketch):
    run = Runner(str(sketch), sets=["a=4"])
    run.live.update({"a": 5.0, "render.fps": 7, "gone": 1.0, "dot.nothing.x": 2, "n": 99})
    sk = run.build()
    assert sk.a == 5.0 and sk.render.fps == 7 and sk.n == 1    # unknown keys and bad values skipped
