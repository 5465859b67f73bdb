"""Mouse and keys in sketches, as Processing users expect (``isoflow run`` only).

Inside a sketch::

    def draw(self, frame):
        if self.mouse.pressed:                     # any button held over the image
            self.attractor.point = self.mouse.world    # the point under the cursor (3D)
        if "a" in self.keys:                       # keys held now
            ...

    def mouse_pressed(self):  ...                 # callbacks, each optional
    def mouse_released(self): ...
    def mouse_dragged(self):  ...                 # moved with a button held
    def mouse_moved(self):    ...                 # moved, no button
    def key_pressed(self, key): ...               # key: "a", "space", "Up", ...
    def key_released(self, key): ...

``self.mouse``: ``x, y`` (pixels of the image, from its top-left corner), ``px, py`` (the
previous position), ``u, v`` (the same as fractions 0..1), ``pressed``, ``button``
(``"left"``, ``"right"`` or None), ``buttons``, ``over`` (the cursor is over the image,
not the panel) and ``world``: the point under the cursor on ``mouse.plane``, a
``(point, normal)`` pair; None (the default) is the plane through the camera's target
facing the camera. ``mouse.drive(behavior, "point")`` makes a behavior's 3-vector
parameter follow ``mouse.world`` while a button is held (``when="always"``: whenever
the mouse moves): the way to move ``Attractor.point`` or ``Flock.seek_target`` live.

A sketch that defines a mouse callback or drives a parameter owns the left button: it
no longer orbits the camera; the right button orbits, shift + right drag pans. Keys
reach ``key_pressed`` as well as the window (space still pauses). In ``isoflow render``
nothing moves the mouse: ``mouse.pressed`` stays False and no callback runs.

:class:`InputFrame` is what a window reports per poll; :func:`dispatch` turns it into
``self.mouse``/``self.keys`` updates and callback calls (tested with a fake window).
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

MOUSE_CALLBACKS = ("mouse_pressed", "mouse_released", "mouse_dragged", "mouse_moved")
KEY_CALLBACKS = ("key_pressed", "key_released")


@dataclass
class InputFrame:
    """One poll of a window's input: the cursor in GGUI's coordinates (``u, v`` in 0..1,
    origin bottom-left), the buttons held, the keys pressed and released since the last
    poll, and whether the cursor is over the panel."""
    u: float = 0.5
    v: float = 0.5
    buttons: frozenset = frozenset()
    pressed_keys: tuple = ()
    released_keys: tuple = ()
    over_panel: bool = False


def cursor_ray(camera, x: float, y: float, width: int, height: int) -> tuple[np.ndarray, np.ndarray]:
    """The ray through image pixel ``(x, y)`` (from the top-left corner): ``(origin, direction)``
    in world space, the inverse of :meth:`Camera.project`."""
    eye, right, up, fwd = camera.basis()
    k = camera.pixels_per_unit(height)
    sx, sy = (float(x) - 0.5 * width) / k, (0.5 * height - float(y)) / k
    if camera.projection == "perspective":
        d = fwd + sx * right + sy * up
        return eye, d / np.linalg.norm(d)
    return eye + sx * right + sy * up, fwd


def on_plane(camera, x: float, y: float, width: int, height: int, plane=None) -> np.ndarray | None:
    """Where the ray through pixel ``(x, y)`` meets ``plane`` ``(point, normal)`` (default: the
    plane through the camera's target facing the camera); None if it never does."""
    o, d = cursor_ray(camera, x, y, width, height)
    if plane is None:
        p0 = np.asarray(camera.target, np.float64)
        n = camera.basis()[3]
    else:
        p0, n = (np.asarray(a, np.float64).reshape(3) for a in plane)
    denom = float(np.dot(d, n))
    if abs(denom) < 1e-12:
        return None
    t = float(np.dot(p0 - o, n)) / denom
    if t < 0 or not math.isfinite(t):
        return None
    return o + t * d


class Mouse:
    """The mouse as a sketch sees it (see the module docstring)."""

    def __init__(self):
        self.x = self.y = self.px = self.py = 0.0
        self.u = self.v = 0.5
        self.buttons: frozenset = frozenset()
        self.over = False
        self.plane = None
        self.world: np.ndarray | None = None
        self.capture = False          # True: the left button is the sketch's (set by dispatch, or by hand)
        self._drives: list[tuple[Any, str, str]] = []

    @property
    def pressed(self) -> bool:
        return bool(self.buttons)

    @property
    def button(self) -> str | None:
        return "left" if "left" in self.buttons else ("right" if "right" in self.buttons else None)

    def drive(self, behavior, param: str, when: str = "pressed") -> None:
        """Make ``behavior``'s 3-vector parameter ``param`` follow :attr:`world` while a button
        is held (``when="pressed"``) or whenever the mouse moves (``"always"``)."""
        from .errors import ParamError
        if when not in ("pressed", "always"):
            raise ParamError(f"mouse.drive(when={when!r}): expected 'pressed' or 'always'")
        p = type(behavior).params().get(param) if hasattr(type(behavior), "params") else None
        if p is None or p.kind != "vec" or p.length != 3:
            raise ParamError(f"mouse.drive({type(behavior).__name__}, {param!r}): not a 3-vector parameter of "
                             f"{type(behavior).__name__}")
        self._drives.append((behavior, param, when))

    def drives(self) -> list[tuple[Any, str, str]]:
        """The ``(behavior, param, when)`` that :meth:`drive` set up, in order."""
        return list(self._drives)

    def __repr__(self) -> str:
        w = None if self.world is None else tuple(round(float(c), 4) for c in self.world)
        return f"Mouse(x={self.x:.1f}, y={self.y:.1f}, buttons={sorted(self.buttons)}, world={w})"


class Keys(set):
    """The keys held now (``"a" in self.keys``); :attr:`last` is the last key pressed."""
    last: str | None = None


def wants_mouse(sketch) -> bool:
    """Does the sketch own the left button (a mouse callback, a drive, or ``mouse.capture``)?"""
    from .sketch import Sketch
    cls = type(sketch)
    mod = getattr(sketch, "_module", None)
    own = any(getattr(cls, n, None) is not getattr(Sketch, n, None) for n in MOUSE_CALLBACKS)
    own = own or (mod is not None and any(callable(getattr(mod, n, None)) for n in MOUSE_CALLBACKS))
    return bool(own or sketch.mouse._drives or sketch.mouse.capture)


def dispatch(sketch, frame: InputFrame, camera, width: int, height: int) -> list[str]:
    """Update ``sketch.mouse`` and ``sketch.keys`` from ``frame`` and call the sketch's
    callbacks; returns the callbacks called (in order). A callback's exception propagates."""
    m, keys = sketch.mouse, sketch.keys
    called: list[str] = []

    mod = getattr(sketch, "_module", None)    # module-function sketches: mouse_pressed(s), ...

    def call(name, *args):
        fn = getattr(sketch, name, None)
        if fn is None and mod is not None and callable(getattr(mod, name, None)):
            fn = getattr(mod, name).__get__(sketch)
        if fn is not None:
            fn(*args)
            called.append(name)

    for k in frame.pressed_keys:
        keys.add(k)
        keys.last = k
        call("key_pressed", k)
    for k in frame.released_keys:
        keys.discard(k)
        call("key_released", k)
    x, y = float(frame.u) * width, (1.0 - float(frame.v)) * height
    moved = (x, y) != (m.x, m.y)
    m.px, m.py, m.x, m.y, m.u, m.v = m.x, m.y, x, y, float(frame.u), float(frame.v)
    m.over = not frame.over_panel and 0.0 <= frame.u <= 1.0 and 0.0 <= frame.v <= 1.0
    was = m.buttons
    now = frozenset(frame.buttons) if (m.over or was) else frozenset()   # a press on the panel is the panel's
    m.buttons = now
    w = on_plane(camera, x, y, width, height, m.plane)
    if w is not None:
        m.world = w
    for beh, pname, when in m._drives:
        if m.world is not None and (now if when == "pressed" else moved or now):
            beh.set_param(pname, tuple(float(c) for c in m.world))
    if now and not was:
        call("mouse_pressed")
    elif was and not now:
        call("mouse_released")
    if moved and not (now and not was):
        call("mouse_dragged" if now else "mouse_moved")
    return called


__all__ = ["Mouse", "Keys", "InputFrame", "dispatch", "wants_mouse", "cursor_ray", "on_plane"]
