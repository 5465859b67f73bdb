"""Every sketch under sketches/ renders a few frames that are not blank; every preset under presets/ builds.

Both lists are discovered, so a new sketch or preset is covered without editing
this file. To keep the file fast, a sketch Param named in :data:`COUNTS`
(``count``, ``birds``, ``ink``, ...) is lowered to at most :data:`SMALL_COUNT`
and one named in :data:`RESOLUTIONS` is halved (not below its minimum), with ``--set``.
"""
from pathlib import Path

import imageio.v3 as iio
import numpy as np
import pytest

from isoflow import presets as pr
from isoflow.output import render_to_file
from isoflow.runner import ROOT, Runner, load_sketch_class, resolve_preset_sketch, resolve_sketch

SKETCHES = sorted(p for p in (ROOT / "sketches").glob("*.py") if not p.name.startswith(("_", ".")))
PRESETS = sorted(p for p in (ROOT / "presets").glob("*.toml") if not p.name.startswith(("_", ".")))

#: sketch Params that count agents: lowered to at most SMALL_COUNT in the tests
COUNTS = ("count", "birds", "fish", "ink", "agents", "particles", "capacity", "stirrers", "number")
SMALL_COUNT = 300
#: sketch Params that set a resolution (more is finer and slower): halved in the tests
RESOLUTIONS = ("resolution",)
FRAMES = 5
W, H = 160, 90


def shrink(path: Path) -> list[str]:
    """``--set`` items that make the sketch at ``path`` small (see COUNTS, RESOLUTIONS)."""
    out = []
    for name, p in load_sketch_class(path).params().items():
        if p.kind != "int":
            continue
        if name in COUNTS:
            v = min(int(p.default), SMALL_COUNT)
            if p.min is not None:
                v = max(v, int(p.min))
            out.append(f"{name}={v}")
        elif name in RESOLUTIONS:
            v = int(p.default) // 2
            if p.min is not None:
                v = max(v, int(p.min))
            out.append(f"{name}={v}")
    return out


def not_blank(img: np.ndarray, background) -> int:
    """How many pixels differ clearly from the background color."""
    bg = np.round(np.asarray(background, float) * 255.0)
    return int((np.abs(img.astype(float) - bg).max(axis=2) > 24).sum())


def test_the_lists_are_found_and_the_swarm_sketches_have_presets():
    names = {p.stem for p in SKETCHES}
    swarm_sketches = {"tap", "starlings", "fish_in_water", "smoke", "stir", "drops_and_flock"}
    assert swarm_sketches | {"two_drops"} <= names
    of = {pr.load(p).sketch for p in PRESETS}
    assert swarm_sketches <= of, f"sketches without a preset: {sorted(swarm_sketches - of)}"


@pytest.mark.parametrize("path", SKETCHES, ids=[p.stem for p in SKETCHES])
def test_sketch_renders_frames_that_are_not_blank(path, tmp_path):
    run = Runner(str(path), sets=shrink(path),
                 overrides={"render.width": W, "render.height": H, "render.backend": "raster"})
    assert run.sketch_class.title() and run.sketch_class.title() != run.sketch_class.__name__, \
        f"{path.name}: give the sketch a docstring (its first line is what `isoflow sketches` shows)"
    res = render_to_file(run, tmp_path / "frames", progress=False, frames=FRAMES)
    assert res.frames == FRAMES and not res.interrupted
    files = sorted((tmp_path / "frames").glob("frame_*.png"))
    assert len(files) == FRAMES
    imgs = [iio.imread(f) for f in files]
    assert all(im.shape == (H, W, 3) for im in imgs)
    bg = run.sketch.render.background
    lit = [not_blank(im, bg) for im in imgs]
    assert lit[-1] >= 10, f"{path.stem}: the last frame is blank (pixels off the background per frame: {lit})"
    assert sum(n >= 10 for n in lit) >= FRAMES // 2, f"{path.stem}: frames mostly blank: {lit}"
    for s in run.sketch.stage.swarms.values():
        assert np.isfinite(s.positions).all(), f"{path.stem}: swarm {s.name} has non-finite positions"


@pytest.mark.parametrize("path", PRESETS, ids=[p.stem for p in PRESETS])
def test_preset_loads_and_validates(path):
    preset = pr.load(path)
    assert preset.sketch, f"{path.name}: name its sketch (sketch = \"...\")"
    sketch = resolve_preset_sketch(preset.sketch, path)
    # counts lowered with --set, which overrides the preset's values after validating them
    run = Runner(preset=str(path), sets=shrink(sketch), overrides={"render.width": W, "render.height": H})
    assert run.sketch_path == sketch
