"""Sketches: setup/draw order, frame 0, links, module-function sketches, errors, where a particle shows."""
import imageio.v3 as iio
import numpy as np
import pytest

from isoflow.errors import ParamError, SketchError
from isoflow.output import render_to_file
from isoflow.runner import Runner, load_sketch_class
from isoflow.sketch import FunctionSketch, Sketch

ORDER = '''\
"""Records what runs when."""
from isoflow import Param, Sketch, behaviors as b


class Order(Sketch):
    """Records what runs when."""

    k = Param(2.0, min=0.0, max=100.0)
    n = Param(2, min=1, max=5)
    defaults = {"render.width": 32, "render.height": 32, "render.backend": "raster", "render.fps": 10,
                "render.shader": "constant"}

    def setup(self):
        self.log = [("setup", self.frame, self.time)]
        self.dots = self.swarm("dots", 8, space=None)
        self.dots.add_points([(0.0, 0.0, 0.0)] * int(self.n), velocities=(1.0, 0.0, 0.0))
        self.dots.behave(b.Spring(stiffness=self.k), b.Gravity(g=(0.0, -float(self.n), 0.0)))

    def draw(self, frame):
        self.log.append(("draw", frame, self.time, float(self.dots.positions[0, 0])))
        self.particles(self.dots)
'''


def write(tmp_path, text, name="order.py"):
    p = tmp_path / name
    p.write_text(text)
    return p


def test_setup_once_then_draw_each_frame_and_frame_0_is_setups_state(tmp_path):
    run = Runner(str(write(tmp_path, ORDER)))
    sk = run.sketch
    assert sk.log == [("setup", 0, 0.0)]
    res = render_to_file(run, tmp_path / "frames", progress=False, frames=3)
    assert res.frames == 3 and not res.interrupted
    kinds = [e[0] for e in sk.log]
    assert kinds == ["setup", "draw", "draw", "draw"]
    assert [e[1] for e in sk.log[1:]] == [0, 1, 2]
    _, _, t0, x0 = sk.log[1]
    assert t0 == 0.0 and x0 == 0.0                       # frame 0: what setup() made, not yet stepped
    t1, t2 = sk.log[2][2], sk.log[3][2]
    assert t1 == pytest.approx(0.1) and t2 == pytest.approx(0.2)   # 1 / fps per frame (sim.speed 1)
    assert sk.log[2][3] > 0.0                              # it moved between frames 0 and 1
    assert sorted(p.name for p in (tmp_path / "frames").iterdir()) == \
        ["frame_00000.png", "frame_00001.png", "frame_00002.png"]


def test_linked_params_follow_the_sketch_param(tmp_path):
    sk = Runner(str(write(tmp_path, ORDER))).sketch
    spring, gravity = sk.dots.behaviors["spring"], sk.dots.behaviors["gravity"]
    assert sk.linked("k") == [(spring, "stiffness")]
    assert sk.linked("n") == []                            # used through float(): not linked
    sk.k = 7.0
    assert spring.stiffness == 7.0
    sk.set_param("k", 3.5)
    assert spring.stiffness == 3.5
    assert gravity.g == (0.0, -2.0, 0.0)
    # passing the param again (as a draw() might every frame) does not pile up links
    for _ in range(3):
        spring.stiffness = sk.k
    assert sk.linked("k") == [(spring, "stiffness")]
    with pytest.raises(ParamError, match=r"k = 200: is above the maximum; expected a number in \[0, 100\]"):
        sk.k = 200.0


def test_module_function_sketch(tmp_path):
    p = write(tmp_path, '''\
"""Module functions: a row of dots."""
from isoflow import Param

params = {"count": Param(3, min=1, max=10, doc="dots")}
defaults = {"render.fps": 12}


def setup(s):
    s.dots = s.swarm("dots", 10, space=None)
    s.dots.add_points([(0.1 * i, 0.0, 0.0) for i in range(int(s.count))])
''', name="row_of_dots.py")
    cls = load_sketch_class(p)
    assert issubclass(cls, FunctionSketch) and cls.__name__ == "RowOfDots"
    assert cls.title() == "Module functions: a row of dots."
    run = Runner(str(p), sets=["count=5"])
    assert run.sketch.dots.n == 5 and run.sketch.render.fps == 12
    dl = run.draw(0)                                     # no draw(): every swarm is drawn
    assert len(dl.items) == 1


def test_setup_error_names_file_and_line(tmp_path):
    p = write(tmp_path, ORDER.replace('        self.dots = self.swarm("dots", 8, space=None)\n',
                                      '        raise ValueError("no dots today")\n'))
    line = p.read_text().splitlines().index('        raise ValueError("no dots today")') + 1
    with pytest.raises(SketchError) as e:
        Runner(str(p))
    assert str(e.value) == f"{p.resolve()}: setup() failed: ValueError: no dots today (line {line})"


def test_isoflow_errors_in_setup_and_draw_name_file_and_line(tmp_path):
    p = write(tmp_path, ORDER.replace("b.Spring(stiffness=self.k)", "b.Spring(stiffness=-1.0)"))
    with pytest.raises(ParamError) as e:                  # keeps its class, gains the place
        Runner(str(p))
    assert str(e.value).startswith(f"{p.resolve()}: setup() failed: ParamError: ")
    assert "stiffness = -1" in str(e.value) and "(line 17)" in str(e.value)
    p = write(tmp_path, ORDER.replace("        self.particles(self.dots)\n",
                                      "        self.particles(self.dots)\n        1 / (frame - 1)\n"))
    run = Runner(str(p))
    run.draw(0)
    with pytest.raises(SketchError) as e:
        run.draw(1)
    assert str(e.value) == f"{p.resolve()}: draw(1) failed: ZeroDivisionError: division by zero (line 22)"


def test_load_errors(tmp_path):
    p = write(tmp_path, "from isoflow import Sketch\n\nclass A(Sketch):\n    def setup(self)\n        pass\n",
              name="broken.py")
    with pytest.raises(SketchError) as e:
        load_sketch_class(p)
    assert str(p) in str(e.value) and "SyntaxError" in str(e.value) and "line 4" in str(e.value)
    p = write(tmp_path, "import numpy\nx = 1\n", name="nothing.py")
    with pytest.raises(SketchError, match="no Sketch subclass and no setup"):
        load_sketch_class(p)
    p = write(tmp_path, "from isoflow import Sketch\nclass A(Sketch): pass\nclass B(Sketch): pass\n",
              name="two.py")
    with pytest.raises(SketchError, match=r"defines several sketches \(A, B\)"):
        load_sketch_class(p)
    with pytest.raises(SketchError, match="sketch 'two_drop' not found; did you mean 'two_drops'"):
        Runner("two_drop")


def test_sketch_imports_helpers_next_to_it(tmp_path):
    (tmp_path / "shapes_helper_for_test.py").write_text("SPACING = 0.25\n")
    p = write(tmp_path, '''\
from isoflow import Sketch
import shapes_helper_for_test as helper


class Helped(Sketch):
    """Uses a helper module."""

    def setup(self):
        self.spacing = helper.SPACING
''', name="helped.py")
    assert Runner(str(p)).sketch.spacing == 0.25


def test_sketch_helpers(tmp_path):
    sk = Runner(str(write(tmp_path, ORDER))).sketch
    sk.background(0.5)
    assert sk.render.background == (0.5, 0.5, 0.5)
    sk.background(0.1, 0.2, 0.3)
    assert sk.render.background == (0.1, 0.2, 0.3)
    assert (sk.width, sk.height, sk.fps, sk.dt) == (32, 32, 10, 0.1)
    assert Sketch.title() == "Base class of sketches. Subclass it, declare Params, override setup() and draw()."


# -- where a particle shows -------------------------------------------------------------------
UPPER_LEFT = '''\
"""One red particle."""
from isoflow import Param, Sketch


class One(Sketch):
    """One red particle."""

    x = Param(-1.6, min=-5.0, max=5.0)
    y = Param(0.9, min=-5.0, max=5.0)
    defaults = {"render.shader": "constant", "render.background": (0.0, 0.0, 0.0), "render.specular": 0.0,
                "render.ambient": 1.0, "camera.position": (0.0, 0.0, 5.0), "camera.target": (0.0, 0.0, 0.0),
                "render.width": 320, "render.height": 240, "render.backend": "raster", "render.crf": 10}

    def setup(self):
        self.dot = self.swarm("dot", 1, space=None, color=(1.0, 0.0, 0.0), size=0.12)
        self.dot.add_points([(float(self.x), float(self.y), 0.0)])
'''


def test_a_particle_in_the_upper_left_shows_in_the_upper_left(tmp_path):
    run = Runner(str(write(tmp_path, UPPER_LEFT, name="one.py")))
    sk = run.sketch
    (px, py), = sk.camera.project(sk.dot.positions, 320, 240)[0]
    assert px < 160 and py < 120, (px, py)                # the view's upper left (y down from the top)
    out = tmp_path / "one.mp4"
    res = render_to_file(run, out, progress=False, frames=2)
    assert res.path == out
    frames = iio.imread(out, index=None)
    assert frames.shape == (2, 240, 320, 3)
    img = frames[0].astype(int)
    red = (img[..., 0] > 120) & (img[..., 1] < 60) & (img[..., 2] < 60)
    ys, xs = np.nonzero(red)
    assert len(xs) > 20
    assert xs.max() < 160 and ys.max() < 120              # in the upper-left quadrant, nowhere else
    assert abs(xs.mean() + 0.5 - px) < 2.0 and abs(ys.mean() + 0.5 - py) < 2.0   # centred where projected
    lit = img.max(axis=2) > 40
    assert not lit[:, 160:].any() and not lit[120:, :].any()
