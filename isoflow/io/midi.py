"""MIDI in (CC and notes to parameters) and out (figures as CC), with mido and python-rtmidi.

::

    [midi]
    input = "nanoKONTROL2"        # an input port: its name or a part of it (a wrong one lists them)
    output = "Minilogue"          # an output port for [midi.out]
    virtual = false               # true: open virtual ports named "isoflow" instead (Linux, macOS)

    [midi.cc]                     # control number = { key, range, channel (default: any), from }
    1 = { key = "flock.flock.max_speed", range = [0.5, 3.0] }
    7 = { key = "sim.speed", range = [0.0, 2.0], channel = 0 }

    [midi.note]                   # note number: note-on velocity onto the range, note-off its low end;
    36 = { key = "attract", range = [0.0, 1.0] }         # a bool parameter: on while held

    [midi.out]                    # control number = { figure, range, channel (default 0) }
    20 = { figure = "flock.spread", range = [0.0, 3.0] }
    21 = { figure = "flock.centroid.y", range = [-1.0, 1.0] }

Inputs: CC values 0..127 (``from`` changes that) map onto the parameter's ``range``, set
before the next frame as a preset value would be (:func:`isoflow.io.apply_value`; a bad
one is reported once). Messages arrive on mido's callback thread; the frame loop never
waits. Outputs: after each frame the figure (:mod:`isoflow.io.figures`; a vector figure
takes ``.x``, ``.y`` or ``.z``) is mapped from its ``range`` onto 0..127 and sent as a
control change when it changed.

Learn: :meth:`MidiIn.learn` binds the next CC moved to a key path over the range its
slider in the live window has; there, ``m`` binds the slider moved last.
"""
from __future__ import annotations

import queue
from typing import Any, Callable

from .. import presets as pr
from ..errors import IsoflowError, PresetError
from . import Adapter, Mapping, Reporter, _stderr, apply_value, check_table
from .figures import FIGURES, SAMPLED, WIDTH, SwarmFigures

TABLE = ("input", "output", "virtual", "cc", "note", "out")
AXES = {"x": 0, "y": 1, "z": 2}


def _mido():
    try:
        import mido
    except ImportError:
        raise IsoflowError("MIDI needs mido and python-rtmidi: pip install mido python-rtmidi") from None
    return mido


def _open(kind: str, name: Any, virtual: bool, where: str, callback=None):
    """Open a mido port by (part of) its name, or a virtual one; clear errors otherwise."""
    mido = _mido()
    opener = mido.open_input if kind == "input" else mido.open_output
    kw = {"callback": callback} if callback is not None else {}
    try:
        if virtual:
            return opener("isoflow" if kind == "input" else "isoflow out", virtual=True, **kw)
        names = mido.get_input_names() if kind == "input" else mido.get_output_names()
    except Exception as e:   # rtmidi without a MIDI system (no ALSA sequencer, ...)
        raise IsoflowError(f"{where}: MIDI is not available on this machine: {e}") from None
    if not isinstance(name, str) or not name:
        raise PresetError(f"{where}: {kind} = {name!r} must be a port name")
    hits = [n for n in names if n == name] or [n for n in names if name.lower() in n.lower()]
    if not hits:
        raise PresetError(f"{where}: no MIDI {kind} port {name!r}; available: "
                          f"{', '.join(names) if names else 'none'}")
    try:
        return opener(hits[0], **kw)
    except Exception as e:
        raise IsoflowError(f"{where}: cannot open the MIDI {kind} {hits[0]!r}: {e}") from None


def _number(k: Any, where: str, what: str) -> int:
    try:
        n = int(k)
    except (TypeError, ValueError):
        n = -1
    if not 0 <= n <= 127 or str(k).strip() != str(n):
        raise PresetError(f"{where}: {k!r} is not a {what} number in 0..127")
    return n


def _channel(table: dict, where: str, default):
    ch = table.get("channel", default)
    if ch is None:
        return None
    if isinstance(ch, bool) or not isinstance(ch, int) or not 0 <= ch <= 15:
        raise PresetError(f"{where}: channel = {ch!r} must be an integer in 0..15 (mido numbers channels from 0)")
    return ch


class MidiIn(Adapter):
    """CC and note messages to parameters. ``port`` (a mido input) may be None: messages then
    come from :meth:`feed` (tests, or another source of mido messages)."""

    def __init__(self, cc: dict | None = None, notes: dict | None = None, *, log: Callable[[str], None] = _stderr):
        self.cc: dict[int, tuple[int | None, Mapping]] = dict(cc or {})
        self.notes: dict[int, tuple[int | None, Mapping]] = dict(notes or {})
        self.report = Reporter(log)
        self.port = None
        self._q: queue.SimpleQueue = queue.SimpleQueue()
        self._learn: str | None = None
        self.log = log

    def feed(self, msg) -> None:
        """Queue a mido message (the port's callback does this)."""
        self._q.put(msg)

    def learn(self, key: str) -> None:
        """Bind the next control change received to ``key`` over its live-window slider's range."""
        self._learn = key

    def poll(self, runner) -> bool:
        changed = False
        while True:
            try:
                msg = self._q.get_nowait()
            except queue.Empty:
                return changed
            changed |= self.handle(runner, msg)

    def _learned(self, runner, msg) -> None:
        key, self._learn = self._learn, None
        from ..render.window import _soft_range
        owner, name, p = pr.target(runner.sketch, key, "midi learn")
        rng = _soft_range(p, owner.raw(name)) if p.kind in ("int", "float") else None
        self.cc[msg.control] = (msg.channel, Mapping(key, rng, (0.0, 127.0), where="midi learn").check(runner.sketch))
        self.log(f"midi learn: CC {msg.control} (channel {msg.channel}) -> {key}")

    def handle(self, runner, msg) -> bool:
        """Apply one mido message; those not mapped are ignored, bad values reported once."""
        t = msg.type
        if t == "control_change":
            if self._learn is not None:
                self._learned(runner, msg)
            entry, x, on = self.cc.get(msg.control), msg.value, True
            what = f"midi CC {msg.control}"
        elif t in ("note_on", "note_off"):
            entry = self.notes.get(msg.note)
            on = t == "note_on" and msg.velocity > 0
            x = msg.velocity if on else 0
            what = f"midi note {msg.note}"
        else:
            return False
        if entry is None:
            return False
        ch, mp = entry
        if ch is not None and msg.channel != ch:
            return False
        value = on if (mp.param is not None and mp.param.kind == "bool" and t != "control_change") else mp.value(x)
        try:
            return apply_value(runner, mp.key, value, f"{what} -> {mp.key}", rebuild=self.rebuild)
        except PresetError as e:
            self.report(str(e))
            return False

    def close(self) -> None:
        if self.port is not None:
            self.port.close()
            self.port = None


class MidiOut(Adapter):
    """Figures as control changes, sent after each frame when their value changed."""

    def __init__(self, port, controls: dict[int, tuple[str, str, int | None, tuple, int]],
                 log: Callable[[str], None] = _stderr):
        self.port = port
        self.controls = controls          # cc -> (swarm, figure, axis, (lo, hi), channel)
        self.report = Reporter(log)
        self.last: dict[int, int] = {}
        self._figs: dict[str, SwarmFigures] = {}

    def frame(self, runner, k: int) -> None:
        mido = _mido()
        stage = runner.sketch.stage
        want: dict[str, set] = {}
        for sw, fig, _, _, _ in self.controls.values():
            want.setdefault(sw, set()).add(fig)
        values = {}
        for sw, figs in want.items():
            s = stage.swarms.get(sw)
            if s is None:
                continue
            fc = self._figs.get(sw)
            if fc is None or fc.swarm is not s:
                sk = runner.sketch
                fc = self._figs[sw] = SwarmFigures(s, sk.stage.boundaries())
            values[sw] = fc.compute(sorted(figs))
        for cc, (sw, fig, axis, (lo, hi), ch) in self.controls.items():
            if sw not in values:
                continue
            v = values[sw][fig][axis or 0]
            t = (v - lo) / (hi - lo)
            out = int(round(127 * min(1.0, max(0.0, t)))) if t == t else 0
            if self.last.get(cc) != out:
                self.last[cc] = out
                try:
                    self.port.send(mido.Message("control_change", channel=ch, control=cc, value=out))
                except Exception as e:
                    self.report(f"midi out CC {cc}: {e}")

    def close(self) -> None:
        if self.port is not None and hasattr(self.port, "close"):
            self.port.close()


def parse_out(runner, table: Any, where: str) -> dict:
    """``[midi.out]`` to ``{cc: (swarm, figure, axis, (lo, hi), channel)}``, checked."""
    w = f"{where}: [midi.out]"
    if not isinstance(table, dict):
        raise PresetError(f"{w}: expected a table")
    out = {}
    stage = runner.sketch.stage
    for k, v in table.items():
        cc = _number(k, w, "control")
        sub = f"{w} {k}"
        if not isinstance(v, dict):
            raise PresetError(f"{sub}: expected {{ figure = \"swarm.figure\", range = [lo, hi] }}")
        for e in v:
            if e not in ("figure", "range", "channel"):
                raise PresetError(f"{sub}: unknown entry {e!r}; {pr.did_you_mean(e, ('figure', 'range', 'channel'))}")
        fig = v.get("figure")
        parts = fig.split(".") if isinstance(fig, str) else []
        if len(parts) not in (2, 3):
            raise PresetError(f"{sub}: figure = {fig!r} must be \"swarm.figure\" (or \"swarm.centroid.x\")")
        sw, name = parts[0], parts[1]
        if sw not in stage.swarms:
            raise PresetError(f"{sub}: no swarm {sw!r}; {pr.did_you_mean(sw, stage.swarms)}")
        scalar = [f for f in FIGURES if f not in SAMPLED]
        if name not in scalar:
            raise PresetError(f"{sub}: unknown figure {name!r}; {pr.did_you_mean(name, scalar)}")
        axis = None
        if len(parts) == 3 or WIDTH.get(name, 1) > 1:
            ax = parts[2] if len(parts) == 3 else None
            if WIDTH.get(name, 1) == 1 or ax not in AXES:
                raise PresetError(f"{sub}: figure = {fig!r}: " + (f"{name} is a vector: add .x, .y or .z"
                                  if WIDTH.get(name, 1) > 1 else f"{name} is one number: no component"))
            axis = AXES[ax]
        rng = v.get("range")
        if not (isinstance(rng, (list, tuple)) and len(rng) == 2 and all(isinstance(x, (int, float)) and
                not isinstance(x, bool) for x in rng)) or rng[0] == rng[1]:
            raise PresetError(f"{sub}: range = {rng!r} must be two different numbers [lo, hi] (sent as 0 and 127)")
        out[cc] = (sw, name, axis, (float(rng[0]), float(rng[1])), _channel(v, sub, 0))
    return out


def parse_in(runner, table: Any, where: str, kind: str) -> dict:
    """``[midi.cc]`` / ``[midi.note]`` to ``{number: (channel, Mapping)}``, checked."""
    w = f"{where}: [midi.{kind}]"
    if not isinstance(table, dict):
        raise PresetError(f"{w}: expected a table")
    out = {}
    for k, v in table.items():
        n = _number(k, w, "control" if kind == "cc" else "note")
        sub = f"{w} {k}"
        mp = Mapping.from_table(v, sub, in_range=(0.0, 127.0), extra=("channel",)).check(runner.sketch)
        out[n] = (_channel(v if isinstance(v, dict) else {}, sub, None), mp)
    return out


def configure(runner, table: Any, where: str, *, log: Callable[[str], None] = _stderr) -> list:
    """The adapters the ``[midi]`` table asks for (ports opened)."""
    w = f"{where}: [midi]"
    t = check_table(table, w, TABLE)
    virtual = t.get("virtual", False)
    if not isinstance(virtual, bool):
        raise PresetError(f"{w}: virtual = {virtual!r} must be true or false")
    cc = parse_in(runner, t["cc"], where, "cc") if "cc" in t else {}
    notes = parse_in(runner, t["note"], where, "note") if "note" in t else {}
    outs = parse_out(runner, t["out"], where) if "out" in t else {}
    adapters = []
    if cc or notes or "input" in t:
        if "input" not in t and not virtual:
            raise PresetError(f"{w}: [midi.cc]/[midi.note] need input = \"port name\" (or virtual = true)")
        mi = MidiIn(cc, notes, log=log)
        mi.port = _open("input", t.get("input"), virtual, w, callback=mi.feed)
        adapters.append(mi)
    if outs or "output" in t:
        if "output" not in t and not virtual:
            raise PresetError(f"{w}: [midi.out] needs output = \"port name\" (or virtual = true)")
        try:
            port = _open("output", t.get("output"), virtual, w)
        except BaseException:
            for a in adapters:
                a.close()
            raise
        adapters.append(MidiOut(port, outs, log=log))
    return adapters
