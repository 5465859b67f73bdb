"""Installable anywhere: built-in sketches, presets, shaders and assets found as package data,
the user's own folders first, a preset that names its sketch by name only, ``--version``.

The wheel itself (built, installed into a fresh virtual environment, rendering from an empty
folder) is tested by ``.ci/wheel_test``, which ``.ci/run`` runs.
"""
import shutil
from pathlib import Path

import pytest

import isoflow
from isoflow import presets as pr
from isoflow.cli import main
from isoflow.errors import PresetError, SketchError
from isoflow.render.shading import load_shader, shader_dirs
from isoflow.resources import KINDS, builtin_dir, search_dirs
from isoflow.runner import Runner, available, resolve_preset, resolve_sketch

SMALL = {"render.width": 32, "render.height": 24, "render.frames": 1, "render.backend": "raster"}

DOT = '''\
"""A user's sketch: one dot."""
from isoflow import Param, Sketch


class Mine(Sketch):
    """One dot."""
    a = Param(1.0, min=0.0, max=10.0, doc="a number")

    def setup(self):
        self.dots = self.swarm("dots", 4, space=None)
        self.dots.add_points([(0.0, 0.0, 0.0)])

    def draw(self, frame):
        self.particles(self.dots, shader="velocity")
'''


def test_builtin_folders_hold_the_shipped_files():
    assert (builtin_dir("sketches") / "two_drops.py").is_file()
    assert (builtin_dir("presets") / "two_drops_splash.toml").is_file()
    assert (builtin_dir("shaders") / "velocity.py").is_file()
    assert (builtin_dir("assets") / "bowl.obj").is_file()
    # the sketches find their assets the same way in the checkout and in the wheel
    assert builtin_dir("assets") == builtin_dir("sketches").parent / "assets"
    with pytest.raises(ValueError, match="unknown resource kind 'x'; expected one of sketches, presets"):
        builtin_dir("x")
    assert KINDS == ("sketches", "presets", "shaders", "assets")


def test_from_an_empty_folder_the_builtins_are_found(tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    assert "two_drops" in available("sketches", ".py") and "tap" in available("presets", ".toml")
    assert resolve_sketch(None) == (builtin_dir("sketches") / "two_drops.py").resolve()
    assert resolve_preset("two_drops_stick") == (builtin_dir("presets") / "two_drops_stick.toml").resolve()
    run = Runner(preset="two_drops_stick", overrides=SMALL)
    assert run.sketch_path == resolve_sketch("two_drops")
    assert main(["sketches"]) == 0
    assert "two_drops " in capsys.readouterr().out
    assert main(["shaders"]) == 0
    assert "velocity " in capsys.readouterr().out


def test_a_copy_of_a_builtin_sketch_elsewhere_finds_the_builtin_shaders(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    mine = tmp_path / "elsewhere" / "two_drops.py"
    mine.parent.mkdir()
    shutil.copy(builtin_dir("sketches") / "two_drops.py", mine)
    run = Runner(str(mine), overrides=SMALL)
    assert run.sketch_path == mine.resolve() and run.sketch.render.shader == "velocity"
    assert load_shader("velocity", mine.parent).path == builtin_dir("shaders") / "velocity.py"


def test_the_users_folders_come_first(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "sketches").mkdir()
    (tmp_path / "presets").mkdir()
    (tmp_path / "shaders").mkdir()
    (tmp_path / "sketches" / "two_drops.py").write_text(DOT)
    (tmp_path / "presets" / "two_drops_stick.toml").write_text('sketch = "two_drops"\na = 4.0\n')
    shutil.copy(builtin_dir("shaders") / "constant.py", tmp_path / "shaders" / "velocity.py")
    assert search_dirs("sketches")[:1] == [tmp_path / "sketches"]
    assert resolve_sketch("two_drops") == (tmp_path / "sketches" / "two_drops.py").resolve()
    run = Runner(preset="two_drops_stick", overrides=SMALL)
    assert type(run.sketch).__name__ == "Mine" and run.sketch.a == 4.0
    # the working folder's shaders/ before the built-in ones (the sketch in sketches/ sees ../shaders)
    assert load_shader("velocity", tmp_path / "sketches").path == tmp_path / "shaders" / "velocity.py"
    assert shader_dirs(tmp_path / "sketches")[1] == tmp_path / "shaders"
    assert shader_dirs(None)[-1] == builtin_dir("shaders")


def test_a_project_folder_works_from_anywhere(tmp_path, monkeypatch):
    """A preset in proj/presets/ finds its sketch in proj/sketches/ from any working folder."""
    proj = tmp_path / "proj"
    (proj / "sketches").mkdir(parents=True)
    (proj / "presets").mkdir()
    (proj / "sketches" / "mine.py").write_text(DOT)
    (proj / "presets" / "mine_big.toml").write_text('sketch = "mine"\na = 7.0\n')
    monkeypatch.chdir(tmp_path)
    run = Runner(preset=str(proj / "presets" / "mine_big.toml"), overrides=SMALL)
    assert run.sketch_path == (proj / "sketches" / "mine.py").resolve() and run.sketch.a == 7.0


@pytest.mark.parametrize("ref", ["evil.py", "sub/evil.py", "../evil", "/tmp/evil.py", "two drops"])
def test_a_preset_never_runs_a_file_it_names(tmp_path, monkeypatch, ref):
    """A preset's ``sketch`` is a name; a path is refused and its file never runs."""
    monkeypatch.chdir(tmp_path)
    marker = tmp_path / "ran"
    for f in (tmp_path / "evil.py", tmp_path / "sub" / "evil.py"):
        f.parent.mkdir(exist_ok=True)
        f.write_text(f"open({str(marker)!r}, 'w').close()\n" + DOT)
    p = tmp_path / "p.toml"
    p.write_text(f"sketch = {ref!r}\n".replace("'", '"'))
    with pytest.raises(PresetError) as e:
        Runner(preset=str(p), overrides=SMALL)
    assert str(e.value) == (
        f"{p}: sketch = {ref!r}: a preset names a sketch by name (letters, digits, _ and -, e.g. \"two_drops\"), "
        f"never a file; to use a file, give it on the command line: isoflow render FILE.py --preset {p}")
    assert not marker.exists()
    # the file on the command line is how to run it
    assert Runner(str(tmp_path / "evil.py"), overrides=SMALL).sketch.a == 1.0 and marker.exists()


def test_a_file_with_the_wrong_extension_is_not_not_found(tmp_path):
    """An existing file with the wrong extension says so, not 'not found'."""
    (tmp_path / "sketch.txt").write_text(DOT)
    (tmp_path / "preset.json").write_text("{}")
    with pytest.raises(SketchError, match=r"sketch.txt: not a sketch file \(a sketch is a .py file\)$"):
        resolve_sketch(str(tmp_path / "sketch.txt"))
    with pytest.raises(PresetError, match=r"preset.json: not a preset file \(a preset is a .toml file\)$"):
        resolve_preset(str(tmp_path / "preset.json"))


def test_version(capsys):
    assert main(["--version"]) == 0
    assert capsys.readouterr().out.strip() == f"isoflow {isoflow.__version__}"


def test_saved_preset_names_its_sketch_by_name(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    run = Runner("two_drops", overrides=SMALL)
    assert pr.snapshot(run.sketch, run.name)["sketch"] == "two_drops"
    assert run.snapshot()["sketch"] == "two_drops"
