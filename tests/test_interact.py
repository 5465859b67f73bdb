"""Sketch interaction (self.mouse, self.keys, callbacks) and the live window's items, driven by a
fake window as tests/test_live.py does."""
import numpy as np
import pytest

from isoflow.errors import ParamError
from isoflow.interact import InputFrame, cursor_ray, dispatch, on_plane, wants_mouse
from isoflow.live import LiveSession
from isoflow.params import Param
from isoflow.render.camera import Camera
from isoflow.render.window import (HELP, HELP_SKETCH_MOUSE, KEYS_TEXT, InputController, LiveWindow, next_choice,
                                   wrap)
from isoflow.runner import Runner

from test_live import FakeWindow

SKETCH = '''\
"""Dots pulled to the mouse."""
from isoflow import Param, Sketch, behaviors as b


class Pull(Sketch):
    """Dots pulled to the mouse."""
    mode = Param("calm", choices=("calm", "wild", "still"), doc="a choice")
    defaults = {"render.width": 40, "render.height": 30, "render.backend": "raster", "render.fps": 10,
                "camera.position": (0.0, 0.0, 4.0), "camera.target": (0.0, 0.0, 0.0)}

    def setup(self):
        self.events = []
        self.dots = self.swarm("dots", 8, space=None)
        self.dots.add_points([(0.0, 0.0, 0.0), (0.1, 0.0, 0.0)])
        self.pull = b.Attractor(point=(0.0, 0.0, 0.0), strength=5.0, reach=0.0, falloff="constant")
        self.dots.behave(self.pull)
        self.mouse.drive(self.pull, "point")

    def mouse_pressed(self):
        self.events.append(("pressed", self.mouse.button, round(self.mouse.x), round(self.mouse.y)))

    def mouse_dragged(self):
        self.events.append(("dragged", round(self.mouse.x), round(self.mouse.y)))

    def mouse_released(self):
        self.events.append(("released",))

    def key_pressed(self, key):
        self.events.append(("key", key, sorted(self.keys)))
        if key == "x":
            raise ValueError("no x")

    def draw(self, frame):
        self.particles(self.dots)
'''


class InputWindow(FakeWindow):
    """A fake window that also reports scripted input frames (as LiveWindow.poll does)."""

    def __init__(self, *a, **k):
        super().__init__(*a, **k)
        self.frames = []
        self.input = None

    def poll(self):
        out = super().poll()
        self.input = self.frames.pop(0) if self.frames else None
        return out


@pytest.fixture
def session(tmp_path):
    p = tmp_path / "pull.py"
    p.write_text(SKETCH)
    msgs = {"info": [], "error": []}
    s = LiveSession(Runner(str(p)), window_factory=InputWindow, info=msgs["info"].append,
                    error=msgs["error"].append)
    s.msgs = msgs
    return s


def test_cursor_ray_inverts_project():
    cam = Camera(position=(1.0, 2.0, 5.0), target=(0.2, 0.3, -0.1), fov=50.0)
    pts = np.array([[0.2, 0.3, -0.1], [0.5, -0.4, 0.3], [-1.0, 0.8, -0.7]])
    for proj in ("perspective", "orthographic"):
        cam.projection = proj
        xy, _ = cam.project(pts, 320, 240)
        for p, (x, y) in zip(pts, xy):
            n = cam.basis()[3]
            hit = on_plane(cam, x, y, 320, 240, plane=(p, n))
            assert np.allclose(hit, p, atol=1e-9)
            o, d = cursor_ray(cam, x, y, 320, 240)
            assert np.isclose(np.linalg.norm(d), 1.0)
    cam.projection = "perspective"
    # the default plane: through the target, facing the camera; the image centre is the target
    assert np.allclose(on_plane(cam, 160, 120, 320, 240), cam.target)
    # a floor plane y = 0 seen from above; looking away from a plane: None
    assert on_plane(cam, 160, 120, 320, 240, plane=((0, 0, 0), (0, 1, 0)))[1] == pytest.approx(0.0)
    assert on_plane(cam, 160, 240, 320, 240, plane=((0, 10, 0), (0, 1, 0))) is None   # behind the eye


def test_mouse_drives_the_attractor_and_callbacks_run(session):
    s, w = session, session.window
    sk = s.runner.sketch
    assert wants_mouse(sk)
    s.tick()
    assert w.controller.sketch_mouse                      # the left button is the sketch's now
    # press at the image's centre-right (GGUI: origin bottom-left), drag up, release
    w.frames = [InputFrame(0.75, 0.5, frozenset({"left"})), InputFrame(0.75, 0.75, frozenset({"left"})),
                InputFrame(0.75, 0.75, frozenset())]
    s.tick()
    assert sk.events == [("pressed", "left", 30, 15)]
    x_world = sk.pull.point
    assert x_world[0] > 0.5 and abs(x_world[1]) < 1e-6 and abs(x_world[2]) < 1e-6   # on the plane z = 0
    assert np.allclose(sk.mouse.world, x_world)
    s.tick()
    assert sk.events[-1] == ("dragged", 30, 8) and sk.pull.point[1] > 0.3     # followed the drag
    s.tick()
    assert sk.events[-1] == ("released",) and not sk.mouse.pressed
    held = sk.pull.point
    w.frames = [InputFrame(0.1, 0.1, frozenset())]      # moving without a button: the point stays
    s.tick()
    assert sk.pull.point == held and sk.events[-1] == ("released",)
    ticks = len(w.shown)
    assert ticks == 5
    # the attractor really pulls the dots toward where the mouse put it
    assert (sk.dots.positions[:, 1] > 0).all()


def test_a_press_on_the_panel_is_not_the_sketchs(session):
    s, w = session, session.window
    sk = s.runner.sketch
    s.tick()
    w.frames = [InputFrame(0.1, 0.5, frozenset({"left"}), over_panel=True)]
    s.tick()
    assert sk.events == [] and not sk.mouse.pressed and sk.pull.point == (0.0, 0.0, 0.0)


def test_keys_reach_the_sketch_and_a_failing_callback_holds(session):
    s, w = session, session.window
    sk = s.runner.sketch
    s.tick()
    w.frames = [InputFrame(pressed_keys=("a",)), InputFrame(pressed_keys=("b",), released_keys=("a",)),
                InputFrame(pressed_keys=("x",))]
    s.tick()
    assert sk.events == [("key", "a", ["a"])] and sk.keys.last == "a"
    s.tick()
    assert sk.events[-1] == ("key", "b", ["a", "b"]) and sorted(sk.keys) == ["b"]
    s.tick()
    line = SKETCH.splitlines().index('            raise ValueError("no x")') + 1
    assert s.error == (f"a mouse or key callback failed: {s.runner.sketch_path}: the callback failed: "
                       f"ValueError: no x (line {line})")
    assert s.msgs["error"][-1].startswith("a mouse or key callback failed")


def test_mouse_drive_checks_its_parameter(session):
    sk = session.runner.sketch
    with pytest.raises(ParamError, match=r"mouse.drive\(Attractor, 'strength'\): not a 3-vector parameter"):
        sk.mouse.drive(sk.pull, "strength")
    with pytest.raises(ParamError, match=r"expected 'pressed' or 'always'"):
        sk.mouse.drive(sk.pull, "point", when="sometimes")


def test_in_render_nothing_moves_the_mouse(tmp_path):
    p = tmp_path / "pull.py"
    p.write_text(SKETCH)
    run = Runner(str(p))
    for k in range(3):
        if k:
            run.advance()
        run.draw(k)
    sk = run.sketch
    assert not sk.mouse.pressed and sk.events == [] and sk.pull.point == (0.0, 0.0, 0.0)


def test_controller_gives_the_left_button_to_the_sketch():
    cam = Camera(position=(0.0, 0.0, 4.0), target=(0.0, 0.0, 0.0))
    ctl = InputController(cam)
    ctl.sketch_mouse = True
    start = cam.position
    assert ctl.cursor(0.5, 0.5, True, False) is None and ctl.cursor(0.7, 0.5, True, False) is None
    assert cam.position == start                           # no orbit on the left button
    ctl.cursor(0.7, 0.5, False, False)
    assert ctl.cursor(0.5, 0.5, False, True) is None and ctl.cursor(0.6, 0.5, False, True) == "orbit"
    ctl.cursor(0.6, 0.5, False, False)
    assert ctl.cursor(0.5, 0.5, False, True, shift=True) is None
    assert ctl.cursor(0.6, 0.5, False, True, shift=True) == "pan"
    ctl.sketch_mouse = False
    ctl.cursor(0.6, 0.5, False, False)
    assert ctl.cursor(0.5, 0.5, True, False) is None and ctl.cursor(0.6, 0.5, True, False) == "orbit"


class FakeGui:
    def __init__(self, clicks=()):
        self.clicks, self.buttons = set(clicks), []

    def button(self, label):
        self.buttons.append(label)
        return label in self.clicks


def test_a_choice_is_a_button_that_cycles():
    from isoflow.render.window import Control
    p = Param("calm", choices=("calm", "wild", "still"))
    c = Control("mode", p, lambda: "calm", lambda v: None)
    g = FakeGui()
    assert LiveWindow._widget(g, c, "mode", "calm") is None and g.buttons == ["mode: calm##mode"]
    g = FakeGui({"mode: still##mode"})
    assert LiveWindow._widget(g, c, "mode", "still") == "calm"       # wraps around
    assert next_choice(("a", "b", "c"), "a") == "b" and next_choice(("a", "b"), "zzz") == "a"


def test_long_messages_wrap_and_the_keys_are_listed(session, capsys):
    msg = "reload failed, kept the old sketch: " + "x" * 30 + " " + "word " * 30
    lines = wrap(msg, 0.26 * 1280)
    assert all(len(ln) <= 45 for ln in lines) and " ".join(lines).split() == msg.split()
    assert "h hides the panel, Esc quits" in KEYS_TEXT
    assert HELP[-1] == HELP_SKETCH_MOUSE[-1] == "h: hide panel, Esc: quit"
    session.window.open = False
    session.run()
    assert session.msgs["info"][0] == KEYS_TEXT                     # printed when the window opens
    from isoflow.cli import main
    assert main(["run", "--help"]) == 0
    out = " ".join(capsys.readouterr().out.split())
    assert "space pauses" in out and "h hides the panel, Esc quits" in out


def test_module_function_sketches_get_callbacks_too(tmp_path):
    p = tmp_path / "funcs.py"
    p.write_text('''\
"""Module functions."""
events = []


def setup(s):
    s.dots = s.swarm("dots", 4, space=None)
    s.dots.add_points([(0.0, 0.0, 0.0)])


def mouse_pressed(s):
    events.append(("pressed", s.mouse.button))


def key_pressed(s, key):
    events.append(("key", key))
''')
    run = Runner(str(p), overrides={"render.width": 40, "render.height": 30})
    sk = run.sketch
    assert wants_mouse(sk)
    cam = sk.camera
    assert dispatch(sk, InputFrame(0.5, 0.5, frozenset({"left"}), pressed_keys=("q",)), cam, 40, 30) == \
        ["key_pressed", "mouse_pressed"]
    assert sk._module.events == [("key", "q"), ("pressed", "left")]
