"""``isoflow new NAME``: a commented sketch and a preset in the working folder that render at once."""
import imageio.v3 as iio
import pytest

from isoflow import presets as pr
from isoflow.cli import main


def last(err: str) -> str:
    return [ln for ln in err.strip().splitlines() if ln.strip()][-1]


def test_new_writes_a_sketch_and_preset_that_render(tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    assert main(["new", "my_drop"]) == 0
    assert capsys.readouterr().out.strip() == (
        "wrote sketches/my_drop.py and presets/my_drop.toml; render it: isoflow render my_drop "
        "(or --preset my_drop), watch it: isoflow run my_drop")
    text = (tmp_path / "sketches" / "my_drop.py").read_text()
    assert "class MyDrop(Sketch):" in text and text.count("#") >= 5          # commented
    preset = pr.load(tmp_path / "presets" / "my_drop.toml")
    assert preset.sketch == "my_drop" and preset.values["drop"] == 0.4
    assert main(["render", "my_drop", "--frames", "3", "--size", "64x48", "-q"]) == 0
    assert iio.imread(tmp_path / "renders" / "my_drop.mp4", index=None).shape == (3, 48, 64, 3)
    assert main(["render", "--preset", "my_drop", "--frames", "2", "--size", "64x48", "-q",
                 "--backend", "raster"]) == 0
    assert iio.imread(tmp_path / "renders" / "my_drop_my_drop.mp4", index=None).shape == (2, 48, 64, 3)
    capsys.readouterr()
    assert main(["sketches"]) == 0 and "my_drop " in capsys.readouterr().out
    assert main(["presets", "my_drop"]) == 0
    assert capsys.readouterr().out.split() [:2] == ["my_drop", "[my_drop]"]


def test_new_never_overwrites_and_checks_the_name(tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    assert main(["new", "drop"]) == 0
    (tmp_path / "sketches" / "drop.py").write_text("# mine\n")
    capsys.readouterr()
    assert main(["new", "drop"]) == 2
    assert last(capsys.readouterr().err) == "isoflow: error: sketches/drop.py: exists already (use --force to overwrite)"
    assert (tmp_path / "sketches" / "drop.py").read_text() == "# mine\n"
    assert main(["new", "drop", "--force"]) == 0 and "class Drop(Sketch)" in (tmp_path / "sketches" / "drop.py").read_text()
    for bad in ("2fast", "my-drop", "../x", "class"):
        assert main(["new", bad]) == 2
        assert last(capsys.readouterr().err) == (
            f"isoflow: error: isoflow new {bad!r}: a sketch name is letters, digits and _, not starting with a "
            f"digit (e.g. my_drop)")
    assert sorted(p.name for p in (tmp_path / "sketches").iterdir()) == ["drop.py"]
