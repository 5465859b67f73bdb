"""Loading a sketch file with its preset and overrides, and producing frames.

:class:`Runner` is shared by ``isoflow render`` (video), ``isoflow run`` (live
window), ``isoflow preset save`` and the tests. Everything that can be checked
is checked before the first frame: the sketch file loads, the preset parses,
every key names a parameter, every value is valid.
"""
from __future__ import annotations

import importlib.util
import inspect
import re
import sys
from pathlib import Path
from typing import Any, Iterable

from . import presets as pr
from . import resources
from .errors import IsoflowError, ParamError, PresetError, SketchError
from .params import did_you_mean
from .sketch import Sketch, function_sketch_class

ROOT = Path(__file__).resolve().parents[1]
DEFAULT_SKETCH = "two_drops"


def search_dirs(kind: str, near: Path | None = None) -> list[Path]:
    """Where sketches/ or presets/ are looked up: next to ``near``, the working folder, then
    the built-in ones (:mod:`isoflow.resources`)."""
    return resources.search_dirs(kind, near)


def available(kind: str, ext: str, near: Path | None = None) -> dict[str, Path]:
    found: dict[str, Path] = {}
    for d in search_dirs(kind, near):
        if d.is_dir():
            for f in sorted(d.glob(f"*{ext}")):
                if not f.name.startswith(("_", ".")):
                    found.setdefault(f.stem, f)
    return found


def resolve_sketch(ref: str | None) -> Path:
    """A sketch path from a name (``two_drops``) or a path given on the command line
    (``sketches/two_drops.py``)."""
    ref = ref or DEFAULT_SKETCH
    c = Path(ref)
    if c.is_file():
        if c.suffix == ".py":
            return c.resolve()
        raise SketchError(f"{ref}: not a sketch file (a sketch is a .py file)")
    known = available("sketches", ".py")
    name = c.stem if ref.endswith(".py") else ref
    if name in known:
        return known[name].resolve()
    raise SketchError(f"sketch {ref!r} not found; {did_you_mean(name, known)}")


SKETCH_NAME = re.compile(r"[A-Za-z0-9_][A-Za-z0-9_-]*")


def resolve_preset_sketch(name: str, preset_path: Path | None) -> Path:
    """The sketch a preset names. A preset never runs a file of its choosing: ``sketch``
    is a name, looked up next to the preset (its project's ``sketches/``), in the working
    folder's ``sketches/`` and among the built-in sketches."""
    where = f"{preset_path}: " if preset_path is not None else ""
    if not SKETCH_NAME.fullmatch(name):
        raise PresetError(f"{where}sketch = {name!r}: a preset names a sketch by name (letters, digits, _ and -, "
                          f"e.g. \"two_drops\"), never a file; to use a file, give it on the command line: "
                          f"isoflow render FILE.py --preset {preset_path or 'PRESET'}")
    known = available("sketches", ".py", near=preset_path)
    if name in known:
        return known[name].resolve()
    raise PresetError(f"{where}sketch {name!r} not found; {did_you_mean(name, known)}")


def resolve_preset(ref: str) -> Path:
    p = Path(ref)
    if p.is_file():
        if p.suffix == ".toml":
            return p.resolve()
        raise PresetError(f"{ref}: not a preset file (a preset is a .toml file)")
    known = available("presets", ".toml")
    name = p.stem if p.suffix == ".toml" else ref
    if name in known:
        return known[name].resolve()
    raise PresetError(f"preset {ref!r} not found; {did_you_mean(name, known)}")


_MODULES: dict[str, int] = {}


def load_sketch_class(path: Path) -> type:
    """Import a sketch file (fresh each time, for reloading) and find its sketch."""
    path = Path(path)
    k = _MODULES.get(str(path), 0) + 1
    _MODULES[str(path)] = k
    modname = f"isoflow_sketch_{re.sub(r'[^0-9a-zA-Z_]', '_', path.stem)}_{k}"
    spec = importlib.util.spec_from_file_location(modname, path)
    if spec is None or spec.loader is None:
        raise SketchError(f"{path}: cannot be imported as Python")
    module = importlib.util.module_from_spec(spec)
    sys.modules[modname] = module
    folder = str(path.resolve().parent)   # a sketch may import helper modules next to it
    if folder not in sys.path:
        sys.path.insert(0, folder)
    try:
        spec.loader.exec_module(module)
    except IsoflowError:
        sys.modules.pop(modname, None)
        raise
    except (Exception, SystemExit) as e:
        sys.modules.pop(modname, None)
        if isinstance(e, SystemExit):
            raise _sketch_failure(e, path, "loading it") from e
        raise SketchError(f"{path}: failed to load: {_where(e, path)}") from e
    classes = [c for c in vars(module).values()
               if inspect.isclass(c) and issubclass(c, Sketch) and c.__module__ == modname]
    if len(classes) == 1:
        return classes[0]
    if len(classes) > 1:
        want = path.stem.replace("_", "").lower()
        named = [c for c in classes if c.__name__.lower() == want]
        if len(named) == 1:
            return named[0]
        raise SketchError(f"{path}: defines several sketches ({', '.join(c.__name__ for c in classes)}); "
                          f"name one after the file or keep one per file")
    if hasattr(module, "setup") or hasattr(module, "draw"):
        return function_sketch_class(module, "".join(w.title() for w in path.stem.split("_")))
    raise SketchError(f"{path}: no Sketch subclass and no setup()/draw() functions found")


def _where(e: BaseException, path: Path) -> str:
    """``Type: message (line N)``: N is the last line of ``path`` in the traceback."""
    import traceback
    tb = traceback.extract_tb(e.__traceback__)
    lines = [f for f in tb if Path(f.filename).resolve() == Path(path).resolve()]
    loc = f" (line {lines[-1].lineno})" if lines else ""
    if not loc and isinstance(e, SyntaxError) and e.lineno and e.filename and \
            Path(e.filename).resolve() == Path(path).resolve():
        return f"{type(e).__name__}: {e.msg} (line {e.lineno})"
    return f"{type(e).__name__}: {e}{loc}"


def _sketch_failure(e: BaseException, path: Path, what: str) -> IsoflowError:
    """The error to raise when the sketch's ``what`` (setup(), draw(3)) raised ``e``: the
    message names the sketch file and line; isoflow's own errors keep their class."""
    if isinstance(e, SystemExit):   # would end the program silently, with no video
        loc = _where(e, path).partition(" (")[2]
        return SketchError(f"{path}: {what} called sys.exit({e.code!r}){' (' + loc if loc else ''}; a sketch "
                           f"cannot end the program: set render.frames or render.seconds, or raise an error")
    msg = f"{path}: {what} failed: {_where(e, path)}"
    if isinstance(e, IsoflowError):
        try:
            return type(e)(msg)
        except Exception:
            pass
    return SketchError(msg)


def check_timing(sk: Sketch) -> None:
    """A fixed ``sim.dt`` longer than a frame's simulated time (``sim.speed / render.fps``)
    leaves some frames without a step: the video freezes and stutters. Refuse it."""
    sim, fps = sk.stage.sim, float(sk.render.fps)
    frame = float(sim.speed) / fps
    if sim.timestep == "fixed" and frame > 0 and float(sim.dt) > frame * (1.0 + 1e-6):
        raise ParamError(
            f"sim.dt = {float(sim.dt):g} is longer than one frame of simulated time (sim.speed / render.fps = "
            f"{float(sim.speed):g} / {fps:g} = {frame:.4g} s): frames without a step would freeze the video; "
            f"give sim.dt <= {frame:.4g}, or sim.timestep = 'adaptive'")


class Runner:
    """A built sketch with its parameter sources.

    Args:
        sketch: a name or path (default: the preset's sketch, else ``two_drops``).
        preset: a preset name or path, or None.
        sets: ``key=value`` strings (``--set``).
        overrides: key paths to values from command-line flags (``--fps``, ``--size``).
        seed: random seed given to the sketch (``self.seed``, ``self.rng``).
    """

    def __init__(self, sketch: str | None = None, preset: str | None = None, sets: Iterable[str] = (),
                 overrides: dict[str, Any] | None = None, seed: int = 0):
        self.preset = pr.load(resolve_preset(preset)) if preset else None
        if sketch is None and self.preset is not None and self.preset.sketch:
            self.sketch_path = resolve_preset_sketch(self.preset.sketch, self.preset.path)
        else:
            self.sketch_path = resolve_sketch(sketch)
        self.sets = pr.parse_sets(sets)
        self.overrides = dict(overrides or {})
        #: values changed in the live window (highest precedence, kept across rebuilds;
        #: keys that stop existing after a sketch edit are skipped, not errors)
        self.live: dict[str, Any] = {}
        self.seed = seed
        self.sketch: Sketch | None = None
        self.sketch_class: type | None = None
        #: every key's value after setup() and the sketch's defaults, before the preset and
        #: --set (what :meth:`snapshot` compares with)
        self.baseline: dict[str, Any] = {}
        #: per-frame adapters (:mod:`isoflow.io`: OSC, MIDI, audio): ``poll(runner)`` applies their
        #: pending input before each draw(), ``frame(runner, k)`` sends their output after it
        self.hooks: list = []
        self.build()

    @property
    def name(self) -> str:
        return self.sketch_path.stem

    def sources(self, cls: type) -> list[pr.Source]:
        out = [pr.Source(f"{self.sketch_path}: defaults", getattr(cls, "defaults", {}) or {})]
        if self.preset is not None:
            out.append(pr.Source(str(self.preset.path), self.preset.values))
        out.append(pr.Source("--set", self.sets, text=True))
        out.append(pr.Source("command line", self.overrides))
        out.append(pr.Source("live window", self.live, strict=False))
        return out

    def file_values(self) -> dict[str, Any]:
        """The values the sketch's ``defaults`` and the preset file give, by key path."""
        out = dict(getattr(self.sketch_class, "defaults", {}) or {})
        if self.preset is not None:
            out.update(self.preset.values)
        return out

    def build(self, cls: type | None = None) -> Sketch:
        """(Re)load the sketch, apply values before setup(), run setup(), apply the rest.

        On any error the previous sketch (if any) stays in place."""
        cls = cls or load_sketch_class(self.sketch_path)
        srcs = self.sources(cls)
        sk = cls(seed=self.seed)
        sk.directory = self.sketch_path.parent
        pr.apply(sk, srcs, "before")
        pr.check_known_early(sk, srcs)
        try:
            sk.setup()
        except (Exception, SystemExit) as e:
            raise _sketch_failure(e, self.sketch_path, "setup()") from e
        pr.apply(sk, srcs[:1], "after")
        baseline = pr.current_values(sk)
        pr.apply(sk, srcs[1:], "after")
        pr.check_all_used(sk, srcs)
        check_timing(sk)
        self.sketch, self.sketch_class, self.baseline = sk, cls, baseline
        return sk

    def reload(self) -> Sketch:
        """Re-read the sketch and preset files and rebuild (the live window's reload).
        On an error nothing changes: the old sketch and preset stay."""
        old = self.preset
        try:
            if self.preset is not None and self.preset.path is not None:
                self.preset = pr.load(self.preset.path)
            return self.build()
        except BaseException:
            self.preset = old
            raise

    def watched_files(self) -> list[Path]:
        files = [self.sketch_path]
        if self.preset is not None and self.preset.path is not None:
            files.append(self.preset.path)
        return files

    def frame_count(self) -> int:
        return self.sketch.render.frame_count()

    def draw(self, k: int):
        """Run the sketch's draw() for frame ``k``; returns the frame's draw list."""
        sk = self.sketch
        if k == 0:
            # frame 0 shows setup()'s state with its density and pressure evaluated (not the
            # placeholders 1000 and 0): the forces pass the first step runs anyway. The stage
            # stays marked for that pass, so the simulation is the same as without this.
            sk.stage.prime()
            sk.stage.mark_dirty()
        sk.frame = k
        sk.drawlist.clear()
        self.poll_inputs()
        try:
            sk.draw(k)
        except (Exception, SystemExit) as e:
            raise _sketch_failure(e, self.sketch_path, f"draw({k})") from e
        for h in self.hooks:
            h.frame(self, k)
        return sk.drawlist

    def poll_inputs(self) -> bool:
        """Apply what the input adapters received since the last call; True if a value changed."""
        changed = False
        for h in self.hooks:
            changed |= bool(h.poll(self))
        return changed

    def advance(self) -> None:
        """Step the simulation by one frame of video time (what motion-blur sub-frames,
        :meth:`subframe`, have not stepped of it yet)."""
        st, fps = self.sketch.stage, float(self.sketch.render.fps)
        taken, n = getattr(self, "_subframes", (0, 1))
        self._subframes = (0, 1)
        if taken:
            frame = st.frame
            st.step((n - taken) / (n * fps))
            st.frame = frame - taken + 1     # the stage counts one frame per video frame
        else:
            st.step(1.0 / fps)

    def next_frame(self, i: int):
        """Frame ``i`` of a render, in order from 0: one frame's :meth:`advance` (none for frame
        0, what ``setup()`` built), then its :meth:`draw` list."""
        if i:
            self.advance()
        return self.draw(i)

    def subframe(self, k: int, j: int, n: int):
        """Motion blur (``render.motion_blur = n``): step the simulation 1/n of a frame towards frame
        ``k`` and return the draw list of its sub-frame ``j`` (1 .. n - 1; :meth:`advance` then steps
        the rest). The sketch's ``draw(k)`` runs again; input adapters are not polled and per-frame
        outputs not sent for sub-frames."""
        sk = self.sketch
        taken = getattr(self, "_subframes", (0, 1))[0]
        sk.stage.step(1.0 / (n * float(sk.render.fps)))
        self._subframes = (taken + 1, n)
        sk.frame = k
        sk.drawlist.clear()
        try:
            sk.draw(k)
        except (Exception, SystemExit) as e:
            raise _sketch_failure(e, self.sketch_path, f"draw({k}) (motion blur sub-frame {j} of {n})") from e
        return sk.drawlist

    def snapshot(self, description: str = "") -> dict:
        # a preset names its sketch by name, never by path (a preset runs no file of its choosing)
        data = pr.snapshot(self.sketch, self.name, description, baseline=self.baseline)
        if self.preset is not None:
            data.update(self.preset.io)      # the [osc], [midi], [audio] tables, as the preset had them
        return data
