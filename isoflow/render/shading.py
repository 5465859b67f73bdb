"""Particle shaders and palettes.

A shader decides each particle's base color; the renderer then lights it as a
sphere (Lambert + ambient + Blinn-Phong highlight, :mod:`isoflow.render.raster`).

Writing a shader
----------------
Drop a file ``shaders/<name>.py`` into the repository's ``shaders/`` folder, a
folder listed in the environment variable ``ISOFLOW_SHADERS`` (separated by
``os.pathsep``), or a ``shaders/`` folder next to your sketch (searched first,
so a sketch can override a built-in shader). The file needs:

* a module docstring: its first line is the description ``isoflow shaders`` lists;
* ``params = {name: Param(...)}``: the shader's uniforms with defaults, ranges and
  docs, set from presets and ``--set`` as ``shader.<name>`` and shown as sliders;
  floats, ints, bools, vectors and strings with ``choices`` (passed as the index
  of the choice) are allowed;
* ``@ti.func def shade(p, u)`` returning a ``vec3`` color in [0, 1], a 4-vector
  ``(r, g, b, alpha)`` or a 5-vector ``(r, g, b, alpha, radius_scale)`` (helpers
  :func:`rgba` and :func:`rgba_radius`): alpha weighs the agent in the ``alpha`` and
  ``additive`` blend modes (the ``opaque`` mode ignores it) and ``radius_scale``
  multiplies its drawn radius; ``p``
  is a :data:`Particle` (``p.pos``, ``p.vel``, ``p.acc``, ``p.color``, ``p.mass``,
  ``p.density``, ``p.pressure``, ``p.size``, ``p.radius``, ``p.age``,
  ``p.lifetime``, ``p.speed``, ``p.depth`` (distance along the view axis),
  ``p.time``, ``p.rest_density``, ``p.index``, ``p.id``, ``p.n``) and ``u`` a
  struct with one member per entry of ``params``;
* optionally ``LIGHTING = False`` to skip the sphere lighting (flat colors);
* optionally ``ROWS = ("temperature", ...)`` (or ``{"temperature": 1, "wind": 3}``):
  per-agent rows a behavior or sketch added with ``swarm.add_param`` (floats of
  dimension 1, or 3-vectors), read into ``p.temperature`` ... A swarm drawn with
  such a shader must have those rows (the error names the ones it has); at most
  :data:`MAX_ATTRIBUTES`. The rows' positions travel as uniforms, so one compiled
  shader serves every swarm.

Do not put ``from __future__ import annotations`` in a shader file (Taichi needs
real annotations). Example (``shaders/height.py``)::

    \"\"\"Color by height through a palette.\"\"\"
    import taichi as ti
    from isoflow.params import Param
    from isoflow.render.shading import palette, PALETTE_NAMES

    params = {"low": Param(0.0, min=-100.0, max=100.0, doc="height shown as the palette's start"),
              "high": Param(1.0, min=-100.0, max=100.0, doc="height shown as the palette's end"),
              "palette": Param("viridis", choices=PALETTE_NAMES, doc="color palette")}

    @ti.func
    def shade(p, u):
        t = (p.pos.y - u.low) / ti.max(u.high - u.low, 1e-6)
        return palette(t, u.palette)

Each shader is compiled once per process (and cached on disk by Taichi): its
uniform values travel in a small per-draw f32 array, so changing a value, even
every frame from the live window's sliders, never recompiles anything.

Palettes
--------
:data:`PALETTE_NAMES` lists the palettes; :func:`palette` (``t``, index) picks one
at run time, ``viridis(t)``, ``magma(t)`` ... call one directly, and
:func:`palette_np` evaluates the same formulas with numpy (tests, previews).
viridis, magma, inferno and plasma are Matt Zucker's degree-6 polynomial fits of
the matplotlib maps (within ~5/255 of them, the largest errors at the ends).
"""
import ast
import hashlib
import importlib.util
import math
import os
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import taichi as ti

from ..errors import ParamError, RenderError
from ..params import Param, Parametrized, close_names, did_you_mean, plain

vec3 = ti.math.vec3

# -- palettes -------------------------------------------------------------------
#: name -> ("poly", 7 coefficient rows c0..c6) | ("ramp", stops equally spaced) | ("cos", a, b, c, d)
PALETTES: dict[str, tuple] = {
    "viridis": ("poly", ((0.2777273272234177, 0.005407344544966578, 0.3340998053353061),
                         (0.1050930431085774, 1.404613529898575, 1.384590162594685),
                         (-0.3308618287255563, 0.214847559468213, 0.09509516302823659),
                         (-4.634230498983486, -5.799100973351585, -19.33244095627987),
                         (6.228269936347081, 14.17993336680509, 56.69055260068105),
                         (4.776384997670288, -13.74514537774601, -65.35303263337234),
                         (-5.435455855934631, 4.645852612178535, 26.3124352495832))),
    "magma": ("poly", ((-0.002136485053939582, -0.000749655052795221, -0.005386127855323933),
                       (0.2516605407371642, 0.6775232436837668, 2.494026599312351),
                       (8.353717279216625, -3.577719514958484, 0.3144679030132573),
                       (-27.66873308576866, 14.26473078096533, -13.64921318813922),
                       (52.17613981234068, -27.94360607168351, 12.94416944238394),
                       (-50.76852536473588, 29.04658282127291, 4.23415299384598),
                       (18.65570506591883, -11.48977351997711, -5.601961508734096))),
    "inferno": ("poly", ((0.0002189403691192265, 0.001651004631001012, -0.01948089843709184),
                         (0.1065134194856116, 0.5639564367884091, 3.932712388889277),
                         (11.60249308247187, -3.972853965665698, -15.9423941062914),
                         (-41.70399613139459, 17.43639888205313, 44.35414519872813),
                         (77.162935699427, -33.40235894210092, -81.80730925738993),
                         (-71.31942824499214, 32.62606426397723, 73.20951985803202),
                         (25.13112622477341, -12.24266895238567, -23.07032500287172))),
    "plasma": ("poly", ((0.05873234392399702, 0.02333670892565664, 0.5433401826748754),
                        (2.176514634195958, 0.2383834171260182, 0.7539604599784036),
                        (-2.689460476458034, -7.455851135738909, 3.110799939717086),
                        (6.130348345893603, 42.3461881477227, -28.51885465332158),
                        (-11.10743619062271, -82.66631109428045, 60.13984767418263),
                        (10.02306557647065, 71.41361770095349, -54.07218655560067),
                        (-3.658713842777788, -22.93153465461149, 18.19190778539828))),
    "ocean": ("ramp", ((0.00, 0.03, 0.12), (0.00, 0.17, 0.38), (0.00, 0.42, 0.64), (0.22, 0.72, 0.84),
                       (0.88, 0.98, 1.00))),
    "fire": ("ramp", ((0.00, 0.00, 0.00), (0.50, 0.02, 0.00), (0.90, 0.25, 0.00), (1.00, 0.65, 0.05),
                      (1.00, 1.00, 0.75))),
    "ice": ("ramp", ((0.02, 0.02, 0.10), (0.10, 0.20, 0.50), (0.35, 0.60, 0.85), (0.95, 0.98, 1.00))),
    "sunset": ("ramp", ((0.10, 0.05, 0.25), (0.55, 0.10, 0.40), (0.95, 0.42, 0.25), (1.00, 0.88, 0.55))),
    "coolwarm": ("ramp", ((0.23, 0.30, 0.75), (0.87, 0.87, 0.87), (0.71, 0.02, 0.15))),
    "rainbow": ("cos", (0.5, 0.5, 0.5), (0.5, 0.5, 0.5), (1.0, 1.0, 1.0), (0.0, 0.33, 0.67)),
    "grey": ("ramp", ((0.0, 0.0, 0.0), (1.0, 1.0, 1.0))),
}
PALETTE_NAMES: tuple[str, ...] = tuple(PALETTES)


def _palette_func(spec):
    kind = spec[0]
    if kind == "poly":
        cs = tuple(tuple(float(x) for x in c) for c in spec[1])

        @ti.func
        def f(t):
            x = ti.math.clamp(t, 0.0, 1.0)
            r = vec3(cs[6][0], cs[6][1], cs[6][2])
            for k in ti.static(range(5, -1, -1)):
                r = r * x + vec3(cs[k][0], cs[k][1], cs[k][2])
            return ti.math.clamp(r, 0.0, 1.0)
    elif kind == "ramp":
        stops = tuple(tuple(float(x) for x in c) for c in spec[1])
        m = len(stops) - 1

        @ti.func
        def f(t):
            x = ti.math.clamp(t, 0.0, 1.0) * m
            k = ti.min(ti.cast(ti.floor(x), ti.i32), m - 1)
            w = x - k
            r = vec3(stops[0][0], stops[0][1], stops[0][2])
            for j in ti.static(range(m)):
                if k == j:
                    r = vec3(stops[j][0], stops[j][1], stops[j][2]) * (1.0 - w) + \
                        vec3(stops[j + 1][0], stops[j + 1][1], stops[j + 1][2]) * w
            return r
    else:
        a, b, c, d = (tuple(float(x) for x in v) for v in spec[1:])

        @ti.func
        def f(t):
            x = ti.math.clamp(t, 0.0, 1.0)
            arg = 6.283185307179586 * (vec3(c[0], c[1], c[2]) * x + vec3(d[0], d[1], d[2]))
            r = vec3(a[0], a[1], a[2]) + vec3(b[0], b[1], b[2]) * ti.cos(arg)
            return ti.math.clamp(r, 0.0, 1.0)
    return f


_PALETTE_FUNCS = [_palette_func(PALETTES[nm]) for nm in PALETTE_NAMES]
viridis, magma, inferno, plasma, ocean, fire, ice, sunset, coolwarm, rainbow, grey = _PALETTE_FUNCS


@ti.func
def palette(t, index):
    """Palette number ``index`` (a position in :data:`PALETTE_NAMES`) at ``t`` in [0, 1]."""
    r = vec3(0.0)
    for k in ti.static(range(len(_PALETTE_FUNCS))):
        if index == k:
            r = _PALETTE_FUNCS[k](t)
    return r


def palette_np(name: str, t) -> np.ndarray:
    """Numpy twin of the palettes: (..., 3) colors for ``t`` in [0, 1]."""
    if name not in PALETTES:
        raise ParamError(f"unknown palette {name!r}; {did_you_mean(name, PALETTE_NAMES)}")
    spec = PALETTES[name]
    x = np.clip(np.asarray(t, np.float64), 0.0, 1.0)[..., None]
    if spec[0] == "poly":
        r = np.zeros(x.shape[:-1] + (3,))
        for c in reversed(spec[1]):
            r = r * x + np.asarray(c)
        return np.clip(r, 0.0, 1.0)
    if spec[0] == "ramp":
        stops = np.asarray(spec[1])
        m = len(stops) - 1
        s = x[..., 0] * m
        k = np.minimum(np.floor(s).astype(int), m - 1)
        w = (s - k)[..., None]
        return stops[k] * (1 - w) + stops[k + 1] * w
    a, b, c, d = (np.asarray(v) for v in spec[1:])
    return np.clip(a + b * np.cos(2 * math.pi * (c * x + d)), 0.0, 1.0)


# -- what a shader sees ---------------------------------------------------------------

PARTICLE_MEMBERS = dict(pos=vec3, vel=vec3, acc=vec3, color=vec3, mass=ti.f32, density=ti.f32,
                        pressure=ti.f32, size=ti.f32, radius=ti.f32, age=ti.f32, lifetime=ti.f32,
                        speed=ti.f32, depth=ti.f32, time=ti.f32, rest_density=ti.f32, index=ti.i32,
                        id=ti.i32, n=ti.i32)
#: the particle a shader's ``shade(p, u)`` receives (a shader with ROWS gets these members and its own)
Particle = ti.types.struct(**PARTICLE_MEMBERS)

#: per-draw uniform slots in front of a shader's own values (see raster.py); D_ATTR.. hold the
#: rows of the shader's ROWS in the drawn swarm
D_RADIUS, D_DEFAULT_SIZE, D_USE_COLOR, D_COLOR, D_TIME, D_REST, D_SOFT, D_ATTR = 0, 1, 2, 3, 6, 7, 8, 9
MAX_ATTRIBUTES = 8
DRAW_SLOTS = D_ATTR + MAX_ATTRIBUTES


@ti.func
def rgba(c, a):
    """``shade``'s return value for a color ``c`` (vec3) with opacity ``a``."""
    return ti.Vector([c[0], c[1], c[2], a], dt=ti.f32)


@ti.func
def rgba_radius(c, a, s):
    """``shade``'s return value for color ``c``, opacity ``a`` and radius scale ``s``."""
    return ti.Vector([c[0], c[1], c[2], a, s], dt=ti.f32)


@ti.func
def read_uniform(u: ti.template(), off: ti.template(), dim: ti.template(), as_int: ti.template()):
    """One member of a shader's uniform struct from the per-draw f32 array."""
    if ti.static(dim == 1):
        if ti.static(as_int):
            return ti.cast(ti.round(u[off]), ti.i32)
        else:
            return u[off]
    else:
        return ti.Vector([u[off + k] for k in ti.static(range(dim))], dt=ti.f32)


# -- shaders -----------------------------------------------------------------------
@dataclass(frozen=True)
class ShaderInfo:
    """A shader file found on the search path (for ``isoflow shaders``)."""
    name: str
    description: str
    path: Path
    shadows: tuple[Path, ...] = ()   # files of the same name it hides (later on the path)


def builtin_dir() -> Path:
    """The built-in ``shaders/`` folder (package data; see :mod:`isoflow.resources`)."""
    from ..resources import builtin_dir as _builtin
    return _builtin("shaders")


def shader_dirs(sketch_dir: str | os.PathLike | None = None) -> list[Path]:
    """Folders searched for shaders, first match wins: the sketch's ``shaders/`` (and
    ``../shaders/`` for a sketch in a ``sketches/`` folder), the folders in ``ISOFLOW_SHADERS``,
    the working folder's ``shaders/``, then the built-in ones."""
    out: list[Path] = []
    if sketch_dir is not None:
        p = Path(sketch_dir)
        if p.is_file():
            p = p.parent
        out.append(p / "shaders" if p.name != "shaders" else p)
        if p.name == "sketches":           # a project laid out like this repository
            out.append(p.parent / "shaders")
    for part in os.environ.get("ISOFLOW_SHADERS", "").split(os.pathsep):
        if part.strip():
            out.append(Path(part.strip()).expanduser())
    out.append(Path.cwd() / "shaders")
    out.append(builtin_dir())
    seen, uniq = set(), []
    for d in out:
        key = str(d.resolve()) if d.exists() else str(d)
        if key not in seen:
            seen.add(key)
            uniq.append(d)
    return uniq


def _docline(path: Path) -> str:
    try:
        doc = ast.get_docstring(ast.parse(path.read_text(encoding="utf-8"), str(path)))
    except SyntaxError as e:
        return f"(broken: SyntaxError: {e.msg}, line {e.lineno})"
    except (UnicodeDecodeError, OSError) as e:
        return f"(cannot be read: {type(e).__name__}: {e})"
    return doc.strip().splitlines()[0].strip() if doc and doc.strip() else "(no description)"


def list_shaders(sketch_dir=None) -> list[ShaderInfo]:
    """All shaders on the search path, sorted by name, with their one-line descriptions
    (read without importing them, so a broken file does not stop the listing)."""
    found: dict[str, list[Path]] = {}
    for d in shader_dirs(sketch_dir):
        if d.is_dir():
            for f in sorted(d.glob("*.py")):
                if f.stem.isidentifier() and not f.stem.startswith("_"):
                    found.setdefault(f.stem, []).append(f)
    return [ShaderInfo(nm, _docline(paths[0]), paths[0], tuple(paths[1:])) for nm, paths in sorted(found.items())]


def shader_descriptions(sketch_dir=None) -> dict[str, str]:
    """``{name: one-line description}`` of every shader on the search path (``isoflow shaders``)."""
    return {s.name: s.description for s in list_shaders(sketch_dir)}


def shader_names(sketch_dir=None) -> list[str]:
    return [s.name for s in list_shaders(sketch_dir)]


class Shader:
    """A loaded shader file: its params, uniform layout and (lazily) compiled kernels.

    Uniform layout: the per-draw f32 array holds :data:`DRAW_SLOTS` renderer values,
    then the shader's params in declaration order (floats, ints, bools and choice
    indices take one slot, vectors one per component).
    """

    def __init__(self, name: str, path: Path, module):
        self.name = name
        self.path = Path(path)
        self.module = module
        doc = (module.__doc__ or "").strip()
        self.description = doc.splitlines()[0].strip() if doc else "(no description)"
        shade = getattr(module, "shade", None)
        if shade is None or not getattr(shade, "_is_taichi_function", False):
            raise RenderError(f"shader {name!r} ({self.path}): defines no shade(p, u) decorated with "
                              f"@ti.func; see the docstring of isoflow/render/shading.py")
        self.shade = shade
        params = getattr(module, "params", {})
        if not isinstance(params, dict) or not all(isinstance(k, str) and k.isidentifier() and
                                                   isinstance(v, Param) for k, v in params.items()):
            raise RenderError(f"shader {name!r} ({self.path}): params must be a dict of "
                              f"{{identifier: Param(...)}}, got {params!r}")
        self.params: dict[str, Param] = {}
        for k, p in params.items():
            if p.kind == "str" and p.choices is None:
                raise RenderError(f"shader {name!r} ({self.path}): param {k!r} is a string without "
                                  f"choices; give choices=(...) (passed to shade() as an index)")
            p.name = k
            self.params[k] = p
        self.lighting = bool(getattr(module, "LIGHTING", True))
        self.attributes = self._attributes(getattr(module, "ROWS", ()))
        self.particle_struct = ti.types.struct(**PARTICLE_MEMBERS, **{
            k: (vec3 if d == 3 else ti.f32) for k, d in self.attributes})
        members, layout, off = {}, [], DRAW_SLOTS
        for k, p in self.params.items():
            if p.kind == "vec":
                members[k] = ti.types.vector(p.length, ti.f32)
                layout.append((k, off, p.length, 0))
                off += p.length
            elif p.kind == "float":
                members[k] = ti.f32
                layout.append((k, off, 1, 0))
                off += 1
            else:  # int, bool, choice index
                members[k] = ti.i32
                layout.append((k, off, 1, 1))
                off += 1
        members["_unused"] = ti.f32  # a struct needs at least one member
        layout.append(("_unused", 0, 1, 0))
        self.uniform_struct = ti.types.struct(**members)
        self.layout = tuple((o, d, i) for _, o, d, i in layout)
        self.size = off
        self.values_class = type(f"{name.title()}ShaderParams", (Parametrized,),
                                 {"param_prefix": "shader", **self.params})
        self.kernels: dict[Any, Any] = {}   # filled by raster.py / ggui.py, once per process

    def __repr__(self) -> str:
        return f"Shader({self.name!r}, {self.path})"

    def _attributes(self, spec) -> tuple[tuple[str, int], ...]:
        where = f"shader {self.name!r} ({self.path}): ROWS"
        items = list(spec.items()) if isinstance(spec, dict) else [(k, 1) for k in spec] \
            if isinstance(spec, (tuple, list)) else None
        if items is None:
            raise RenderError(f"{where} = {spec!r}: expected a tuple of row names or a dict {{name: 1 or 3}}")
        if len(items) > MAX_ATTRIBUTES:
            raise RenderError(f"{where}: {len(items)} rows, at most {MAX_ATTRIBUTES}")
        for k, d in items:
            if not isinstance(k, str) or not k.isidentifier() or k in PARTICLE_MEMBERS:
                raise RenderError(f"{where}: {k!r} must be an identifier other than the built-in members "
                                  f"({', '.join(PARTICLE_MEMBERS)})")
            if d not in (1, 3):
                raise RenderError(f"{where}: {k!r} has dimension {d!r}; expected 1 or 3")
        return tuple((k, int(d)) for k, d in items)

    def attribute_rows(self, swarm) -> list[float]:
        """The rows of :attr:`attributes` in ``swarm`` (RenderError naming the rows it has)."""
        out = []
        for k, d in self.attributes:
            a = swarm.attrs.get(k)
            want = "f3" if d == 3 else "f1"
            if a is None or a.group != want or a.dim != d:
                have = ", ".join(f"{nm} ({x.dim})" for nm, x in swarm.attrs.items() if x.group != "i1")
                got = "has none" if a is None else f"has it with dimension {a.dim} ({a.group})"
                raise RenderError(f"shader {self.name!r} ({self.path}) reads p.{k} (dimension {d}) but swarm "
                                  f"{swarm.name!r} {got}; its float rows: {have} (add it with "
                                  f"swarm.add_param({k!r}, {d}))")
            out.append(float(a.row))
        return out

    def key(self, param: str) -> str:
        return f"shader.{param}"

    def make_values(self, values: dict | None = None) -> Parametrized:
        """A :class:`Parametrized` holding this shader's values (defaults, then ``values``)."""
        return self.values_class(**(values or {}))

    def resolve(self, values) -> dict[str, Any]:
        """Defaults updated by ``values`` (dict or Parametrized), validated; unknown names raise."""
        if isinstance(values, Parametrized):
            values = values.param_values()
        out = {k: p.default for k, p in self.params.items()}
        for k, v in (values or {}).items():
            if k not in self.params:
                raise ParamError(f"unknown parameter {self.key(k)!r} of shader {self.name!r} ({self.path}); "
                                 f"{did_you_mean(k, self.params) if self.params else 'it has no parameters'}")
            out[k] = self.params[k].validate(plain(v), self.key(k))
        return out

    def pack(self, values, out: np.ndarray) -> None:
        """Write the shader's values into ``out[DRAW_SLOTS:]`` (float32)."""
        vals = self.resolve(values)
        for (k, p), (off, dim, _) in zip(self.params.items(), self.layout):
            v = vals[k]
            if p.kind == "vec":
                out[off:off + dim] = v
            elif p.kind == "str":
                out[off] = p.choices.index(v)
            else:
                out[off] = float(v)


_cache: dict[tuple, Shader] = {}


def _import(name: str, path: Path):
    digest = hashlib.sha1(str(path.resolve()).encode()).hexdigest()[:10]
    modname = f"isoflow_shader_{name}_{digest}"
    spec = importlib.util.spec_from_file_location(modname, path)
    if spec is None or spec.loader is None:
        raise RenderError(f"shader {name!r}: cannot import {path}")
    module = importlib.util.module_from_spec(spec)
    sys.modules[modname] = module  # Taichi and inspect look functions' modules up here
    try:
        spec.loader.exec_module(module)
    except Exception as e:
        sys.modules.pop(modname, None)
        raise RenderError(f"shader {name!r} ({path}) cannot be loaded: {type(e).__name__}: {e}") from e
    return module


def load_shader(name: str, sketch_dir=None) -> Shader:
    """The shader called ``name`` (a file ``<name>.py`` on :func:`shader_dirs`), loaded once.

    Raises :class:`RenderError` naming the valid shaders for an unknown name, and the file
    for one that does not import or lacks ``shade``.
    """
    name = plain(name)
    if not isinstance(name, str) or not name:
        raise RenderError(f"render.shader = {name!r}: expected a shader name")
    dirs = shader_dirs(sketch_dir)
    path = next((d / f"{name}.py" for d in dirs if (d / f"{name}.py").is_file()), None)
    if path is None or not name.isidentifier():
        valid = shader_names(sketch_dir)
        close = close_names(name, valid)
        hint = f" (did you mean {close[0]!r}?)" if close else ""
        raise RenderError(f"unknown shader {name!r}{hint}; valid shaders: {', '.join(valid) or 'none'} "
                          f"(searched {', '.join(str(d) for d in dirs)}; add one by writing "
                          f"shaders/{name}.py)")
    try:
        mtime = path.stat().st_mtime_ns
    except OSError:
        mtime = 0
    key = (str(path.resolve()), mtime)
    sh = _cache.get(key)
    if sh is None:
        sh = Shader(name, path, _import(name, path))
        _cache[key] = sh
    return sh


class ShaderLibrary:
    """Where shader names become shaders for one sketch: each name is looked up on
    :func:`shader_dirs` (the sketch's folder first) and loaded once, then the same
    :class:`Shader` is returned. The render settings hold one (``RenderSettings.shaders``);
    the sketch's draws, the renderers, the live window and preset checks all resolve
    through it (:meth:`RenderSettings.shader_for`), so a name is resolved once per sketch.
    A rebuilt sketch gets a new library: an edited shader file is loaded again then."""

    def __init__(self, sketch_dir=None):
        self._dir = sketch_dir
        self._by_name: dict[str, Shader] = {}

    @property
    def sketch_dir(self):
        """The sketch's folder (its ``shaders/`` is searched first), or None."""
        return self._dir

    @sketch_dir.setter
    def sketch_dir(self, folder) -> None:
        if folder != self._dir:
            self._dir = folder
            self._by_name.clear()

    def get(self, name: str) -> Shader:
        """The shader called ``name`` (:class:`RenderError` naming the valid ones if none)."""
        name = plain(name)
        sh = self._by_name.get(name) if isinstance(name, str) else None
        if sh is None:
            sh = load_shader(name, self._dir)
            self._by_name[name] = sh
        return sh
