"""Key paths without repetition (``swarm.param`` for ``swarm.behavior.param``) and explicit links."""
import textwrap

import pytest

import isoflow
from isoflow import presets as pr
from isoflow.errors import ParamError, PresetError
from isoflow.runner import Runner

SKETCH = '''\
"""Two dots: one on a spring, one flocking with a wall."""
from isoflow import Param, Sketch, behaviors as b, link
from isoflow.behaviors.boundary import Box, Collide


class Dots(Sketch):
    """Two swarms."""

    k = Param(2.0, min=0.0, max=100.0, doc="spring stiffness, linked")
    g = Param(1.0, min=0.0, max=10.0, doc="gravity, copied")
    defaults = {"render.backend": "raster", "render.width": 32, "render.height": 32}

    def setup(self):
        self.dot = self.swarm("dot", 8, space=None)
        self.dot.add_points([(0.0, 0.0, 0.0)])
        self.dot.behave(b.Spring(stiffness=link(self.k)), b.Gravity(g=(0.0, -float(self.g), 0.0)),
                        b.Drag(linear=2 * self.k))
        self.birds = self.swarm("birds", 8)
        self.birds.add_points([(0.0, 0.0, 0.0), (0.05, 0.0, 0.0)])
        self.birds.behave(b.Flock(), Collide(Box(2.0)))
'''


@pytest.fixture
def sketch(tmp_path):
    p = tmp_path / "dots.py"
    p.write_text(SKETCH)
    return p


def test_a_behavior_param_is_addressable_by_swarm_and_param_when_one_behavior_has_it(sketch, tmp_path):
    run = Runner(str(sketch), sets=["dot.stiffness=7", "birds.separation=1.5"])
    spring = run.sketch.dot.behaviors["spring"]
    assert spring.stiffness == 7.0 and run.sketch.birds.behaviors["flock"].separation == 1.5
    p = tmp_path / "p.toml"
    p.write_text(textwrap.dedent('''\
        sketch = "dots"
        [dot]                 # the swarm's table: a Param of one of its behaviors
        stiffness = 3.5
        [dot.gravity]         # the full form still works
        g = [0.0, -2.0, 0.0]
    '''))
    run = Runner(preset=str(p))
    assert run.sketch.dot.behaviors["spring"].stiffness == 3.5
    assert run.sketch.dot.behaviors["gravity"].g == (0.0, -2.0, 0.0)
    # the full key stays the one listed and saved
    keys = pr.all_keys(run.sketch)
    assert "dot.spring.stiffness" in keys and "dot.stiffness" not in keys
    assert "stiffness" in run.snapshot()["dot"]["spring"]
    assert pr.target(run.sketch, "dot.stiffness", "test")[0] is run.sketch.dot.behaviors["spring"]


def test_a_short_key_two_behaviors_share_names_both_full_keys(sketch):
    with pytest.raises(PresetError, match=r"--set: 'birds.margin' is a parameter of several behaviors of swarm "
                                          r"'birds'; write one of 'birds.flock.margin', 'birds.collide.margin'"):
        Runner(str(sketch), sets=["birds.margin=0.1"])
    with pytest.raises(PresetError, match=r"--set: unknown key 'dot.stifness'; did you mean 'dot.spring.stiffness'"):
        Runner(str(sketch), sets=["dot.stifness=1"])


def test_links_follow_one_rule_and_link_says_so(sketch):
    sk = Runner(str(sketch)).sketch
    spring, gravity, drag = (sk.dot.behaviors[n] for n in ("spring", "gravity", "drag"))
    assert sk.linked("k") == [(spring, "stiffness")]          # link(self.k): linked
    assert sk.linked("g") == []                               # float(self.g): a copy
    sk.k = 9.0
    assert spring.stiffness == 9.0 and drag.linear == 4.0     # 2 * self.k was a copy taken in setup()
    drag.linear = sk.k                                        # assignment links as well
    sk.k = 5.0
    assert drag.linear == 5.0 and [n for _, n in sk.linked("k")] == ["stiffness", "linear"]
    assert isoflow.link(sk.k) == 5.0
    with pytest.raises(ParamError, match=r"link\(2\): only a sketch parameter read as self.<name> can be linked "
                                         r"\(this is a number, a copy\); pass self.<name> itself"):
        isoflow.link(2.0 * sk.k / 5.0)
