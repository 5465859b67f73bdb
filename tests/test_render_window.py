"""Live window logic without a display: input state machine, widgets, display check."""
import math

import numpy as np
import pytest

from isoflow.errors import RenderError
from isoflow.params import Param
from isoflow.render import Camera
from isoflow.render import window as wmod
from isoflow.render.window import InputController, as_controls, widget_for


def controller(**kw):
    cam = Camera(position=(0.0, 0.0, 4.0), target=(0.0, 0.0, 0.0))
    return InputController(cam, aspect=2.0, panel_rect=(0.0, 0.0, 0.25, 1.0), **kw), cam


def test_pause_and_single_step():
    c, _ = controller()
    assert c.take_step() and c.take_step()
    assert c.key(" ") == "pause" and c.paused
    assert not c.take_step()
    assert c.key(".") == "step" and c.key("n") == "step"
    assert c.take_step() and c.take_step() and not c.take_step()
    c.key(" ")
    assert not c.paused and c.take_step()
    c.key(" ")
    assert c.key("n") == "step" and c.paused and c.take_step() and not c.take_step()


def test_reset_save_quit_panel_and_unbound_keys():
    c, _ = controller()
    assert c.key("r") == "reset" and c.key("R") == "reset"
    assert c.key("p") == "save"
    assert c.key("h") == "panel" and not c.show_panel
    assert c.key("q") is None
    assert not c.quit and c.key("Escape") == "quit" and c.quit


def test_zoom_keys():
    c, cam = controller()
    c.key("=")
    assert cam.distance == pytest.approx(4.0 / 1.15)
    c.key("-")
    c.key("Down")
    assert cam.distance == pytest.approx(4.0 * 1.15)


def test_left_drag_orbits_right_drag_pans():
    c, cam = controller()
    assert c.cursor(0.5, 0.5, True, False) is None         # press: starts the drag
    assert c.cursor(0.75, 0.5, True, False) == "orbit"      # drag right by a quarter window
    assert cam.distance == pytest.approx(4.0)
    assert np.allclose(cam.target, 0.0)
    assert cam.position[0] == pytest.approx(-4.0 * math.sin(math.pi / 4))   # the scene turned with the mouse
    c.cursor(0.75, 0.5, False, False)                        # release
    before = np.array(cam.target)
    c.cursor(0.5, 0.5, False, True)
    assert c.cursor(0.5, 0.6, False, True) == "pan"          # drag up: the scene follows the mouse
    assert np.array(cam.target)[1] < before[1]
    c.cursor(0.5, 0.6, False, False)
    t0 = np.array(cam.target)
    c.cursor(0.5, 0.5, True, False, shift=True)
    assert c.cursor(0.6, 0.5, True, False, shift=True) == "pan"
    assert np.array(cam.target)[0] < t0[0]


def test_drags_starting_on_the_panel_leave_the_camera():
    c, cam = controller()
    pos = cam.position
    c.cursor(0.1, 0.5, True, False)
    assert c.cursor(0.6, 0.5, True, False) is None
    assert cam.position == pos
    c.cursor(0.6, 0.5, False, False)
    c.key("h")                                               # panel hidden: the same drag orbits
    c.cursor(0.1, 0.5, True, False)
    assert c.cursor(0.6, 0.5, True, False) == "orbit"


def test_widget_for():
    assert widget_for(Param(True), True) == ("checkbox",)
    assert widget_for(Param("a", choices=("a", "b")), "a") == ("choice", ("a", "b"))
    assert widget_for(Param(3, min=1, max=10), 3) == ("slider_int", 1, 10)
    assert widget_for(Param(0.5, min=0.0, max=2.0), 0.5) == ("slider_float", 0.0, 2.0)
    assert widget_for(Param((0.1, 0.2, 0.3), min=0.0, max=1.0), (0.1, 0.2, 0.3)) == ("color",)
    kind, lo, hi = widget_for(Param((0.0, -9.8, 0.0), min=-1e3, max=1e3), (0.0, -9.8, 0.0))
    assert kind == "vec" and lo < -9.8 and hi > 9.8
    kind, lo, hi = widget_for(Param(0.01, min=0.0, max=1e6), 0.01)   # a huge range is narrowed
    assert kind == "slider_float" and lo == 0.0 and 0.01 < hi <= 1.0
    assert widget_for(Param("free text"), "x") == ("text",)


def test_as_controls_from_tuples():
    store = {"v": 1.0}
    ctl = as_controls([("fluid.sph.viscosity", Param(1.0, min=0.0, max=5.0), lambda: store["v"],
                        lambda x: store.__setitem__("v", x))])
    ctl[0].set(2.5)
    assert ctl[0].get() == 2.5 and ctl[0].key == "fluid.sph.viscosity"


def test_no_display_is_a_clear_error(monkeypatch):
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    monkeypatch.setattr(wmod.sys, "platform", "linux")
    with pytest.raises(RenderError, match="DISPLAY"):
        wmod.check_display()
    with pytest.raises(RenderError, match="DISPLAY"):
        wmod.LiveWindow(320, 240)


def test_live_window_when_a_display_exists(tmp_path, monkeypatch):
    import os
    from isoflow.render import ggui
    if not (os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")):
        pytest.skip("no display (run under xvfb-run -a to include this test)")
    if not ggui.vulkan_status().ok:
        pytest.skip("no Vulkan")
    import imageio.v3 as iio
    from isoflow import Stage
    from isoflow.render import DrawList, RenderSettings
    monkeypatch.chdir(tmp_path)
    st = Stage()
    s = st.swarm("p", 10, space=None)
    s.add_points(np.zeros((1, 3)), color=(1.0, 0.0, 0.0), size=0.5)
    store = {"v": 1.0}
    w = wmod.LiveWindow(320, 240, controls=[("a.b", Param(1.0, min=0.0, max=2.0), lambda: store["v"],
                                              lambda v: store.__setitem__("v", v))],
                        camera=Camera(position=(0, 0, 4), target=(0, 0, 0)))
    try:
        settings = RenderSettings(width=320, height=240, shader="constant")
        for i in range(3):
            w.poll()
            if i == 2:
                w.screenshot(tmp_path / "shot.png")
            dl = DrawList()
            dl.particles(s)
            w.show(dl, settings, status="test")
    finally:
        w.close()
    img = iio.imread(tmp_path / "shot.png")
    assert img.shape[:2] == (240, 320 + w.panel_px)                  # the image framed beside the panel
    np.testing.assert_array_equal(img[:, w.panel_px:, :3], w.renderer.to_numpy())   # the raster's very bytes
    assert img[120, w.panel_px + 160, 0] > 100                        # the red particle at the image's centre
    assert img[120, w.panel_px + 160, 1] < 100
    assert not (tmp_path / "imgui.ini").exists()
