"""The README's "Writing a behavior" example runs as written; behaviors show their Params in
their signatures and docstrings."""
import inspect
import pydoc
import re
from pathlib import Path

import numpy as np
import pytest

from isoflow import behaviors as b
from isoflow.errors import ParamError
from isoflow.output import render_to_file
from isoflow.runner import Runner

README = Path(__file__).resolve().parents[1] / "README.md"


def readme_example() -> str:
    """The first ```python block of the README's "Writing a behavior" section."""
    text = README.read_text()
    section = text.split("\n## Writing a behavior\n", 1)[1].split("\n## ", 1)[0]
    blocks = re.findall(r"```python\n(.*?)```", section, re.S)
    assert blocks, "the README's 'Writing a behavior' section has no python block"
    return blocks[0]


@pytest.fixture
def swirl(tmp_path):
    p = tmp_path / "swirl.py"
    p.write_text(readme_example())
    return p


def angular_momentum_y(sw) -> float:
    """sum (x cross v)_y = sum z vx - x vz."""
    x, v = sw.get("pos"), sw.get("vel")
    return float(np.sum(x[:, 2] * v[:, 0] - x[:, 0] * v[:, 2]))


def test_the_readme_example_renders_and_its_behavior_swirls_the_dots(swirl, tmp_path):
    lines = readme_example().strip().splitlines()
    assert len(lines) <= 40                                   # a short example, as the README says
    run = Runner(str(swirl), sets=["render.width=32", "render.height=32", "render.backend=raster",
                                   "render.fps=10"])
    sk = run.sketch
    dots = sk.dots
    swirl_b = dots.behaviors["swirl"]
    assert type(swirl_b).__name__ == "Swirl" and swirl_b.strength == 2.0
    assert sk.linked("strength") == [(swirl_b, "strength")]  # self.strength links the sketch Param
    assert angular_momentum_y(dots) == 0.0
    res = render_to_file(run, tmp_path / "frames", progress=False, frames=4)
    assert res.frames == 4
    # a = strength (-z, 0, x): its torque about y is -strength (x^2 + z^2) on every agent
    assert angular_momentum_y(dots) < -1.0
    r = np.linalg.norm(dots.get("pos")[:, [0, 2]], axis=1)
    assert np.all(np.isfinite(r))
    sk.strength = 7.5
    assert swirl_b.strength == 7.5


def test_the_readme_examples_behavior_key_path_and_signature(swirl):
    run = Runner(str(swirl), sets=["dots.swirl.strength=5"])
    sw = run.sketch.dots.behaviors["swirl"]
    assert sw.strength == 5.0
    cls = type(sw)
    sig = inspect.signature(cls)
    assert str(sig) == "(name: 'str | None' = None, enabled: 'bool' = True, *, strength: float = 1.0)"
    assert "strength = 1  (a number in [0, 50])\n        angular acceleration (1/s^2)" in cls.__doc__
    with pytest.raises(ParamError, match=r"unknown parameter 'swirl.strenght' of Swirl; did you mean 'strength'\?"):
        cls(strenght=3.0)


def test_builtin_behaviors_show_their_params_in_signature_and_help():
    sig = inspect.signature(b.Flock)
    names = list(sig.parameters)
    assert names[:3] == ["name", "enabled", "sdf"]
    assert names[3:] == list(b.Flock.params())           # every Param, in declaration order
    p = sig.parameters["separation"]
    assert p.kind is inspect.Parameter.KEYWORD_ONLY and p.default == 2.5 and p.annotation is float
    assert str(sig.parameters["world"]) == "world: Literal['open', 'box', 'wrap'] = 'open'"
    assert str(sig.parameters["seek_target"]) == "seek_target: tuple[float, float, float] = (0.0, 0.0, 0.0)"
    assert not any(q.kind is inspect.Parameter.VAR_KEYWORD for q in sig.parameters.values())
    text = pydoc.render_doc(b.Fluid, renderer=pydoc.plaintext)
    assert "stiffness: float = 50000.0" in text                       # the class line of help()
    assert "eos = 'tait'  (one of 'linear', 'tait')" in text          # the Parameters section
    assert b.Fluid.__doc__.splitlines()[0].startswith("SPH fluid of Müller et al. 2003")
    # the same keyword arguments as before, the same error for an unknown one
    f = b.Fluid(smoothing=0.2, eos="linear")
    assert (f.smoothing, f.eos) == (0.2, "linear")
    with pytest.raises(ParamError, match=r"unknown parameter 'fluid.stifness' of Fluid; did you mean 'stiffness'\?"):
        b.Fluid(stifness=3.0)
