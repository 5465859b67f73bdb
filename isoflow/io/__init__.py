"""isoflow talking to other tools: OSC and MIDI in and out, audio-reactive parameters.

Each adapter lives in its own module and works at the edge of the frame loop, as a
hook of :class:`~isoflow.runner.Runner` (``runner.hooks``):

* ``poll(runner)`` runs before each ``draw(frame)``: it applies what arrived since the
  last frame (OSC and MIDI messages are collected by background threads; the
  simulation never waits on a socket);
* ``frame(runner, k)`` runs after ``draw(k)``: it sends the frame's figures.

=================  =====================================  ==========================
module             what                                   preset table / flag
=================  =====================================  ==========================
:mod:`.osc`        figures out per frame, parameters in   ``[osc.out]`` ``--osc-out``,
                                                          ``[osc.in]`` ``--osc-in``
:mod:`.midi`       CC and notes to parameters, figures    ``[midi]``
                   out as CC
:mod:`.audio`      a track's RMS, bands and onsets to     ``[audio]`` ``--audio``
                   parameters; the track muxed into MP4
=================  =====================================  ==========================

Every value an adapter sets goes through :func:`isoflow.presets.set_value`: it is
validated exactly like a preset value; a bad one changes nothing and is reported once
(:class:`Reporter`). Mapped inputs (a fader, a CC, an audio band) are mapped from
their input range onto a ``range = [lo, hi]`` of the parameter (:class:`Mapping`),
whose ends are checked as preset values when the adapter starts.
"""
from __future__ import annotations

import math
import numbers
import re
import socket
import sys
from typing import Any, Callable

from .. import presets as pr
from ..errors import IsoflowError, ParamError, PresetError

#: keys that a running render or window cannot change (its size, its time base, its length)
FIXED = ("render.width", "render.height", "render.fps", "render.frames", "render.seconds", "render.backend")


_NUMBER = re.compile(r"[-+]?(?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?")


def _stderr(msg: str) -> None:
    print(f"isoflow: {msg}", file=sys.stderr, flush=True)


class Reporter:
    """Says each kind of problem once: messages that differ only in their numbers count as one
    (a fader sending 100 out-of-range values a second is one line)."""

    def __init__(self, log: Callable[[str], None] = _stderr):
        self.log = log
        self.seen: set[str] = set()
        self.problems: list[str] = []      # every problem, in order (tests read it)

    def __call__(self, msg: str) -> None:
        self.problems.append(msg)
        kind = _NUMBER.sub("#", msg)
        if kind not in self.seen:
            self.seen.add(kind)
            self.log(f"{msg} (ignored; said once)")


def apply_value(runner, key: str, value: Any, source: str, *, text: bool = False,
                rebuild: Callable | None = None) -> bool:
    """Set ``key`` to ``value`` on ``runner``'s sketch as a preset value would be set.

    Returns True if the value changed. Raises :class:`PresetError` (naming ``source``) for
    an unknown key, a bad value, a key fixed while running (:data:`FIXED`) or a sketch
    parameter that only ``setup()`` reads (those need ``rebuild``: the live window's
    ``set_param``, which runs setup() again)."""
    sk = runner.sketch
    owner, name, p = pr.target(sk, key, source)
    if key in FIXED:
        raise PresetError(f"{source}: {key} is fixed once the render or window has started")
    if owner is sk and not sk.linked(name):
        if rebuild is None:
            raise PresetError(f"{source}: {key} is a sketch parameter that only setup() reads; "
                              f"set it with --set or a preset (or from the live window)")
        v = pr.check_value(sk, key, value, source, text=text)
        try:
            return rebuild(key, v) != "same"
        except ParamError as e:
            raise PresetError(f"{source}: {e}") from None
    old = owner.raw(name)
    pr.set_value(sk, key, value, source, text=text)
    new = owner.raw(name)
    runner.live[key] = new        # survives a rebuild in the live window; saved by `P`
    return new != old


def _num(v: Any) -> bool:
    return isinstance(v, numbers.Real) and not isinstance(v, bool)


class Mapping:
    """An input in ``[in_lo, in_hi]`` (clipped) onto parameter ``key``'s ``range``.

    Numbers interpolate (integers round); a bool is on above the middle; a string with
    choices picks the choice by position. Without a range the input value is used as is.
    ``smoothing`` in [0, 1): each new value is ``s * previous + (1 - s) * input``.
    """

    def __init__(self, key: str, range_: tuple | None = None, in_range: tuple = (0.0, 1.0),
                 smoothing: float = 0.0, where: str = ""):
        self.key, self.range, self.in_range, self.smoothing = key, range_, in_range, smoothing
        self.where = where
        self.param = None
        self._y: float | None = None

    @classmethod
    def from_table(cls, table: Any, where: str, in_range: tuple = (0.0, 1.0), extra: tuple = ()) -> "Mapping":
        """From ``{key = "a.b.c", range = [lo, hi], from = [a, b], smoothing = s}`` (``where``:
        ``file: [table] name`` for messages); ``extra`` names further keys the caller reads."""
        if isinstance(table, str):
            table = {"key": table}
        if not isinstance(table, dict):
            raise PresetError(f"{where}: expected a table like {{ key = \"swarm.behavior.param\", "
                              f"range = [lo, hi] }}, not {table!r}")
        allowed = ("key", "range", "from", "smoothing") + tuple(extra)
        for k in table:
            if k not in allowed:
                raise PresetError(f"{where}: unknown entry {k!r}; {pr.did_you_mean(k, allowed)}")
        key = table.get("key")
        if not isinstance(key, str) or not key:
            raise PresetError(f"{where}: needs key = \"<key path>\" (see `isoflow params SKETCH`)")

        def pair(name, default):
            v = table.get(name, default)
            if v is None:
                return None
            if not (isinstance(v, (list, tuple)) and len(v) == 2 and all(_num(x) for x in v)):
                raise PresetError(f"{where}: {name} = {v!r} must be two numbers [lo, hi]")
            return (float(v[0]), float(v[1])) if name == "from" else tuple(v)

        rng = pair("range", None)
        inr = pair("from", in_range)
        if inr[0] == inr[1]:
            raise PresetError(f"{where}: from = {list(inr)} is empty (its ends are equal)")
        s = table.get("smoothing", 0.0)
        if not _num(s) or not 0.0 <= s < 1.0:
            raise PresetError(f"{where}: smoothing = {s!r} must be a number in [0, 1)")
        return cls(key, rng, inr, float(s), where)

    def check(self, sketch) -> "Mapping":
        """Check the key and the range's ends against the built sketch, as preset values."""
        owner, name, p = pr.target(sketch, self.key, self.where)
        if self.key in FIXED:
            raise PresetError(f"{self.where}: {self.key} is fixed once the render or window has started")
        if self.range is not None:
            if p.kind in ("float", "int"):
                lo, hi = self.range
                if p.kind == "int":
                    lo, hi = (int(x) if float(x).is_integer() else x for x in (lo, hi))
                self.range = (pr.check_value(sketch, self.key, lo, self.where),
                              pr.check_value(sketch, self.key, hi, self.where))
            elif p.kind == "bool" or (p.kind == "str" and p.choices):
                raise PresetError(f"{self.where}: {self.key} is {p.describe()}: give no range "
                                  f"(the input's lower half is the first choice, the upper the last)")
            else:
                raise PresetError(f"{self.where}: {self.key} is {p.describe()}: a range maps numbers only")
        self.param = p
        return self

    def value(self, x: float) -> Any:
        """The parameter value for input ``x`` (smoothed)."""
        p = self.param
        a, b = self.in_range
        t = (float(x) - a) / (b - a)
        t = min(1.0, max(0.0, t)) if math.isfinite(t) else 0.0
        if self.smoothing and self._y is not None:
            t = self.smoothing * self._y + (1.0 - self.smoothing) * t
        self._y = t
        if p is not None and p.kind == "bool":
            return t >= 0.5
        if p is not None and p.kind == "str" and p.choices:
            return p.choices[min(len(p.choices) - 1, int(t * len(p.choices)))]
        if self.range is None:
            return x
        lo, hi = self.range
        v = lo + t * (hi - lo)
        if p is not None and p.kind == "int":
            return int(round(v))
        return v


def check_table(table: Any, where: str, allowed: tuple) -> dict:
    """A preset table's keys must be among ``allowed`` (messages name the file and table)."""
    if not isinstance(table, dict):
        raise PresetError(f"{where}: expected a table, not {table!r}")
    for k in table:
        if k not in allowed:
            raise PresetError(f"{where}: unknown key {k!r}; {pr.did_you_mean(k, allowed)}")
    return table


def host_port(text: str, what: str, default_host: str = "127.0.0.1", listen: bool = False) -> tuple[str, int]:
    """``HOST:PORT`` or ``PORT`` to ``(host, port)``; a clear error otherwise (``listen``: port 0,
    any free port, is allowed)."""
    t = str(text).strip()
    host, sep, port = t.rpartition(":")
    if not sep:
        host, port = default_host, t
    host = host.strip("[]") or default_host
    try:
        p = int(port)
    except ValueError:
        raise IsoflowError(f"{what} {text!r}: expected HOST:PORT or PORT (e.g. 127.0.0.1:57120)") from None
    if not (0 if listen else 1) <= p < 65536:
        raise IsoflowError(f"{what} {text!r}: port {p} is not in 1..65535")
    try:
        socket.getaddrinfo(host, p, type=socket.SOCK_DGRAM)
    except socket.gaierror as e:
        raise IsoflowError(f"{what} {text!r}: unknown host {host!r} ({e.strerror})") from None
    return host, p


class SketchOsc:
    """``self.osc`` in a sketch: ``self.osc.send("/my/address", 1.0, 2)`` adds a message to
    this frame's OSC bundle (sent after ``draw()``; nothing happens without an OSC target)."""

    TYPES = (bool, int, float, str, bytes)

    def __init__(self):
        self.enabled = False
        self.pending: list[tuple[str, tuple]] = []

    def send(self, address: str, *values: Any) -> None:
        if not isinstance(address, str) or not address.startswith("/"):
            raise ParamError(f"osc.send({address!r}, ...): an OSC address is a string starting with '/'")
        vals = []
        for v in values:
            if hasattr(v, "item") and getattr(v, "ndim", 1) == 0:     # numpy scalars
                v = v.item()
            if not isinstance(v, self.TYPES):
                raise ParamError(f"osc.send({address!r}, ...): {v!r} is a {type(v).__name__}; "
                                 f"OSC carries int, float, str, bool or bytes")
            vals.append(v)
        if self.enabled:
            self.pending.append((address, tuple(vals)))

    def drain(self) -> list[tuple[str, tuple]]:
        out, self.pending = self.pending, []
        return out


def sketch_osc(sketch) -> SketchOsc:
    """The sketch's ``self.osc`` (made on first use)."""
    o = getattr(sketch, "osc", None)
    if not isinstance(o, SketchOsc):
        o = SketchOsc()
        sketch.osc = o
    return o


class Adapter:
    """Base of the adapters: a hook of the runner's frame loop (see the module docstring)."""

    rebuild = None       # the live window's set_param, for sketch parameters that need setup()

    def poll(self, runner) -> bool:
        return False

    def frame(self, runner, k: int) -> None:
        pass

    def close(self) -> None:
        pass


class Adapters:
    """The adapters attached to one runner; ``close()`` stops their threads and ports."""

    def __init__(self, runner):
        self.runner = runner
        self.items: list = []

    def add(self, adapter):
        self.items.append(adapter)
        self.runner.hooks.append(adapter)
        return adapter

    def finish(self, result) -> None:
        """After a render: let each adapter finish the file (the audio track is muxed in)."""
        for a in self.items:
            fn = getattr(a, "finish", None)
            if fn is not None:
                fn(result)

    def close(self) -> None:
        for a in reversed(self.items):
            try:
                self.runner.hooks.remove(a)
            except ValueError:
                pass
            try:
                a.close()
            except Exception:
                pass
        self.items = []

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
        return False


def attach(runner, *, osc_out: str | None = None, osc_in: str | None = None, audio: str | None = None,
           realtime: bool = False, track_length: bool = True, log: Callable[[str], None] = _stderr) -> Adapters:
    """Attach the adapters that flags (``--osc-out``, ``--osc-in``, ``--audio``) and the preset's
    ``[osc]``, ``[midi]`` and ``[audio]`` tables ask for. ``realtime``: the live window
    (OSC timetags 'immediately') rather than a render (timetags = video time). ``track_length``:
    a render lasts the audio track (no --frames or --seconds was given)."""
    io = runner.preset.io if runner.preset is not None else {}
    where = str(runner.preset.path) if runner.preset is not None else ""
    out = Adapters(runner)
    try:
        osc = io.get("osc")
        if osc is not None:
            check_table(osc, f"{where}: [osc]", ("out", "in"))
        if osc_out is not None or (osc and "out" in osc):
            from .osc import OscOut
            out.add(OscOut.configure(runner, osc_out, (osc or {}).get("out"), where, realtime=realtime, log=log))
        if osc_in is not None or (osc and "in" in osc):
            from .osc import OscIn
            out.add(OscIn.configure(runner, osc_in, (osc or {}).get("in"), where, log=log))
        if "midi" in io:
            from .midi import configure
            for a in configure(runner, io["midi"], where, log=log):
                out.add(a)
        if audio is not None or "audio" in io:
            from .audio import AudioIn
            out.add(AudioIn.configure(runner, audio, io.get("audio"), where, realtime=realtime,
                                      track_length=track_length, log=log))
    except BaseException:
        out.close()
        raise
    return out
