"""Preset files: TOML (read with ``tomllib``), one file per preset, under ``presets/``.

A preset names its sketch and sets parameter values by key path. Top-level
keys (before any table) are the sketch's own parameters; tables hold the rest::

    sketch = "two_drops"            # a sketch by name (never a path: a preset runs no file)
    description = "Standard pressure: the drops splash (ISO report figure 5)."
    stiffness = 0.1013              # a sketch Param

    [render]                        # render.*: size, fps, length, shader, ...
    width = 640
    shader = "velocity"

    [camera]
    position = [3.0, 2.0, 6.0]

    [sim]                           # sim.*: integrator, time step, speed
    speed = 3.0

    [shader]                        # the current shader's uniforms
    vmax = 0.5

    [fluid.fluid]                   # <swarm>.<behavior>: a behavior's Params
    viscosity = 1.5

The tables ``[osc]``, ``[midi]`` and ``[audio]`` (:data:`IO_TABLES`) are not parameters: they
are kept whole in :attr:`Preset.io` for the adapters of :mod:`isoflow.io`, which check them.

Precedence: ``--set key=value`` over the preset file over the sketch's
``defaults`` over each Param's default. Every value is validated; an unknown
key names the file, the key path and the closest valid names; a wrong type or
an out-of-range value names the key, the value and what is valid. A preset is
data: it never runs code.
"""
from __future__ import annotations

import difflib
import os
import re
import tempfile
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Iterable

from .errors import ParamError, PresetError, UsageError
from .params import Param, close_names, did_you_mean

META = ("sketch", "description")
NAMESPACES = ("render", "camera", "sim", "shader")
#: tables read by the adapters of :mod:`isoflow.io` (OSC, MIDI, audio), kept whole in ``Preset.io``
IO_TABLES = ("osc", "midi", "audio")


@dataclass
class Preset:
    """A parsed preset: flat key paths to values, with where they came from."""

    path: Path | None
    sketch: str | None = None
    description: str = ""
    values: dict[str, Any] = field(default_factory=dict)
    io: dict[str, Any] = field(default_factory=dict)     # the IO_TABLES, unflattened

    @property
    def name(self) -> str:
        return self.path.stem if self.path else ""


def _flatten(d: dict, prefix: str, out: dict, where: str) -> None:
    for k, v in d.items():
        key = f"{prefix}.{k}" if prefix else str(k)
        if isinstance(v, dict):
            if not v:
                raise PresetError(f"{where}: table [{key}] is empty")
            _flatten(v, key, out, where)
        else:
            if isinstance(v, list):
                v = tuple(v)
            out[key] = v


def load(path: str | os.PathLike) -> Preset:
    """Read and flatten a preset file (syntax errors name the file and line)."""
    p = Path(path)
    if not p.is_file():
        raise PresetError(f"{p}: no such preset file")
    try:
        with p.open("rb") as fh:
            data = tomllib.load(fh)
    except tomllib.TOMLDecodeError as e:
        m = re.search(r"\(at line (\d+), column (\d+)\)", str(e))
        where = f"{p}, line {m.group(1)}" if m else str(p)
        raise PresetError(f"{where}: not valid TOML: {e}") from None
    except OSError as e:
        raise PresetError(f"{p}: cannot be read: {e.strerror or e}") from None
    except UnicodeDecodeError:
        raise PresetError(f"{p}: not a text file (TOML must be UTF-8)") from None
    io = {k: data.pop(k) for k in IO_TABLES if isinstance(data.get(k), dict)}
    flat: dict[str, Any] = {}
    _flatten(data, "", flat, str(p))
    sketch = flat.pop("sketch", None)
    if sketch is not None and not isinstance(sketch, str):
        raise PresetError(f"{p}: sketch = {sketch!r} must be a string (a sketch name)")
    desc = flat.pop("description", "")
    if not isinstance(desc, str):
        raise PresetError(f"{p}: description must be a string")
    return Preset(p, sketch, desc, flat, io)


def parse_sets(items: Iterable[str]) -> dict[str, str]:
    """``["a.b=1", ...]`` to ``{"a.b": "1"}`` (values stay text: the target Param parses them)."""
    out = {}
    for item in items or ():
        if "=" not in item:
            raise UsageError(f"--set {item!r}: expected key=value (e.g. --set render.shader=velocity)")
        k, v = item.split("=", 1)
        k = k.strip()
        if not k:
            raise UsageError(f"--set {item!r}: the key is empty")
        out[k] = v
    return out


class Source:
    """Values from one place (a preset file, --set, a sketch's defaults), applied in order.

    ``strict=False`` (the live window's own changes): keys that no longer name a
    parameter, or values no longer valid (after the sketch file changed), are skipped
    instead of failing.
    """

    def __init__(self, name: str, values: dict[str, Any], text: bool = False, strict: bool = True):
        self.name = name          # for messages: the file path, "--set", ...
        self.values = dict(values)
        self.text = text          # values are command-line text to parse
        self.strict = strict
        self.used: set[str] = set()


def targets(sketch, phase: str, short: bool = False) -> dict[str, tuple[Any, str, Param]]:
    """Every settable key path of ``sketch`` for ``phase`` ('before' or 'after' setup); with
    ``short``, also the ``<swarm>.<param>`` forms of :func:`short_keys`."""
    out: dict[str, tuple[Any, str, Param]] = {}
    if phase == "before":
        for name, p in type(sketch).params().items():
            out[name] = (sketch, name, p)
        return out
    for ns, owner in (("render", sketch.render), ("camera", sketch.camera), ("sim", sketch.stage.sim)):
        for name, p in owner.params().items():
            out[f"{ns}.{name}"] = (owner, name, p)
    shader = shader_uniforms(sketch)
    if shader is not None:
        for name, p in shader.params().items():
            out[f"shader.{name}"] = (shader, name, p)
    for s in sketch.stage.swarms.values():
        for b in s.behaviors:
            for name, p in b.params().items():
                out[f"{s.name}.{b.name}.{name}"] = (b, name, p)
    if short:
        for key, full in short_keys(sketch)[0].items():
            out.setdefault(key, out[full])
    return out


def short_keys(sketch) -> tuple[dict[str, str], dict[str, list[str]]]:
    """``<swarm>.<param>`` for each Param that exactly one behavior of the swarm declares, so
    that ``fluid.viscosity`` (or ``[fluid]`` with ``viscosity = ...`` in a preset) is
    ``fluid.fluid.viscosity``: (short key -> full key, short key -> the full keys when several
    behaviors declare it). The full key stays the one ``isoflow params`` and saved presets write;
    a short key that names a table (``render``, ``camera``, ...) or a swarm's behavior is not made."""
    found: dict[str, list[str]] = {}
    for s in sketch.stage.swarms.values():
        names = set(s.behaviors.names())
        for b in s.behaviors:
            for name in b.params():
                if name not in names:
                    found.setdefault(f"{s.name}.{name}", []).append(f"{s.name}.{b.name}.{name}")
    reserved = {"render", "camera", "sim", "shader"}
    unique = {k: v[0] for k, v in found.items() if len(v) == 1 and k.split(".", 1)[0] not in reserved}
    return unique, {k: v for k, v in found.items() if len(v) > 1}


def _unknown_key(sketch, key: str, source: str, valid) -> PresetError:
    """The error for a key no parameter has: the closest keys, or the full keys of an ambiguous short one."""
    several = short_keys(sketch)[1].get(key)
    if several:
        return PresetError(f"{source}: {key!r} is a parameter of several behaviors of swarm "
                           f"{key.split('.', 1)[0]!r}; write one of {', '.join(repr(k) for k in several)}")
    return PresetError(f"{source}: unknown key {key!r}; {did_you_mean(key, valid)}")


def shader_uniforms(sketch):
    """The uniform values of the sketch's current shader (a Parametrized)."""
    return sketch.shader_values(sketch.render.shader)


def all_keys(sketch) -> list[str]:
    return sorted(set(targets(sketch, "before")) | set(targets(sketch, "after")))


def _early_owners(sketch) -> dict:
    return {"render": sketch.render, "camera": sketch.camera, "sim": sketch.stage.sim}


def _early_keys(sketch) -> list[str]:
    return [f"{ns}.{k}" for ns, owner in _early_owners(sketch).items() for k in owner.params()]


def apply(sketch, sources: list[Source], phase: str) -> None:
    """Apply every source's values that belong to ``phase``, lowest precedence first.

    After setup, each source's ``shader.*`` keys go to the shader selected once that
    source's own ``render.shader`` (if any) is applied: a preset that switches the shader
    sets the new shader's uniforms.
    """
    for src in sources:
        if phase == "before":
            tg = targets(sketch, "before")
            keys = [k for k in src.values if "." not in k]
            for key in keys:
                if key not in tg:
                    if not src.strict:
                        continue
                    # a sketch parameter's close name, or a table key it looks like (fps: render.fps)
                    close = [c for c in close_names(key, tg) if "." not in c]
                    close += [k for k in _early_keys(sketch)
                              if difflib.SequenceMatcher(None, key, k.split(".", 1)[1]).ratio() >= 0.8]
                    hint = ("did you mean " + " or ".join(repr(c) for c in close[:3]) + "?") if close \
                        else did_you_mean(key, tg)
                    raise PresetError(f"{src.name}: unknown sketch parameter {key!r} of "
                                      f"{type(sketch).__name__}; {hint}")
                _apply_one(src, key, tg[key])
            continue
        keys = [k for k in src.values if "." in k]
        tg = targets(sketch, "after", short=True)
        for key in [k for k in keys if not k.startswith("shader.")]:
            if key in tg:
                _apply_one(src, key, tg[key])
        tg = targets(sketch, "after")     # the shader may have changed
        for key in [k for k in keys if k.startswith("shader.")]:
            if key in tg:
                _apply_one(src, key, tg[key])


def _apply_one(src: Source, key: str, target) -> None:
    owner, name, p = target
    raw = src.values[key]
    try:
        value = p.parse(raw, key) if src.text else p.validate(raw, key)
        owner.set_param(name, value)
    except ParamError as e:
        if not src.strict:
            return
        raise PresetError(f"{src.name}: {e}") from None
    src.used.add(key)


def target(sketch, key: str, source: str):
    """``(owner, name, Param)`` of key path ``key`` of a built sketch; an unknown key raises
    :class:`PresetError` naming ``source`` and the closest valid keys."""
    tg = {**targets(sketch, "before"), **targets(sketch, "after")}
    if key not in tg:
        short = targets(sketch, "after", short=True)
        if key not in short:
            raise _unknown_key(sketch, key, source, tg)
        return short[key]
    return tg[key]


def check_value(sketch, key: str, value: Any, source: str, text: bool = False) -> Any:
    """The value ``key`` would get from a preset (``text``: from ``--set``), validated, not set."""
    owner, name, p = target(sketch, key, source)
    try:
        return p.parse(value, key) if text else p.validate(value, key)
    except ParamError as e:
        raise PresetError(f"{source}: {e}") from None


def set_value(sketch, key: str, value: Any, source: str, text: bool = False) -> None:
    """Validate and set one key path of a built sketch exactly as a preset value (``text``:
    as ``--set`` text); a bad key or value raises :class:`PresetError` naming ``source``."""
    _apply_one(Source(source, {key: value}, text=text), key, target(sketch, key, source))


def check_known_early(sketch, sources: list[Source]) -> None:
    """Before setup(): reject unknown or invalid render/camera/sim keys and unknown shaders
    at once (behaviors' and shaders' parameters exist only after setup)."""
    owners = _early_owners(sketch)
    for src in sources:
        if not src.strict:
            continue
        for key, raw in src.values.items():
            ns, _, rest = key.partition(".")
            if ns in owners:
                decl = owners[ns].params()
                if rest not in decl:
                    valid = [f"{ns}.{k}" for k in decl]
                    raise PresetError(f"{src.name}: unknown key {key!r}; {did_you_mean(key, valid)}")
                p = decl[rest]
                try:
                    value = p.parse(raw, key) if src.text else p.validate(raw, key)
                except ParamError as e:
                    raise PresetError(f"{src.name}: {e}") from None
                if key == "render.shader":
                    from .errors import RenderError
                    try:
                        sketch.render.shader_for(value)
                    except RenderError as e:
                        raise PresetError(f"{src.name}: render.shader: {e}") from None


def check_all_used(sketch, sources: list[Source]) -> None:
    """After setup(): every key of every source must have found its parameter."""
    valid = all_keys(sketch)
    for src in sources:
        if not src.strict:
            continue
        for key in src.values:
            if key not in src.used:
                raise _unknown_key(sketch, key, src.name, valid)


def current_values(sketch) -> dict[str, Any]:
    """Every settable key path of a built sketch with its current value (``shader.*``:
    the uniforms of the current shader, ``render.shader``)."""
    out: dict[str, Any] = {}
    for phase in ("before", "after"):
        for key, (owner, name, p) in targets(sketch, phase).items():
            out[key] = owner.raw(name)
    return out


# -- saving ---------------------------------------------------------------------
def snapshot(sketch, sketch_ref: str, description: str = "", baseline: dict | None = None) -> dict:
    """The sketch's current parameters as a preset dict.

    Every sketch Param is written; every other value only where it differs from
    ``baseline`` (what setup() and the sketch's ``defaults`` give, see
    :func:`current_values`; without one, each Param's default), so that loading the
    preset gives the same parameters. A behavior parameter linked to a sketch
    parameter (and equal to it) is left to the link.
    """
    data: dict[str, Any] = {"sketch": sketch_ref}
    if description:
        data["description"] = description
    for name, p in type(sketch).params().items():
        data[name] = _toml_value(sketch.raw(name))
    linked = set()
    for sname in type(sketch).params():
        for beh, pname in sketch.linked(sname):
            if beh.raw(pname) == sketch.raw(sname):
                linked.add((id(beh), pname))
    same_shader = baseline is not None and baseline.get("render.shader") == sketch.render.shader
    for key, (owner, name, p) in sorted(targets(sketch, "after").items()):
        if (id(owner), name) in linked:
            continue
        v = owner.raw(name)
        if baseline is not None and key in baseline and (same_shader or not key.startswith("shader.")):
            ref = baseline[key]
        else:
            ref = p.default
        if v == ref:
            continue
        node = data
        parts = key.split(".")
        for part in parts[:-1]:
            node = node.setdefault(part, {})
        node[parts[-1]] = _toml_value(v)
    return data


def _toml_value(v):
    return list(v) if isinstance(v, tuple) else v


def new_preset_path(sketch_name: str, folder: str | os.PathLike = "presets") -> Path:
    """``<folder>/<sketch>_<YYYYmmdd-HHMMSS>.toml``, with ``_2``, ``_3``, ... if that is taken."""
    import time
    folder = Path(folder)
    stamp = time.strftime("%Y%m%d-%H%M%S")
    p = folder / f"{sketch_name}_{stamp}.toml"
    k = 2
    while p.exists():
        p = folder / f"{sketch_name}_{stamp}_{k}.toml"
        k += 1
    return p


def save(data: dict, path: str | os.PathLike, overwrite: bool = False) -> Path:
    """Write a preset atomically (temp file + rename); refuse to overwrite unless asked."""
    import tomli_w
    p = Path(path)
    if p.suffix != ".toml":
        raise PresetError(f"{p}: a preset file must end in .toml")
    if p.exists() and not overwrite:
        raise PresetError(f"{p}: exists already (use --force to overwrite)")
    try:
        p.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(prefix=f".{p.stem}.", suffix=".toml.tmp", dir=p.parent)
    except OSError as e:
        raise PresetError(f"{p}: cannot be written: {e.strerror or e}") from None
    try:
        with os.fdopen(fd, "wb") as fh:
            tomli_w.dump(data, fh)
        um = os.umask(0)   # mkstemp made it private (0600): give it a normal file's mode
        os.umask(um)
        os.chmod(tmp, 0o666 & ~um)
        if overwrite:
            os.replace(tmp, p)
        else:
            try:               # fails if the file appeared meanwhile: never overwrite by accident
                os.link(tmp, p)
            except FileExistsError:
                raise PresetError(f"{p}: exists already (use --force to overwrite)") from None
            except OSError:    # no hard links here (some file systems)
                os.replace(tmp, p)
            if os.path.exists(tmp):
                os.unlink(tmp)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise
    return p
