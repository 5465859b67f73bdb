"""The live loop (isoflow run) driven by a fake window: frames, pause/step, reset, save, reload, sliders."""
import os
from pathlib import Path

import numpy as np
import pytest

from isoflow import presets as pr
from isoflow.errors import ParamError
from isoflow.live import LiveSession
from isoflow.render.window import InputController, as_controls
from isoflow.runner import Runner

SKETCH = '''\
"""A live test sketch."""
from isoflow import Param, Sketch, behaviors as b


class Live(Sketch):
    """A live test sketch."""

    k = Param(2.0, min=0.0, max=100.0, doc="linked to the spring")
    n = Param(2, min=1, max=6, doc="dots: setup() must run again")
    fail_at = Param(-1, min=-1, max=1000, doc="draw() raises at this frame")
    defaults = {"render.width": 40, "render.height": 30, "render.backend": "raster", "render.fps": 10,
                "camera.fov": 50.0}

    def setup(self):
        if int(self.n) == 5:
            raise ValueError("five is not allowed")
        self.draws = []
        self.dots = self.swarm("dots", 8, space=None)
        self.dots.add_points([(0.1 * i, 0.0, 0.0) for i in range(int(self.n))], velocities=(1.0, 0.0, 0.0))
        self.dots.behave(b.Spring(stiffness=self.k))

    def draw(self, frame):
        if frame == self.fail_at:
            raise RuntimeError("draw fails here")
        self.draws.append(frame)
        self.particles(self.dots)
'''


class FakeWindow:
    """What LiveSession uses of LiveWindow, with scripted keys and a real InputController."""

    def __init__(self, width, height, *, title="", controls=(), camera=None, on_reset=None,
                 on_save_preset=None, sketch_dir=None):
        self.size = (width, height)
        self.title = title
        self.controls = as_controls(controls)
        self.camera = camera
        self.controller = InputController(camera, aspect=width / height)
        self.on_reset, self.on_save_preset = on_reset, on_save_preset
        self.sketch_dir = sketch_dir
        self.message = ""
        self.keys: list[str] = []
        self.shown: list[tuple] = []
        self.closed = False
        self.open = True

    @property
    def running(self):
        return self.open and not self.controller.quit

    def take_step(self):
        return self.controller.take_step()

    def poll(self):   # as LiveWindow.poll: keys, then callbacks; their errors become the message
        actions = []
        while self.keys:
            a = self.controller.key(self.keys.pop(0))
            actions.append(a)
            try:
                if a == "reset":
                    self.on_reset()
                    self.message = "reset"
                elif a == "save":
                    self.message = f"saved {self.on_save_preset()}"
            except Exception as e:
                self.message = f"{type(e).__name__}: {e}"
        return actions

    def show(self, drawlist, settings, status=""):
        self.shown.append((status, len(drawlist.items), settings))

    def close(self):
        self.closed = True


@pytest.fixture
def files(tmp_path):
    sketch = tmp_path / "live.py"
    sketch.write_text(SKETCH)
    preset = tmp_path / "live_preset.toml"
    preset.write_text('sketch = "live"\ndescription = "test"\nk = 3.0\n[sim]\nspeed = 1.0\n')
    return sketch, preset


@pytest.fixture
def session(files, tmp_path):
    sketch, preset = files
    msgs = {"info": [], "error": []}
    s = LiveSession(Runner(preset=str(preset)), window_factory=FakeWindow, preset_dir=tmp_path / "saved",
                    info=msgs["info"].append, error=msgs["error"].append)
    s.msgs = msgs
    return s


def ticks(s, n):
    for _ in range(n):
        assert s.tick()


def touch(path: Path, text: str):
    """Write ``text`` and make sure the mtime moves on (coarse file system clocks)."""
    old = path.stat().st_mtime_ns
    path.write_text(text)
    if path.stat().st_mtime_ns == old:
        os.utime(path, ns=(old + 10**9, old + 10**9))


def test_window_gets_size_title_controls_and_the_sketchs_camera(session):
    w = session.window
    assert w.size == (40, 30) and w.title == "isoflow: live (live_preset)"
    keys = [c.key for c in w.controls]
    assert keys[:3] == ["k", "n", "fail_at"]
    assert keys[3].startswith("dots.spring.")                          # behaviors next
    assert {"render.fps", "camera.position", "sim.speed", "shader.max_speed"} <= set(keys)
    assert "render.width" not in keys and "render.height" not in keys   # the window fixes its size
    assert w.camera is session.runner.sketch.camera is w.controller.camera
    assert session.control("k").get() == 3.0


def test_frames_draw_render_step_in_order(session):
    sk = session.runner.sketch
    ticks(session, 3)
    assert sk.draws == [0, 1, 2] and session.frame == 2
    assert sk.time == pytest.approx(0.2)
    assert [st.split()[2] for st, _, _ in session.window.shown] == ["0", "1", "2"]
    assert all(n == 1 for _, n, _ in session.window.shown)
    s0 = session.window.shown[0][0]
    assert s0.startswith("live  frame 0  t = 0.00 s")


def test_pause_and_step(session):
    sk = session.runner.sketch
    ticks(session, 2)
    session.window.keys.append(" ")
    ticks(session, 3)
    assert session.frame == 1 and sk.draws == [0, 1]        # paused: no step, no new draw()
    assert len(session.window.shown) == 5                   # but the window keeps showing it
    session.window.keys += ["n"]
    ticks(session, 2)
    assert session.frame == 2 and sk.draws == [0, 1, 2]
    session.window.keys += ["n", "n"]                       # two steps asked at once: one a turn
    ticks(session, 1)
    assert session.frame == 3
    ticks(session, 2)
    assert session.frame == 4
    session.window.keys.append(" ")
    ticks(session, 2)
    assert session.frame == 6


def test_reset_runs_setup_again_and_keeps_camera(session):
    ticks(session, 4)
    old = session.runner.sketch
    session.window.camera.orbit(0.4, 0.2)
    pos = session.window.camera.position
    session.window.keys.append("r")
    ticks(session, 1)
    sk = session.runner.sketch
    assert sk is not old and session.frame == 0 and sk.time == 0.0 and sk.draws == [0]
    assert session.window.message == "reset"
    assert session.window.camera is sk.camera and session.window.controller.camera is sk.camera
    assert np.allclose(sk.camera.position, pos)
    assert session.msgs["info"][-1] == "reset"


def test_save_preset_writes_a_new_file_that_loads_to_the_same_values(session, files, tmp_path):
    ticks(session, 1)
    session.control("dots.spring.center").set((0.0, 0.5, 0.0))
    session.window.camera.zoom(0.5)
    session.window.keys.append("p")
    ticks(session, 1)
    saved = sorted((tmp_path / "saved").glob("live_*.toml"))
    assert len(saved) == 1
    assert session.window.message == f"saved {saved[0]}"
    assert session.msgs["info"][-1] == f"saved preset {saved[0]}"
    assert pr.load(saved[0]).sketch == "live"                # by name: the file goes on the command line
    again = Runner(str(files[0]), preset=str(saved[0]))
    assert pr.current_values(again.sketch) == pr.current_values(session.runner.sketch)
    session.window.keys.append("p")                       # a second save: another file, never overwritten
    ticks(session, 1)
    assert len(list((tmp_path / "saved").glob("live_*.toml"))) == 2


def test_linked_param_changes_live(session):
    ticks(session, 3)
    sk = session.runner.sketch
    spring = sk.dots.behaviors["spring"]
    assert session.control("k").set(7.0) is None
    ticks(session, 1)
    assert session.runner.sketch is sk and spring.stiffness == 7.0 and sk.k == 7.0
    assert session.frame == 3 and session.runner.live == {"k": 7.0}
    session.window.keys.append("r")                      # kept over a reset
    ticks(session, 1)
    assert session.runner.sketch.k == 7.0 and session.runner.sketch.dots.behaviors["spring"].stiffness == 7.0


def test_unlinked_sketch_param_rebuilds_keeping_camera(session):
    ticks(session, 3)
    sk = session.runner.sketch
    session.window.camera.orbit(-0.5, 0.1)
    pos = session.window.camera.position
    assert session.set_param("n", 4) == "rebuild"
    assert session.runner.sketch is sk                    # at the next turn, not inside the widget loop
    ticks(session, 1)
    new = session.runner.sketch
    assert new is not sk and new.dots.n == 4 and session.frame == 0
    assert np.allclose(new.camera.position, pos) and session.window.camera is new.camera
    assert [c.get() for c in session.window.controls if c.key == "n"] == [4]


def test_failed_rebuild_keeps_the_old_sketch(session):
    ticks(session, 2)
    sk = session.runner.sketch
    session.set_param("n", 5)                             # setup() raises for 5
    ticks(session, 2)
    assert session.runner.sketch is sk and session.frame == 3       # still running
    assert "rebuild for n failed, kept the old sketch" in session.msgs["error"][-1]
    assert "five is not allowed" in session.window.message
    assert "n" not in session.runner.live and sk.n == 2


def test_other_params_change_live(session):
    ticks(session, 2)
    sk = session.runner.sketch
    session.control("dots.spring.stiffness").set(11.0)
    session.control("render.fps").set(20)
    session.control("shader.max_speed").set(0.25)
    session.control("sim.speed").set(2.0)
    session.control("camera.fov").set(30.0)
    ticks(session, 1)
    assert session.runner.sketch is sk
    assert sk.dots.behaviors["spring"].stiffness == 11.0 and sk.render.fps == 20
    assert sk.shader_values().max_speed == 0.25 and sk.stage.sim.speed == 2.0 and sk.camera.fov == 30.0
    assert sk.time == pytest.approx(0.1 + 0.05 * 2.0)     # 1/fps * speed


def test_param_change_while_paused_redraws(session):
    ticks(session, 2)
    sk = session.runner.sketch
    session.window.keys.append(" ")
    ticks(session, 2)
    assert sk.draws == [0, 1]
    session.control("shader.max_speed").set(0.3)
    ticks(session, 1)
    assert sk.draws == [0, 1, 1] and session.frame == 1


def test_slider_values_equal_in_float32_change_nothing(session):
    ticks(session, 1)
    sk = session.runner.sketch
    k = float(np.float32(sk.k))                            # what an ImGui float slider hands back
    assert session.set_param("k", k) == "same" or k == sk.k
    v = float(np.float32(0.1))
    sk.stage.sim.cfl = 0.1
    assert session.set_param("sim.cfl", v) == "same"
    assert session.set_param("n", 2) == "same"
    ticks(session, 1)
    assert session.runner.sketch is sk and session.runner.live == {}


def test_invalid_values_and_keys(session):
    with pytest.raises(ParamError, match=r"k = 500: is above the maximum"):
        session.control("k").set(500.0)
    with pytest.raises(ParamError, match=r"render.fps = 0: is below the minimum"):
        session.control("render.fps").set(0)
    with pytest.raises(ParamError, match="unknown key 'render.fsp'"):
        session.set_param("render.fsp", 3)
    assert session.runner.live == {}


def test_reload_on_sketch_file_save(session, files):
    sketch, _ = files
    ticks(session, 3)
    old = session.runner.sketch
    session.control("k").set(9.0)
    touch(sketch, SKETCH.replace('"camera.fov": 50.0', '"camera.fov": 60.0')
          .replace("self.draws.append(frame)", "self.draws.append(frame * 10)"))
    ticks(session, 2)
    sk = session.runner.sketch
    assert sk is not old and type(sk) is not type(old)
    assert sk.draws == [0, 10]                             # the new draw()
    assert sk.k == 9.0                                     # the window's change survives
    assert sk.camera.fov == 60.0                           # the file changed camera.fov: it wins
    assert session.window.message == "reloaded" and session.msgs["info"][-1] == "reloaded live.py, live_preset.toml"


def test_reload_on_preset_file_save(session, files):
    _, preset = files
    ticks(session, 2)
    session.control("k").set(9.0)
    session.control("render.fps").set(20)
    session.window.camera.orbit(0.3, 0.0)
    pos = session.window.camera.position
    touch(preset, 'sketch = "live"\nk = 4.0\n[sim]\nspeed = 2.0\n')
    ticks(session, 1)
    sk = session.runner.sketch
    assert sk.k == 4.0                                     # edited in the file: the file's new value
    assert sk.render.fps == 20                             # not in the file: the window's value stays
    assert sk.stage.sim.speed == 2.0
    assert np.allclose(sk.camera.position, pos)            # the camera stays
    assert session.runner.preset.description == ""


def test_broken_edit_keeps_the_old_sketch_running_then_recovers(session, files):
    sketch, preset = files
    ticks(session, 2)
    old = session.runner.sketch
    good = preset.read_text()
    touch(preset, good + "[render]\nfsp = 3\n")
    ticks(session, 2)
    assert session.runner.sketch is old and session.frame == 3
    err = session.msgs["error"][-1]
    assert err.startswith(f"reload failed, kept the old sketch: {preset}: unknown key 'render.fsp'")
    assert "\n" not in err and session.window.message == err
    assert session.runner.preset.values.get("render.fsp") is None          # the old preset is kept
    touch(sketch, SKETCH.replace("def draw(self, frame):", "def draw(self, frame)"))
    ticks(session, 1)
    assert session.runner.sketch is old and "SyntaxError" in session.msgs["error"][-1]
    touch(sketch, SKETCH)
    touch(preset, good.replace("k = 3.0", "k = 1.5"))
    ticks(session, 1)
    assert session.runner.sketch is not old and session.runner.sketch.k == 1.5 and session.frame == 0
    n = len(session.msgs["info"])
    ticks(session, 3)                                      # nothing changed: no more reloads
    assert len(session.msgs["info"]) == n


def test_draw_error_holds_until_fixed(session):
    session.control("fail_at").set(2)
    ticks(session, 1)                                      # fail_at is unlinked: rebuilt
    ticks(session, 4)
    assert session.frame == 2 and session.error.startswith("draw failed: ")
    assert "draw fails here" in session.window.message
    assert session.window.shown[-1][0].endswith("[held: error]")
    session.control("fail_at").set(-1)
    ticks(session, 3)
    assert session.error == "" and session.frame == 2 and session.runner.sketch.draws == [0, 1, 2]


def test_quit_closes_the_window(session):
    ticks(session, 1)
    session.window.keys.append("Escape")
    session.run()
    assert session.window.closed


def test_set_param_with_a_wrong_type_says_so(session):
    with pytest.raises(ParamError, match=r"k = 'lots': is text; expected a number in \[0, 100\]"):
        session.set_param("k", "lots")
    with pytest.raises(ParamError, match="has 2 components"):
        session.set_param("camera.position", (1.0, 2.0))
