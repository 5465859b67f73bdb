"""``isoflow new NAME``: a commented sketch and a preset in the working folder that render at once.

Writes ``sketches/NAME.py`` and ``presets/NAME.toml`` (the folders a sketch and a preset
are looked up in first), refusing to overwrite either file; ``isoflow render NAME``
and ``isoflow render --preset NAME`` then work from that folder.
"""
from __future__ import annotations

import keyword
import os
import re
from pathlib import Path

from .errors import UsageError

NAME = re.compile(r"[A-Za-z_][A-Za-z0-9_]*")

SKETCH = '''\
"""{title}: a drop of water falls into a box (written by `isoflow new`; make it yours).

Render it:      isoflow render {name}                   (renders/{name}.mp4)
With a preset:  isoflow render --preset {name}          (presets/{name}.toml)
Watch it live:  isoflow run {name}                      (sliders for every Param)
Every key:      isoflow params {name}
"""
from isoflow import Param, Sketch, behaviors as b
from isoflow.behaviors.boundary import WallWeights
from isoflow.behaviors.fluid import block_mass
from isoflow.geometry import Box


class {cls}(Sketch):
    """{title}: a drop of water falls into a box."""     # shown by `isoflow sketches`

    # Params: one declaration gives the default, the valid range, the preset key, the
    # --set key, the live window's slider and the line in `isoflow params`.
    # rebuild=True: changing it live rebuilds the sketch (it shapes what setup() builds).
    drop = Param(0.3, min=0.05, max=0.6, rebuild=True, doc="the drop's edge length (m)")
    spacing = Param(0.04, min=0.01, max=0.2, rebuild=True, doc="particle spacing (m): smaller = more particles")
    viscosity = Param(2.0, min=0.0, max=100.0, doc="viscosity (Pa s); linked below, so it changes live")
    gravity = Param(9.81, min=0.0, max=50.0, doc="downward gravity (m/s^2)")

    # values for the other key paths (render.*, camera.*, sim.*, shader.*); a preset overrides them
    defaults = {{"render.seconds": 4.0, "render.shader": "velocity", "shader.max_speed": 2.0,
                "camera.position": (1.6, 1.2, 1.8), "camera.target": (0.0, 0.35, 0.0)}}

    def setup(self):
        """Runs once: build the swarms, their behaviors and the containers."""
        s = float(self.spacing)
        h = 2.0 * s                                      # smoothing length: two spacings
        self.box = self.container(Box(size=(1.0, 1.0, 1.0), center=(0.0, 0.5, 0.0)))
        d = float(self.drop)
        n = int(round(d / s)) ** 3
        self.water = self.swarm("water", capacity=n, color=(0.35, 0.65, 1.0), size=0.6 * s)
        self.water.add_block(origin=(-0.5 * d, 0.4, -0.5 * d), size=d, spacing=s, mass=block_mass(1000.0, s, h))
        # behaviors run in this order every step; passing a Param links it (live slider -> kernel)
        self.water.behave(
            b.Fluid(smoothing=h, rest_density=1000.0, stiffness=20000.0, viscosity=self.viscosity),
            b.Gravity(g=(0.0, -float(self.gravity), 0.0)),
            WallWeights(self.boundaries()),              # keeps the water inside the box
        )

    def draw(self, frame):
        """Runs every frame before it is rendered: move things, change parameters, say what to draw."""
        self.water.behaviors["gravity"].g = (0.0, -float(self.gravity), 0.0)
        self.particles(self.water)
        self.draw_boundaries()
'''

PRESET = '''\
# A preset of {name} (written by `isoflow new`): isoflow render --preset {name}
# Top-level keys are the sketch's Params; tables hold render.*, camera.*, sim.*, shader.*
# and <swarm>.<behavior>.<param>. `isoflow params {name}` lists every key with its range.
sketch = "{name}"
description = "A bigger, runnier drop."
drop = 0.4
viscosity = 0.5

[render]
seconds = 5.0

[shader]
max_speed = 2.5
'''


def check_name(name: str) -> str:
    if not NAME.fullmatch(name or "") or keyword.iskeyword(name):
        raise UsageError(f"isoflow new {name!r}: a sketch name is letters, digits and _, not starting with a "
                         f"digit (e.g. my_drop)")
    return name


def create(name: str, folder: str | os.PathLike = ".", force: bool = False) -> tuple[Path, Path]:
    """Write ``<folder>/sketches/<name>.py`` and ``<folder>/presets/<name>.toml``; returns both paths."""
    check_name(name)
    folder = Path(folder)
    sketch, preset = folder / "sketches" / f"{name}.py", folder / "presets" / f"{name}.toml"
    for p in (sketch, preset):
        if p.exists() and not force:
            raise UsageError(f"{p}: exists already (use --force to overwrite)")
        if p.parent.exists() and not p.parent.is_dir():
            raise UsageError(f"{p.parent}: is a file, not a folder")
    cls = "".join(w.title() for w in name.split("_") if w) or "Sketch"
    title = name.replace("_", " ").strip().capitalize() or name
    texts = {sketch: SKETCH.format(name=name, cls=cls, title=title), preset: PRESET.format(name=name)}
    written = []
    try:
        for p, text in texts.items():
            p.parent.mkdir(parents=True, exist_ok=True)
            tmp = p.with_name(f".{p.name}.partial")
            tmp.write_text(text, encoding="utf-8")
            os.replace(tmp, p)
            written.append(p)
    except OSError as e:
        for p in written:
            p.unlink(missing_ok=True)
        raise UsageError(f"isoflow new {name}: cannot write {p}: {e.strerror or e}") from None
    return sketch, preset
