"""``isoflow run``: a sketch in a live window, with sliders, pause/step/reset, save and reload.

:class:`LiveSession` is the loop, written against a small window interface so that
tests drive it with a fake window (no display needed). The real window is
:class:`~isoflow.render.window.LiveWindow`; what the session uses of it:

* ``poll()``: handles input, calling ``on_reset`` / ``on_save_preset`` for ``r`` / ``p``
  (and showing an exception they raise as its ``message``);
* ``running``, ``take_step()`` (pause and single steps live in the window);
* ``show(drawlist, settings, status)``, ``close()``;
* the attributes ``controls`` (one slider each), ``camera`` (and
  ``controller.camera``) and ``message``, which the session replaces after a rebuild;
* ``input`` (optional): the last poll's :class:`~isoflow.interact.InputFrame`, handed to
  the sketch's ``self.mouse``, ``self.keys`` and callbacks; ``controller.sketch_mouse``
  is set when the sketch owns the left button.

Each loop turn (:meth:`LiveSession.tick`): reload if the sketch or preset file
changed, apply a pending rebuild, poll input, advance the simulation one frame
unless paused (never before the current frame was shown), run ``draw(frame)`` for
a frame not drawn yet (or after a parameter changed), show it. As in
``isoflow render``, frame 0 is what ``setup()`` built.

Parameters (sliders): a sketch parameter linked to behaviors (``sketch.linked``)
changes live; any other sketch parameter rebuilds the sketch (``setup()`` again)
keeping the camera; behavior, ``render.*``, ``camera.*``, ``sim.*`` and ``shader.*``
parameters change live. Changed values go to :attr:`Runner.live`, the highest
precedence source, so they survive reset, rebuild and reload, except where a reload
brings a new value for the same key from the edited file. A reload or rebuild that
fails prints its one-line error, shows it in the window and keeps the old sketch.
"""
from __future__ import annotations

import os
import sys
from pathlib import Path
from typing import Any, Callable

import numpy as np

from . import presets as pr
from .errors import IsoflowError, ParamError

#: render settings the window fixes (its size) and that sliders therefore leave alone
FIXED_KEYS = ("render.width", "render.height")


def _one_line(e: BaseException) -> str:
    text = str(e) if isinstance(e, IsoflowError) else f"{type(e).__name__}: {e}"
    parts = [ln.strip() for ln in text.splitlines() if ln.strip()]
    return "; ".join(parts) or type(e).__name__


def _same(p, a, b) -> bool:
    """Equal as the window's widgets see them (ImGui sliders work in float32)."""
    try:
        return _same_values(p, a, b)
    except (TypeError, ValueError):   # not even a number: let validation say what is wrong
        return False


def _same_values(p, a, b) -> bool:
    if p.kind == "float":
        return np.float32(a) == np.float32(b)
    if p.kind == "vec":
        return len(a) == len(b) and bool(np.all(np.asarray(a, np.float32) == np.asarray(b, np.float32)))
    return a == b


def _info(msg: str) -> None:
    print(msg, flush=True)


def _error(msg: str) -> None:
    print(f"isoflow: {msg}", file=sys.stderr, flush=True)


class LiveSession:
    """The live loop of one :class:`~isoflow.runner.Runner`.

    Args:
        runner: a built runner.
        window: a window object (see the module docstring); default: a new
            :class:`~isoflow.render.window.LiveWindow` made by ``window_factory``.
        window_factory: called as ``factory(width, height, title=, controls=, camera=,
            on_reset=, on_save_preset=, sketch_dir=)``.
        preset_dir: where :meth:`save_preset` writes (default ``presets/``).
        info, error: where messages go (default stdout and stderr).
    """

    def __init__(self, runner, window=None, *, window_factory: Callable | None = None,
                 preset_dir: str | os.PathLike | None = None,
                 info: Callable[[str], None] = _info, error: Callable[[str], None] = _error):
        self.runner = runner
        self.preset_dir = Path(preset_dir) if preset_dir is not None else Path("presets")
        self.info, self.error_out = info, error
        self.frame = 0
        self.drawlist = None
        self.dirty = True          # the current frame needs draw()
        self.shown = False         # the current frame was shown at least once
        self.error = ""            # a draw()/step failure: the simulation holds until something changes
        self.rebuilds = 0          # successful builds after the first (reset, rebuild, reload)
        self._pending: dict[str, tuple[bool, Any]] = {}   # live keys awaiting a rebuild: previous state
        self._controls_stale = False
        self._stamps = self._stat_all()
        sk = runner.sketch
        if window is None:
            if window_factory is None:
                from .render.window import LiveWindow
                window_factory = LiveWindow
            w, h = sk.render.size
            window = window_factory(w, h, title=self.title(), controls=self.controls(), camera=sk.camera,
                                    on_reset=self.reset, on_save_preset=self.save_preset,
                                    sketch_dir=runner.sketch_path.parent)
        else:
            window.controls = self.controls()
            self._set_camera(window, sk.camera)
            window.on_reset, window.on_save_preset = self.reset, self.save_preset
        self.window = window
        for h in runner.hooks:        # OSC/MIDI inputs (isoflow.io): setup()-only sketch params rebuild
            h.rebuild = self.set_param
        self.touched = None           # the key of the slider moved last (MIDI learn binds it)
        window.on_learn = self.learn

    # -- what the window shows ---------------------------------------------------------
    def title(self) -> str:
        r = self.runner
        return f"isoflow: {r.name}" + (f" ({r.preset.name})" if r.preset is not None else "")

    def status(self) -> str:
        sk = self.runner.sketch
        s = f"{self.runner.name}  frame {self.frame}  t = {sk.time:.2f} s"
        for line in solver_status(sk.stage):
            s += "\n" + line           # a line of the panel each
        return s + ("  [held: error]" if self.error else "")

    def _message(self, text: str) -> None:
        try:
            self.window.message = text
        except AttributeError:
            pass

    @staticmethod
    def _set_camera(window, camera) -> None:
        window.camera = camera
        ctl = getattr(window, "controller", None)
        if ctl is not None:
            ctl.camera = camera

    # -- controls ------------------------------------------------------------------------
    def controls(self) -> list:
        """One :class:`~isoflow.render.window.Control` per parameter: the sketch's, then the
        behaviors', then render, camera, sim and shader settings."""
        from .render.window import Control
        sk = self.runner.sketch
        out = []
        for key, (owner, name, p) in pr.targets(sk, "before").items():
            out.append(Control(key, p, self._getter(owner, name), self._setter(key, owner, name, p, True)))
        after = pr.targets(sk, "after")
        order = {ns: i for i, ns in enumerate(("render", "camera", "sim", "shader"))}
        keys = sorted((k for k in after if k not in FIXED_KEYS),
                      key=lambda k: (order.get(k.split(".")[0], -1), ))   # stable: behaviors first
        for key in keys:
            owner, name, p = after[key]
            out.append(Control(key, p, self._getter(owner, name), self._setter(key, owner, name, p, False)))
        return out

    @staticmethod
    def _getter(owner, name):
        return lambda: owner.raw(name)

    def _setter(self, key, owner, name, p, sketch_param: bool):
        def set_value(value):
            self.touched = key
            self.set_param(key, value, _target=(owner, name, p, sketch_param))
        return set_value

    def learn(self) -> str:
        """MIDI learn (the ``m`` key): the next CC moved drives the slider moved last. Returns
        what to show."""
        midi = [h for h in self.runner.hooks if hasattr(h, "learn")]
        if not midi:
            msg = "MIDI learn needs a MIDI input: [midi] input = \"port name\" in the preset"
        elif self.touched is None:
            msg = "MIDI learn: move a slider first, then press m"
        else:
            midi[0].learn(self.touched)
            msg = f"MIDI learn: move a control to bind it to {self.touched}"
        self.info(msg)
        return msg

    def control(self, key: str):
        """The window's control for ``key`` (tests and scripts)."""
        for c in self.window.controls:
            if c.key == key:
                return c
        raise KeyError(key)

    def set_param(self, key: str, value: Any, *, _target=None) -> str:
        """Change parameter ``key`` as its slider does. Returns ``"live"`` (changed in place),
        ``"rebuild"`` (an unlinked sketch parameter: setup() runs again next tick) or
        ``"same"``. Invalid values raise :class:`ParamError`."""
        sk = self.runner.sketch
        if _target is None:
            before, after = pr.targets(sk, "before"), pr.targets(sk, "after")
            if key in before:
                _target = (*before[key], True)
            elif key in after:
                _target = (*after[key], False)
            else:
                raise ParamError(f"unknown key {key!r}; {pr.did_you_mean(key, pr.all_keys(sk))}")
        owner, name, p, sketch_param = _target
        if owner is not sk and sketch_param:
            return "same"     # a control of a sketch replaced meanwhile
        old = owner.raw(name)
        if _same(p, old, value):
            return "same"
        value = p.validate(value, key)
        live = self.runner.live
        if sketch_param and not sk.linked(name):
            if key not in self._pending:
                self._pending[key] = (key in live, live.get(key))
            live[key] = value
            return "rebuild"
        owner.set_param(name, value)      # linked sketch params pass it on to their behaviors
        live[key] = value
        self.dirty = True
        self.error = ""
        if key == "render.shader":
            self._controls_stale = True
        return "live"

    # -- building ------------------------------------------------------------------------
    def _build(self, cls=None, keep_camera_except=frozenset()) -> None:
        r = self.runner
        cam = r.sketch.camera.param_values()
        sk = r.build(cls or r.sketch_class)
        for name, v in cam.items():
            if f"camera.{name}" not in keep_camera_except:
                sk.camera.set_param(name, v)
        self.frame, self.drawlist, self.dirty, self.shown, self.error = 0, None, True, False, ""
        self._set_camera(self.window, sk.camera)
        self.window.controls = self.controls()
        self.rebuilds += 1

    def reset(self) -> None:
        """Run setup() again (the ``r`` key), keeping the camera and the window's changes."""
        try:
            self._build()
        except Exception as e:
            self.error_out(f"reset failed: {_one_line(e)}")
            raise
        self.info("reset")

    def _apply_pending(self) -> None:
        pending, self._pending = self._pending, {}
        try:
            self._build()
        except Exception as e:
            live = self.runner.live
            for key, (had, old) in pending.items():
                if had:
                    live[key] = old
                else:
                    live.pop(key, None)
            msg = f"rebuild for {', '.join(pending)} failed, kept the old sketch: {_one_line(e)}"
            self.error_out(msg)
            self._message(msg)

    def reload(self) -> None:
        """Re-read the sketch and preset files and rebuild. Values the edited files change
        replace the window's changes and the camera for those keys. On an error nothing
        changes (the old sketch keeps running) and the error is raised."""
        from .runner import load_sketch_class
        r = self.runner
        old_preset, old_live = r.preset, dict(r.live)
        old_files = r.file_values()
        try:
            if r.preset is not None and r.preset.path is not None:
                r.preset = pr.load(r.preset.path)
            cls = load_sketch_class(r.sketch_path)
            new_files = dict(getattr(cls, "defaults", {}) or {})
            if r.preset is not None:
                new_files.update(r.preset.values)
            changed = {k for k in set(old_files) | set(new_files)
                       if old_files.get(k, _MISSING) != new_files.get(k, _MISSING)}
            for k in changed:
                r.live.pop(k, None)
            self._build(cls, keep_camera_except=changed)
        except BaseException:
            r.preset = old_preset
            r.live.clear()
            r.live.update(old_live)
            raise

    # -- files ---------------------------------------------------------------------------
    def _stat_all(self) -> dict[str, tuple | None]:
        out = {}
        for f in self.runner.watched_files():
            try:
                st = os.stat(f)
                out[str(f)] = (st.st_mtime_ns, st.st_size)
            except OSError:
                out[str(f)] = None
        return out

    def check_reload(self) -> bool | None:
        """Reload if a watched file changed since the last look: True (reloaded), False (it
        failed; the old sketch runs on) or None (nothing changed)."""
        now = self._stat_all()
        if now == self._stamps or any(v is None for v in now.values()):
            return None       # unchanged, or a file is being replaced right now: look again later
        self._stamps = now
        try:
            self.reload()
        except Exception as e:
            msg = f"reload failed, kept the old sketch: {_one_line(e)}"
            self.error_out(msg)
            self._message(msg)
            return False
        self._stamps = self._stat_all()
        self.info(f"reloaded {', '.join(Path(f).name for f in now)}")
        self._message("reloaded")
        return True

    # -- saving --------------------------------------------------------------------------
    def save_preset(self) -> Path:
        """Save the current parameters as ``presets/<sketch>_<timestamp>.toml`` (the ``p``
        key); prints and returns the path."""
        r = self.runner
        desc = "saved from isoflow run" + (f" (from preset {r.preset.name})" if r.preset is not None else "")
        try:
            path = pr.save(r.snapshot(desc), pr.new_preset_path(r.name, self.preset_dir))
        except Exception as e:
            self.error_out(f"saving the preset failed: {_one_line(e)}")
            raise
        self.info(f"saved preset {path}")
        return path

    # -- the loop ------------------------------------------------------------------------
    def _fail(self, what: str, e: BaseException) -> None:
        self.error = f"{what}: {_one_line(e)}"
        self.error_out(f"{self.error} (fix the sketch and save, change a parameter, or reset)")
        self._message(self.error)

    def tick(self) -> bool:
        """One turn of the loop; False once the window was closed."""
        w = self.window
        self.check_reload()
        if self._pending:
            self._apply_pending()
        if self._controls_stale:
            self._controls_stale = False
            w.controls = self.controls()
        self._interaction_mode()
        w.poll()
        if not w.running:
            return False
        r = self.runner
        shader = r.sketch.render.shader
        if r.poll_inputs():           # OSC, MIDI, audio (isoflow.io) changed a value: draw again
            self.dirty, self.error = True, ""
            self._controls_stale |= r.sketch.render.shader != shader
        self._interact()
        if self.shown and not self.error and w.take_step():
            try:
                r.advance()
                self.frame += 1
                self.dirty = True
            except Exception as e:
                self._fail(f"step to frame {self.frame + 1} failed", e)
        if self.dirty and not self.error:
            try:
                self.drawlist = r.draw(self.frame)
                self.dirty = False
            except Exception as e:
                self._fail("draw failed", e)
        if self.drawlist is None:
            from .render.drawlist import DrawList
            self.drawlist = DrawList()
        w.show(self.drawlist, r.sketch.render, self.status())
        self.shown = True
        return True

    # -- interaction (isoflow.interact) ---------------------------------------------------
    def _interaction_mode(self) -> None:
        from .interact import wants_mouse
        ctl = getattr(self.window, "controller", None)
        if ctl is not None:
            ctl.sketch_mouse = wants_mouse(self.runner.sketch)

    def _interact(self) -> None:
        """Hand the window's input of this poll to the sketch: ``self.mouse``, ``self.keys``
        and its callbacks. A callback's error holds the simulation like a draw() error."""
        frame = getattr(self.window, "input", None)
        if frame is None or self.error:
            return
        from .interact import dispatch
        from .runner import _sketch_failure
        sk = self.runner.sketch
        size = getattr(self.window, "size", None) or (getattr(self.window, "width", None),
                                                       getattr(self.window, "height", None))
        w, h = size if all(size) else sk.render.size
        drives = [(b, n, tuple(b.raw(n))) for b, n, _ in sk.mouse.drives()]
        try:
            called = dispatch(sk, frame, self.window.camera, int(w), int(h))
        except Exception as e:
            self._fail("a mouse or key callback failed",
                       _sketch_failure(e, self.runner.sketch_path, "the callback"))
            return
        if called or any(tuple(b.raw(n)) != v for b, n, v in drives):
            self.dirty = True

    def run(self) -> None:
        """Loop until the window closes (then close it)."""
        from .render.window import KEYS_TEXT
        self.info(KEYS_TEXT)
        try:
            while self.tick():
                pass
        finally:
            self.window.close()


_MISSING = object()


def run_live(runner, **kw) -> None:
    """``isoflow run``: open the window for ``runner``'s sketch and loop until it is closed."""
    LiveSession(runner, **kw).run()


def solver_status(stage) -> list[str]:
    """One short line per fluid solver of the stage: its last substep's iterations and density
    error (the implicit solvers' stats), e.g. ``fluid: dfsph 2+1 it, 0.031%``."""
    out = []
    for s in stage.swarms.values():
        for b in s.behaviors.active():
            st = b.solver_stats() if hasattr(b, "solver_stats") else {}
            if not st:
                continue
            its = f"{st.get('iterations', 0)}"
            if "divergence_iterations" in st:
                its += f"+{st['divergence_iterations']}"
            line = f"{s.name}: {b.solver_name} {its} it, {st.get('density_error', 0.0):.3f}%"
            if not st.get("converged", True):
                line += " NOT CONVERGED"
            if st.get("omega_backoffs"):
                line += f", omega lowered {st['omega_backoffs']}x"
            out.append(line)
    return out
