"""OSC out (figures, one bundle per frame) and OSC in (parameters), with python-osc.

Out (``--osc-out HOST:PORT`` or ``[osc.out]``): after each ``draw(frame)``, one bundle to
the target holding

* ``/isoflow/frame`` ``frame time`` (int, float: the frame's index and video time in s),
* ``/isoflow/<swarm>/<figure> values...`` for each selected swarm and figure
  (:mod:`isoflow.io.figures`: count, centroid x y z, spread, mean_speed, max_speed,
  kinetic_energy, births; density and pressure for fluids; a sample's positions and
  velocities as x y z x y z ...),
* the messages the sketch sent with ``self.osc.send(address, *values)`` during draw().

In ``isoflow render`` the bundle's timetag is the frame's video time counted from the
NTP epoch (a timetag's seconds *are* the video time; frame 0 is 0), so a synth can
follow offline; in ``isoflow run`` it is "immediately". A bundle over 60,000 bytes (a
large sample) is split into several with the same timetag.

::

    [osc.out]
    target = "127.0.0.1:57120"      # SuperCollider's sclang (--osc-out overrides)
    swarms = ["flock"]              # default: every swarm that moves
    figures = ["count", "centroid", "spread", "mean_speed"]   # default: see figures.DEFAULT
    sample = 16                     # also positions and velocities of 16 agents
    contact = 0.05                  # "contacts": within this of a wall (default: the agents' radius)

In (``--osc-in [HOST:]PORT`` or ``[osc.in]``): a background thread receives datagrams;
before each frame they are applied, in order of arrival:

* ``/isoflow/param/<key path> value...`` sets any parameter (``/isoflow/param/flock.flock.max_speed 2.5``;
  slashes work too: ``/isoflow/param/flock/flock/max_speed``) exactly as ``--set`` would:
  a string argument is parsed as ``--set`` text, numbers are validated as preset values,
  several arguments make a vector;
* an address of the ``[osc.in]`` table maps its first argument from ``from`` (default
  [0, 1], a TouchOSC fader) onto the parameter's ``range``::

      [osc.in]
      port = 9000                   # --osc-in overrides; host = "0.0.0.0" by default
      "/1/fader1" = { key = "flock.flock.max_speed", range = [0.5, 3.0] }
      "/1/rotary1" = { key = "shader.max_speed", range = [0.1, 2.0], from = [0, 127] }

A malformed packet, an unknown address or key, a wrong type or an out-of-range value is
reported once on stderr and changes nothing. Incoming timetags are not waited for.
"""
from __future__ import annotations

import errno
import queue
import socket
import struct
import threading
from typing import Any, Callable

from .. import presets as pr
from ..errors import IsoflowError, PresetError
from . import Adapter, Mapping, Reporter, _stderr, apply_value, check_table, host_port, sketch_osc
from .figures import DEFAULT, FIGURES, SAMPLED, SwarmFigures, default_figures

PARAM_PREFIX = "/isoflow/param/"
MAX_BUNDLE = 60_000
MAX_SAMPLE = 4000


def _require():
    try:
        import pythonosc  # noqa: F401
    except ImportError:
        raise IsoflowError("OSC needs python-osc: pip install python-osc (or pip install -e .)") from None


class OscOut(Adapter):
    """Sends each frame's figures to ``host:port`` as one OSC bundle (see the module docstring)."""

    def __init__(self, host: str, port: int, *, swarms: list[str] | None = None,
                 figures: list[str] | None = None, sample: int = 0, contact: float | None = None,
                 realtime: bool = False, log: Callable[[str], None] = _stderr):
        _require()
        self.host, self.port = host, port
        self.swarms, self.figures, self.sample = swarms, figures, int(sample)
        self.contact = contact
        self.realtime = realtime
        self.report = Reporter(log)
        fam, _, _, _, self._addr = socket.getaddrinfo(host, port, type=socket.SOCK_DGRAM)[0]
        self._sock = socket.socket(fam, socket.SOCK_DGRAM)
        self._sock.setblocking(False)     # never wait: a full send buffer drops the bundle (reported)
        self._figs: dict[str, SwarmFigures] = {}
        self.bundles = 0
        self.bytes = 0

    @classmethod
    def configure(cls, runner, flag: str | None, table: Any, where: str, *, realtime: bool = False,
                  log: Callable[[str], None] = _stderr) -> "OscOut":
        w = f"{where}: [osc.out]"
        t = check_table(table, w, ("target", "swarms", "figures", "sample", "contact")) if table is not None else {}
        target = flag if flag is not None else t.get("target")
        if target is None:
            raise PresetError(f"{w}: needs target = \"HOST:PORT\" (or give --osc-out HOST:PORT)")
        if not isinstance(target, (str, int)) or isinstance(target, bool):
            raise PresetError(f"{w}: target = {target!r} must be \"HOST:PORT\"")
        host, port = host_port(str(target), "--osc-out" if flag is not None else f"{w} target")
        stage = runner.sketch.stage
        swarms = t.get("swarms")
        if swarms is not None:
            if not (isinstance(swarms, (list, tuple)) and all(isinstance(s, str) for s in swarms)):
                raise PresetError(f"{w}: swarms = {swarms!r} must be a list of swarm names")
            for s in swarms:
                if s not in stage.swarms:
                    raise PresetError(f"{w}: swarms: no swarm {s!r}; {pr.did_you_mean(s, stage.swarms)}")
            swarms = list(swarms)
        figs = t.get("figures")
        if figs is not None:
            if not (isinstance(figs, (list, tuple)) and all(isinstance(f, str) for f in figs)):
                raise PresetError(f"{w}: figures = {figs!r} must be a list of figure names")
            for f in figs:
                if f not in FIGURES:
                    raise PresetError(f"{w}: figures: unknown figure {f!r}; {pr.did_you_mean(f, FIGURES)}")
            figs = list(figs)
        sample = t.get("sample", 0)
        if isinstance(sample, bool) or not isinstance(sample, int) or not 0 <= sample <= MAX_SAMPLE:
            raise PresetError(f"{w}: sample = {sample!r} must be an integer in [0, {MAX_SAMPLE}]")
        if figs is not None and any(f in SAMPLED for f in figs) and sample == 0:
            raise PresetError(f"{w}: figures positions/velocities need sample = N (agents to send)")
        contact = t.get("contact")
        if contact is not None and (isinstance(contact, bool) or not isinstance(contact, (int, float))
                                    or not 0 < contact < 1e6):
            raise PresetError(f"{w}: contact = {contact!r} must be a distance above 0")
        return cls(host, port, swarms=swarms, figures=figs, sample=sample, contact=contact, realtime=realtime,
                   log=log)

    # -- the hook ----------------------------------------------------------------------
    def poll(self, runner) -> bool:
        sketch_osc(runner.sketch).enabled = True
        return False

    def messages(self, runner, k: int) -> list:
        """The OSC messages of frame ``k`` (built, not sent)."""
        from pythonosc.osc_message_builder import OscMessageBuilder
        sk = runner.sketch
        out = [_msg(OscMessageBuilder, "/isoflow/frame", (int(k), float(k / sk.render.fps)))]
        stage = sk.stage
        names = self.swarms if self.swarms is not None else [n for n, s in stage.swarms.items() if not s.static]
        for name in names:
            s = stage.swarms.get(name)
            if s is None:
                continue        # gone after a rebuild in the live window
            fc = self._figs.get(name)
            if fc is None or fc.swarm is not s:
                fc = self._figs[name] = SwarmFigures(s, sk.stage.boundaries(), self.contact)
            want = self.figures if self.figures is not None else list(default_figures(s))
            if self.sample and self.figures is None:
                want = want + list(SAMPLED)
            for fig, vals in fc.compute(want).items():
                out.append(_msg(OscMessageBuilder, f"/isoflow/{name}/{fig}", vals))
            if self.sample and any(f in SAMPLED for f in want):
                smp = fc.sample(self.sample)
                for fig in SAMPLED:
                    if fig in want:
                        out.append(_msg(OscMessageBuilder, f"/isoflow/{name}/{fig}",
                                        [float(x) for x in smp[fig].reshape(-1)]))
        for addr, vals in sketch_osc(sk).drain():
            out.append(_msg(OscMessageBuilder, addr, vals))
        return out

    def frame(self, runner, k: int) -> None:
        from pythonosc.osc_bundle_builder import IMMEDIATELY, OscBundleBuilder
        msgs = self.messages(runner, k)
        # the timetag: 1 ("immediately"), or the video time exactly in NTP's 32.32 fixed point
        tag = struct.pack(">Q", 1 if self.realtime else round(k / runner.sketch.render.fps * 2 ** 32))
        bundles, cur, size = [], [], 16
        for m in msgs:
            if cur and size + 4 + m.size > MAX_BUNDLE:
                bundles.append(cur)
                cur, size = [], 16
            cur.append(m)
            size += 4 + m.size
        bundles.append(cur)
        for group in bundles:
            b = OscBundleBuilder(IMMEDIATELY)
            for m in group:
                b.add_content(m)
            dgram = b.build().dgram
            dgram = dgram[:8] + tag + dgram[16:]
            try:
                self._sock.sendto(dgram, self._addr)
            except OSError as e:
                self.report(f"osc out to {self.host}:{self.port}: {e.strerror or e}")
                return
            self.bundles += 1
            self.bytes += len(dgram)

    def close(self) -> None:
        self._sock.close()


def _msg(builder_cls, address: str, values) -> Any:
    b = builder_cls(address)
    for v in values:
        b.add_arg(v)
    return b.build()


class OscIn(Adapter):
    """Receives OSC on ``host:port`` in a background thread; :meth:`poll` applies it."""

    def __init__(self, port: int, host: str = "0.0.0.0", mappings: dict[str, Mapping] | None = None,
                 log: Callable[[str], None] = _stderr, what: str = "--osc-in"):
        _require()
        self.host, self.port = host, int(port)
        self.mappings = dict(mappings or {})
        self.report = Reporter(log)
        self.rebuild = None          # the live window's set_param (sketch params that need setup())
        self.applied: list[tuple[str, Any]] = []      # (key, value) set, in order (tests read it)
        self._q: queue.SimpleQueue = queue.SimpleQueue()
        self._sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            self._sock.bind((host, self.port))
        except OSError as e:
            self._sock.close()
            if e.errno == errno.EADDRINUSE:
                raise IsoflowError(f"{what} {host}:{self.port}: UDP port {self.port} is already in use "
                                   f"(another program, or another isoflow, listens there); pick another port") from None
            raise IsoflowError(f"{what} {host}:{self.port}: cannot listen there: {e.strerror or e}") from None
        self.port = self._sock.getsockname()[1]
        self._sock.settimeout(0.1)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._serve, name=f"isoflow-osc-in-{self.port}", daemon=True)
        self._thread.start()

    @classmethod
    def configure(cls, runner, flag: str | None, table: Any, where: str, *,
                  log: Callable[[str], None] = _stderr) -> "OscIn":
        w = f"{where}: [osc.in]"
        t = table if table is not None else {}
        if not isinstance(t, dict):
            raise PresetError(f"{w}: expected a table, not {t!r}")
        maps = {}
        for k, v in t.items():
            if k in ("port", "host"):
                continue
            if not k.startswith("/"):
                raise PresetError(f"{w}: unknown key {k!r}; expected port, host or an OSC address "
                                  f"(\"/1/fader1\" = {{ key = ..., range = [lo, hi] }})")
            if k.startswith(PARAM_PREFIX):
                raise PresetError(f"{w}: {k!r}: addresses under {PARAM_PREFIX} set parameters directly; "
                                  f"map another address")
            maps[k] = Mapping.from_table(v, f"{w} {k!r}").check(runner.sketch)
        host = t.get("host", "0.0.0.0")
        if not isinstance(host, str):
            raise PresetError(f"{w}: host = {host!r} must be a string")
        if flag is not None:
            host, port = host_port(str(flag), "--osc-in", default_host=host, listen=True)
            what = "--osc-in"
        else:
            port = t.get("port")
            if isinstance(port, bool) or not isinstance(port, int) or not 0 < port < 65536:
                raise PresetError(f"{w}: port = {port!r} must be an integer in 1..65535 (or give --osc-in PORT)")
            what = f"{w} port"
        return cls(port, host, maps, log=log, what=what)

    def _serve(self) -> None:
        while not self._stop.is_set():
            try:
                data, addr = self._sock.recvfrom(65536)
            except socket.timeout:
                continue
            except OSError:
                return
            self._q.put((data, addr))

    # -- the hook ----------------------------------------------------------------------
    def poll(self, runner) -> bool:
        from pythonosc.osc_packet import OscPacket, ParseError
        changed = False
        while True:
            try:
                data, addr = self._q.get_nowait()
            except queue.Empty:
                return changed
            try:
                msgs = [tm.message for tm in OscPacket(data).messages]
            except (ParseError, Exception):
                self.report(f"osc in: a packet from {addr[0]} is not OSC ({len(data)} bytes)")
                continue
            for m in msgs:
                changed |= self.handle(runner, m.address, list(m.params))

    def handle(self, runner, address: str, args: list) -> bool:
        """Apply one message; a bad one is reported once and changes nothing."""
        src = f"osc in {address}"
        try:
            if address.startswith(PARAM_PREFIX):
                key = address[len(PARAM_PREFIX):].strip("/").replace("/", ".")
                if not args:
                    raise PresetError(f"{src}: no value (send one argument, or one per vector component)")
                if len(args) == 1:
                    value, text = args[0], isinstance(args[0], str)
                else:
                    value, text = tuple(args), False
                ok = apply_value(runner, key, value, src, text=text, rebuild=self.rebuild)
            elif address in self.mappings:
                mp = self.mappings[address]
                if not args or isinstance(args[0], (str, bytes, bool)) or not isinstance(args[0], (int, float)):
                    raise PresetError(f"{src}: expected a number as the first argument, got "
                                      f"{args[0] if args else 'nothing'!r}")
                key, value = mp.key, mp.value(args[0])
                ok = apply_value(runner, key, value, src, rebuild=self.rebuild)
            else:
                known = [PARAM_PREFIX + "<key path>"] + sorted(self.mappings)
                raise PresetError(f"{src}: unknown address; expected {', '.join(known[:8])}")
        except PresetError as e:
            self.report(str(e))
            return False
        self.applied.append((key, runner.live.get(key, value)))
        return ok

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=1.0)
        self._sock.close()
