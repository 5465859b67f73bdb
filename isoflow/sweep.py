"""``isoflow sweep``: render every combination of a parameter grid and a seed range.

A sweep is a sketch (and optionally a preset), grid axes (``--grid key=v1,v2,...``, or a
``[grid]`` table of a sweep file), seeds (``--seeds 0..7``, inclusive) and the usual
``--set`` values and render options. Each combination is one *run*: an MP4 (or, with
``--still FRAME``, that frame as a PNG) rendered by the same path as ``isoflow render``
(:class:`~isoflow.runner.Runner` for the parameters, :func:`~isoflow.render.render_frames`
for the frames). The output folder gets::

    DIR/runs/<run>.mp4 | <run>.png     one per run
    DIR/frames/<run>.png               the contact frame of each run (the last, or --contact-frame)
    DIR/index.csv, DIR/index.json      one row per run: key values, seed, status, wall time,
                                       frames, output file, error
    DIR/contact_sheet.png              the contact frames in a labelled grid
    DIR/grid.mp4                       the runs tiled into one video (the first --tile-limit runs)

Every combination is built (sketch loaded, preset parsed, setup() run, every key and value
validated) before any run starts: a bad key or value fails the whole sweep with the usual
one-line message and writes nothing. A run that fails (its sketch raises, the simulation
blows up) is recorded with its message; the others go on. A second invocation skips the
runs the index records as done with the same parameters and files (resumable). Ctrl-C
stops the runs in flight (their partial videos are removed), writes the index of what is
done and exits with 130; the same command then resumes.

Executors: ``--jobs N`` local processes (``spawn``; each its own Taichi runtime, started
once per process and reused for its next runs; ``--jobs 1`` renders in this process), or
``--ray [ADDRESS]``: each run is a Ray task (``ray.init(ADDRESS)``, or a local Ray). Ray
workers return the run's files as bytes, or with ``--shared-output`` write them straight
into ``DIR`` (which they must see at the same path). Ray is the optional extra
``isoflow[cluster]``.

The contact sheet's labels are drawn with Pillow's ``ImageDraw`` and its default font
(Pillow comes with imageio); the tiled video is written by isoflow's own
:class:`~isoflow.render.VideoWriter`, reading the runs back through imageio.
"""
from __future__ import annotations

import csv
import hashlib
import io
import itertools
import json
import math
import os
import re
import signal
import sys
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable

from .errors import IsoflowError, PresetError

#: keys of a sweep file's ``[sweep]`` table
SWEEP_KEYS = ("preset", "seeds", "still", "contact_frame", "tile_limit", "output", "jobs")
TILE_LIMIT = 16
TILE_WIDTH = 320          # contact-sheet and grid-video tiles are at most this wide
RAY_INSTALL = ("--ray needs Ray, the optional extra isoflow[cluster]: pip install 'isoflow[cluster]' "
               "(or pip install ray)")


# -- the sweep's description -------------------------------------------------------------------
@dataclass
class Axis:
    """One grid axis: a key path (or ``preset``) and its values, from ``source``."""
    key: str
    values: list
    text: bool                 # command-line text (parsed by the Param) or typed file values
    source: str                # for messages: "--grid" or "<file>: [grid]"


@dataclass
class Sweep:
    sketch: str | None = None
    preset: str | None = None
    axes: list[Axis] = field(default_factory=list)
    seeds: list[int] = field(default_factory=lambda: [0])
    sets: list[str] = field(default_factory=list)
    overrides: dict = field(default_factory=dict)     # render options (--size, --frames, ...)
    fixed: dict = field(default_factory=dict)         # a sweep file's own parameter values
    fixed_source: str = ""
    still: int | None = None
    contact_frame: int | None = None
    tile_limit: int = TILE_LIMIT
    output: Path | None = None
    arch: str | None = None
    jobs: int | None = None
    description: str = ""
    base_dir: Path | None = None                      # a sweep file's folder (its relative paths)

    @property
    def keys(self) -> list[str]:
        return [a.key for a in self.axes]


def split_values(text: str) -> list[str]:
    """``"1,2,[0,1,2],'a,b'"`` -> ``["1", "2", "[0,1,2]", "'a,b'"]``: commas inside brackets,
    parentheses or quotes do not split."""
    out, cur, depth, quote = [], [], 0, None
    for ch in text:
        if quote:
            cur.append(ch)
            if ch == quote:
                quote = None
            continue
        if ch in "'\"":
            quote = ch
        elif ch in "[(":
            depth += 1
        elif ch in "])":
            depth -= 1
        elif ch == "," and depth == 0:
            out.append("".join(cur).strip())
            cur = []
            continue
        cur.append(ch)
    out.append("".join(cur).strip())
    return out


def parse_grid(item: str) -> Axis:
    """``--grid key=v1,v2,...`` to an :class:`Axis` of text values."""
    if "=" not in item:
        raise PresetError(f"--grid {item!r}: expected key=v1,v2,... (e.g. --grid stiffness=2,0.002)")
    key, _, vals = item.partition("=")
    key = key.strip()
    if not key:
        raise PresetError(f"--grid {item!r}: the key is empty")
    values = split_values(vals)
    if any(v == "" for v in values):
        raise PresetError(f"--grid {item!r}: an empty value; give values separated by commas")
    return Axis(key, values, True, "--grid")


def parse_seeds(spec: Any, where: str = "--seeds") -> list[int]:
    """``"0..7"`` (inclusive), ``"1,5,9"``, ``"3"``, an int or a list of ints."""
    if isinstance(spec, bool):
        raise PresetError(f"{where} = {spec!r}: expected seeds like 0..7, 1,5,9 or [0, 1]")
    if isinstance(spec, int):
        return [spec]
    if isinstance(spec, (list, tuple)):
        if spec and all(isinstance(s, int) and not isinstance(s, bool) for s in spec):
            return _unique(list(spec), where)
        raise PresetError(f"{where} = {list(spec)!r}: expected a non-empty list of integers")
    text = str(spec).strip()
    out: list[int] = []
    try:
        for part in text.split(","):
            part = part.strip()
            m = re.fullmatch(r"(-?\d+)\s*\.\.\s*(-?\d+)", part)
            if m:
                a, b = int(m.group(1)), int(m.group(2))
                if b < a:
                    raise PresetError(f"{where} {text!r}: the range {part} is empty (write low..high)")
                out.extend(range(a, b + 1))
            else:
                out.append(int(part))
    except ValueError:
        raise PresetError(f"{where} {text!r}: expected seeds like 0..7 (inclusive), 1,5,9 or 3") from None
    return _unique(out, where)


def _unique(seeds: list[int], where: str) -> list[int]:
    if len(set(seeds)) != len(seeds):
        raise PresetError(f"{where}: seed {next(s for s in seeds if seeds.count(s) > 1)} is given twice")
    return seeds


def load_sweep_file(path) -> Sweep:
    """A sweep file: a preset file (``sketch``, ``description``, parameter tables) plus a
    ``[sweep]`` table (preset, seeds, still, contact_frame, tile_limit, output, jobs) and a
    ``[grid]`` table of lists (one axis per key path, ``preset`` too)."""
    from . import presets as pr
    from .params import did_you_mean
    p = Path(path)
    data = pr.load(p)       # TOML errors name the file and line, like a preset's
    sw = Sweep(sketch=data.sketch, description=data.description, base_dir=p.resolve().parent,
               fixed_source=str(p))
    for key, value in data.values.items():
        if key.startswith("sweep."):
            name = key[len("sweep."):]
            if name not in SWEEP_KEYS:
                raise PresetError(f"{p}: unknown key {key!r} in [sweep]; "
                                  f"{did_you_mean(name, SWEEP_KEYS)}")
            where = f"{p}: sweep.{name}"
            if name == "seeds":
                sw.seeds = parse_seeds(value, where)
            elif name in ("still", "contact_frame", "tile_limit", "jobs"):
                if not isinstance(value, int) or isinstance(value, bool) or value < (1 if name in
                                                                                     ("tile_limit", "jobs") else 0):
                    raise PresetError(f"{where} = {value!r}: expected an integer "
                                      f"{'>= 1' if name in ('tile_limit', 'jobs') else '>= 0'}")
                setattr(sw, name, value)
            else:
                if not isinstance(value, str) or not value:
                    raise PresetError(f"{where} = {value!r}: expected a non-empty string")
                setattr(sw, name, value if name != "output" else Path(value))
        elif key.startswith("grid."):
            name = key[len("grid."):]
            if not isinstance(value, tuple) or not value:
                raise PresetError(f"{p}: grid.{name} = {value!r}: expected a non-empty list of values "
                                  f"(e.g. {name} = [1.0, 2.0])")
            vals = [tuple(v) if isinstance(v, list) else v for v in value]
            sw.axes.append(Axis(name, vals, False, f"{p}: [grid]"))
        else:
            sw.fixed[key] = value
    if sw.preset is not None:
        local = sw.base_dir / sw.preset
        if local.suffix == ".toml" and local.is_file():
            sw.preset = str(local)
    if sw.sketch is not None:
        local = sw.base_dir / sw.sketch
        if local.suffix == ".py" and local.is_file():
            sw.sketch = str(local)
    return sw


# -- runs ---------------------------------------------------------------------------------------
@dataclass
class Run:
    index: int
    id: str
    values: dict            # key -> value as given (text or typed)
    seed: int
    task: dict              # what a worker needs (plain data, picklable)
    row: dict = field(default_factory=dict)


def _fmt(v) -> str:
    if isinstance(v, float):
        return f"{v:g}"
    if isinstance(v, (tuple, list)):
        return "[" + ",".join(_fmt(x) for x in v) + "]"
    return str(v)


def _slug(text: str) -> str:
    return re.sub(r"[^0-9A-Za-z._+-]+", "_", text).strip("_") or "_"


def run_id(values: dict, seed: int) -> str:
    """A file-name-safe id from the values (``stiffness-2_viscosity-0.3_seed-0``); long ones
    are cut and get a hash."""
    parts = [f"{_slug(k)}-{_slug(_fmt(v))}" for k, v in values.items()] + [f"seed-{seed}"]
    name = "_".join(parts)
    if len(name) > 120:
        name = name[:100] + "_" + hashlib.sha1(name.encode()).hexdigest()[:10]
    return name


def _digest(path: str | None) -> str:
    if not path:
        return ""
    try:
        return hashlib.sha1(Path(path).read_bytes()).hexdigest()
    except OSError:
        return ""


def plan(sw: Sweep) -> list[Run]:
    """Every combination of the axes (in order, the last fastest) times the seeds."""
    from .runner import resolve_preset, resolve_sketch, resolve_preset_sketch
    keys = sw.keys
    if len(set(keys)) != len(keys):
        dup = next(k for k in keys if keys.count(k) > 1)
        raise PresetError(f"--grid: the key {dup!r} has two axes; give its values in one list")
    for a in sw.axes:
        seen = [repr(v) for v in a.values]
        dup = next((v for v, r in zip(a.values, seen) if seen.count(r) > 1), None)
        if dup is not None:
            raise PresetError(f"{a.source}: {a.key} lists the value {_fmt(dup)} twice")
    combos = list(itertools.product(*[a.values for a in sw.axes])) if sw.axes else [()]
    runs: list[Run] = []
    ids: set[str] = set()
    for combo in combos:
        values = dict(zip(keys, combo))
        preset = values.get("preset", sw.preset)
        preset_path = str(resolve_preset(str(preset))) if preset is not None else None
        if sw.sketch is not None:
            sketch_path = str(resolve_sketch(sw.sketch))
        elif preset_path is not None:
            from . import presets as pr
            pre = pr.load(preset_path)
            sketch_path = str(resolve_preset_sketch(pre.sketch, Path(preset_path))) \
                if pre.sketch else str(resolve_sketch(None))
        else:
            sketch_path = str(resolve_sketch(None))
        grid = [{"source": a.source, "text": a.text, "values": {a.key: values[a.key]}}
                for a in sw.axes if a.key != "preset"]
        for seed in sw.seeds:
            rid = run_id(values, seed)
            if rid in ids:
                rid = rid + "_" + hashlib.sha1(repr((values, seed)).encode()).hexdigest()[:8]
            ids.add(rid)
            task = {"id": rid, "sketch": sketch_path, "preset": preset_path, "sets": list(sw.sets),
                    "overrides": dict(sw.overrides), "fixed": dict(sw.fixed), "fixed_source": sw.fixed_source,
                    "grid": grid, "seed": int(seed), "still": sw.still, "contact_frame": sw.contact_frame,
                    "arch": sw.arch}
            conf = json.dumps({k: v for k, v in task.items() if k != "id"}, sort_keys=True, default=repr)
            task["config"] = hashlib.sha1((conf + _digest(sketch_path) + _digest(preset_path)).encode()) \
                .hexdigest()[:16]
            runs.append(Run(len(runs), rid, values, int(seed), task))
    return runs


def _runner_class():
    from . import presets as pr
    from .runner import Runner

    class SweepRunner(Runner):
        """A :class:`Runner` with the sweep file's values (above the preset) and the run's grid
        values (above everything from the command line) as sources of their own."""

        def __init__(self, task: dict):
            self._task = task
            super().__init__(task["sketch"], task["preset"], task["sets"], task["overrides"],
                             seed=task["seed"])

        def sources(self, cls):
            out = super().sources(cls)
            t = self._task
            at = 2 if self.preset is not None else 1
            if t["fixed"]:
                out.insert(at, pr.Source(t["fixed_source"], t["fixed"]))
            grid = [pr.Source(g["source"], g["values"], text=g["text"]) for g in t["grid"]]
            return out[:-1] + grid + out[-1:]      # below only the live window's values

    return SweepRunner


def validate(sw: Sweep, runs: list[Run], log: Callable[[str], None] | None = None) -> None:
    """Build every distinct combination (the first seed): every key known, every value valid,
    the contact frame inside the video, an even size for MP4, before any run starts."""
    from .errors import RenderError
    SweepRunner = _runner_class()
    seen: set[str] = set()
    for r in runs:
        key = json.dumps({k: v for k, v in r.task.items() if k not in ("id", "seed", "config")},
                         sort_keys=True, default=repr)
        if key in seen:
            continue
        seen.add(key)
        runner = SweepRunner(r.task)
        rs = runner.sketch.render
        if sw.still is None:
            n = runner.frame_count()
            if sw.contact_frame is not None and sw.contact_frame >= n:
                raise PresetError(f"--contact-frame {sw.contact_frame}: the run {r.id} has {n} frames "
                                  f"(0..{n - 1})")
            try:
                rs.check_video_size()
            except RenderError as e:
                raise RenderError(f"run {r.id}: {e}") from None
        del runner
    if log:
        log(f"validated {len(seen)} combination{'s' * (len(seen) != 1)} of {sw.sketch or 'the preset'}")


# -- one run (in a worker, or in this process) --------------------------------------------------
def _write_png(path: Path, img) -> None:
    import imageio.v3 as iio
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.stem}.partial.png")
    iio.imwrite(tmp, img)
    os.replace(tmp, path)


def execute(task: dict, out_dir) -> dict:
    """Render one run into ``out_dir`` (``runs/<id>.mp4|png``, ``frames/<id>.png``).

    Returns the row's outcome: ``status`` (done, failed, interrupted), ``wall_s``, ``frames``,
    ``output``, ``frame_file``, ``fps``, ``width``, ``height``, ``error``, ``note``. Errors are
    caught and reported (a failed run); Ctrl-C stops the run and removes its files."""
    from . import backend
    from .render import FrameSource, frame_image, render_frames
    out_dir = Path(out_dir)
    rid = task["id"]
    ext = ".png" if task["still"] is not None else ".mp4"
    out = out_dir / "runs" / f"{rid}{ext}"
    frame_file = out_dir / "frames" / f"{rid}.png"
    row: dict[str, Any] = {"status": "failed", "wall_s": 0.0, "frames": 0, "output": "", "frame_file": "",
                           "error": "", "note": ""}
    t0 = time.perf_counter()

    def cleanup():
        for p in (out, frame_file):
            try:
                p.unlink()
            except FileNotFoundError:
                pass

    try:
        backend.init(task["arch"])
        run = _runner_class()(task)
        sk = run.sketch
        row.update(fps=int(sk.render.fps), width=int(sk.render.width), height=int(sk.render.height))
        src = FrameSource(sk.render, sketch_dir=run.sketch_path.parent, fallback=True)
        try:
            row["note"] = src.note
            blur = int(sk.render.motion_blur)
            if task["still"] is not None:
                k = int(task["still"])
                for i in range(k):
                    run.next_frame(i)
                _dl, img = frame_image(k, run.next_frame, src, sk.camera, blur, run.subframe)   # blur as in a video
                _write_png(out, img)
                _write_png(frame_file, img)
                row["frames"] = 1
            else:
                n = run.frame_count()
                k = min(int(task["contact_frame"] if task["contact_frame"] is not None else n - 1), n - 1)
                kept = {}

                def keep(i, img):
                    if i == k:
                        kept["image"] = img.copy()

                res = render_frames(out, run.next_frame, sk.camera, sk.render, frames=n, stage=sk.stage, progress=False,
                                    source=src, sketch_dir=run.sketch_path.parent, subframe=run.subframe,
                                    on_frame=keep)
                if res.interrupted:
                    raise KeyboardInterrupt
                if res.path is None or "image" not in kept:
                    raise IsoflowError(f"{out}: no frame was rendered")
                _write_png(frame_file, kept["image"])
                row["frames"] = res.frames
        finally:
            src.close()
        row.update(status="done", output=str(out.relative_to(out_dir)),
                   frame_file=str(frame_file.relative_to(out_dir)))
    except KeyboardInterrupt:
        cleanup()
        row.update(status="interrupted", error="interrupted")
    except Exception as e:   # a failed run: recorded, the others go on
        cleanup()
        from .cli import _one_line
        msg = str(e) if isinstance(e, IsoflowError) else f"{type(e).__name__}: {e}"
        row.update(status="failed", error=_one_line(msg))
    row["wall_s"] = round(time.perf_counter() - t0, 3)
    return row


# -- local processes ----------------------------------------------------------------------------
def _worker_init(arch, threads) -> None:
    """A pool process: its own process group (the terminal's Ctrl-C reaches the driver only,
    which passes it on to the busy workers), SIGINT ignored between runs, one Taichi runtime."""
    try:
        os.setpgrp()
    except OSError:
        pass
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    if threads and "TI_CPU_MAX_NUM_THREADS" not in os.environ:
        os.environ["TI_CPU_MAX_NUM_THREADS"] = str(threads)
    from . import backend
    backend.init(arch)


def _pool_execute(task: dict, out_dir: str) -> dict:
    signal.signal(signal.SIGINT, signal.default_int_handler)
    try:
        return execute(task, out_dir)
    finally:
        signal.signal(signal.SIGINT, signal.SIG_IGN)


class LocalExecutor:
    """``--jobs N`` processes (``spawn``); ``N == 1`` renders in this process."""

    def __init__(self, jobs: int | None = None, arch: str | None = None):
        self.jobs = max(1, int(jobs or os.cpu_count() or 1))
        self.arch = arch

    def describe(self, n: int) -> str:
        j = min(self.jobs, n)
        return "this process" if j <= 1 else f"{j} local processes"

    def map(self, tasks: list[dict], out_dir: Path, done: Callable[[dict, dict], None]) -> bool:
        """Run ``tasks``; ``done(task, row)`` as each finishes. Returns False when interrupted."""
        jobs = min(self.jobs, len(tasks))
        if jobs <= 1:
            for t in tasks:
                row = execute(t, out_dir)
                if row["status"] == "interrupted":
                    return False
                done(t, row)
            return True
        import concurrent.futures as cf
        import multiprocessing as mp
        threads = max(1, (os.cpu_count() or 1) // jobs)
        ex = cf.ProcessPoolExecutor(max_workers=jobs, mp_context=mp.get_context("spawn"),
                                    initializer=_worker_init, initargs=(self.arch, threads))
        futs = {ex.submit(_pool_execute, t, str(out_dir)): t for t in tasks}
        seen = set()
        try:
            for f in cf.as_completed(futs):
                seen.add(f)
                done(futs[f], _result(f, futs[f]))
            ex.shutdown()
            return True
        except KeyboardInterrupt:
            for f in futs:
                f.cancel()
            procs = list(getattr(ex, "_processes", {}).values())
            for p in procs:                   # the busy ones stop their run and clean up
                try:
                    os.kill(p.pid, signal.SIGINT)
                except (OSError, AttributeError):
                    pass
            try:
                for f in cf.as_completed([f for f in futs if not f.cancelled() and f not in seen], timeout=60):
                    row = _result(f, futs[f])
                    if row["status"] != "interrupted":
                        done(futs[f], row)
            except (KeyboardInterrupt, cf.TimeoutError):
                for p in procs:
                    p.kill()
            ex.shutdown(wait=True, cancel_futures=True)
            return False


def _result(f, task) -> dict:
    try:
        return f.result()
    except KeyboardInterrupt:
        raise
    except BaseException as e:   # the worker died (killed, out of memory)
        return {"status": "failed", "wall_s": 0.0, "frames": 0, "output": "", "frame_file": "",
                "error": f"the worker process failed: {type(e).__name__}: {e}", "note": ""}


# -- Ray ----------------------------------------------------------------------------------------
def import_ray():
    try:
        import ray
    except ImportError:
        raise IsoflowError(RAY_INSTALL) from None
    return ray


def _ray_task(task: dict, out_dir: str | None) -> dict:
    """In a Ray worker: render into ``out_dir`` (shared) or a temporary folder whose files come
    back as bytes (``row["files"]``: relative path -> bytes). Taichi gets one CPU thread per task
    (the task asks Ray for one CPU) unless TI_CPU_MAX_NUM_THREADS says otherwise."""
    os.environ.setdefault("TI_CPU_MAX_NUM_THREADS", "1")
    shipped = task.pop("files_in", None) or {}
    missing = [k for k in ("sketch", "preset") if task.get(k) and not Path(task[k]).is_file()]
    if missing:       # a node that does not see the driver's files: use the copies sent along
        with tempfile.TemporaryDirectory(prefix="isoflow-sweep-src-") as src:
            task = dict(task)
            for k in missing:
                if k not in shipped:
                    return {"status": "failed", "wall_s": 0.0, "frames": 0, "output": "", "frame_file": "",
                            "error": f"{task[k]}: not found on this Ray node and not sent with the task",
                            "note": "", "files": {}}
                p = Path(src) / k / Path(task[k]).name
                p.parent.mkdir(parents=True, exist_ok=True)
                p.write_bytes(shipped[k])
                task[k] = str(p)
            return _ray_task(task, out_dir)
    if out_dir is not None:
        return execute(task, out_dir)
    with tempfile.TemporaryDirectory(prefix="isoflow-sweep-") as tmp:
        row = execute(task, tmp)
        files = {}
        for key in ("output", "frame_file"):
            if row.get(key):
                files[row[key]] = (Path(tmp) / row[key]).read_bytes()
        row["files"] = files
        return row


class RayExecutor:
    """Each run a Ray task (one CPU each): ``ray.init(address)``, or a local Ray instance
    (``num_cpus=jobs`` if given) when no address is given. If Ray is already initialised in
    this process (a test, a notebook) that instance is used."""

    def __init__(self, address: str | None = None, shared_output: bool = False, jobs: int | None = None):
        self.ray = import_ray()
        self.address = address
        self.shared = shared_output
        self.jobs = jobs

    def describe(self, n: int) -> str:
        return f"Ray ({self.address or 'local'})"

    def start(self):
        ray = self.ray
        if not ray.is_initialized():
            kw: dict = {"include_dashboard": False}
            if self.address:
                kw["address"] = self.address
            else:            # a local Ray: the workers' start-up chatter stays in Ray's logs
                kw["log_to_driver"] = False
                if self.jobs:
                    kw["num_cpus"] = int(self.jobs)
            ray.init(**kw)
        return ray.remote(num_cpus=1)(_ray_task)

    def map(self, tasks: list[dict], out_dir: Path, done: Callable[[dict, dict], None]) -> bool:
        ray = self.ray
        remote = self.start()
        refs = {remote.remote(_with_files(t), str(out_dir) if self.shared else None): t for t in tasks}
        pending = list(refs)
        try:
            while pending:
                ready, pending = ray.wait(pending, num_returns=1)
                for ref in ready:
                    done(refs[ref], self._collect(ref, out_dir))
            return True
        except KeyboardInterrupt:
            for ref in pending:
                ray.cancel(ref)
            try:
                ready, _ = ray.wait(pending, num_returns=len(pending), timeout=30)
                for ref in ready:
                    row = self._collect(ref, out_dir)
                    if row["status"] == "done":
                        done(refs[ref], row)
            except KeyboardInterrupt:
                pass
            return False

    def _collect(self, ref, out_dir: Path) -> dict:
        try:
            row = self.ray.get(ref)
        except Exception as e:
            return {"status": "failed", "wall_s": 0.0, "frames": 0, "output": "", "frame_file": "",
                    "error": f"the Ray task failed: {type(e).__name__}: {_first_line(e)}", "note": ""}
        for rel, data in (row.pop("files", None) or {}).items():
            p = Path(out_dir) / rel
            p.parent.mkdir(parents=True, exist_ok=True)
            tmp = p.with_name(f".{p.name}.partial")
            tmp.write_bytes(data)
            os.replace(tmp, p)
        return row


def _with_files(task: dict) -> dict:
    """The task with its sketch and preset files' bytes, for nodes that do not see them."""
    files = {}
    for k in ("sketch", "preset"):
        if task.get(k):
            try:
                files[k] = Path(task[k]).read_bytes()
            except OSError:
                pass
    return {**task, "files_in": files}


def _first_line(e) -> str:
    lines = [ln for ln in str(e).splitlines() if ln.strip()]
    return lines[-1].strip() if lines else type(e).__name__


# -- the index ----------------------------------------------------------------------------------
def _atomic_write(path: Path, text: str) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "w", encoding="utf-8", newline="") as fh:
            fh.write(text)
        um = os.umask(0)
        os.umask(um)
        os.chmod(tmp, 0o666 & ~um)
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def _plain(v):
    return list(v) if isinstance(v, tuple) else v


ROW_FIELDS = ("status", "wall_s", "frames", "output", "error")


def write_index(out_dir: Path, sw: Sweep, runs: list[Run]) -> None:
    """``index.json`` (the sweep and every row) and ``index.csv`` (one line per run)."""
    keys = sw.keys
    rows = []
    for r in runs:
        row = {"run": r.id, **{k: _plain(r.values[k]) for k in keys}, "seed": r.seed,
               **{k: r.row.get(k, "" if k != "frames" else 0) for k in ROW_FIELDS}}
        row.setdefault("status", "pending")
        if not row["status"]:
            row["status"] = "pending"
        rows.append(row)
    data = {"sketch": sw.sketch, "preset": sw.preset, "description": sw.description,
            "grid": {a.key: [_plain(v) for v in a.values] for a in sw.axes}, "seeds": sw.seeds,
            "still": sw.still, "contact_frame": sw.contact_frame,
            "runs": [{**row, "frame_file": r.row.get("frame_file", ""), "config": r.task["config"],
                      **{k: r.row[k] for k in ("fps", "width", "height", "note") if k in r.row}}
                     for row, r in zip(rows, runs)]}
    _atomic_write(out_dir / "index.json", json.dumps(data, indent=1) + "\n")
    buf = io.StringIO()
    w = csv.writer(buf)
    cols = ["run", *keys, "seed", *ROW_FIELDS]
    w.writerow(cols)
    for row in rows:
        w.writerow([_fmt(row[c]) if c in keys else row[c] for c in cols])
    _atomic_write(out_dir / "index.csv", buf.getvalue())


def read_previous(out_dir: Path) -> dict[str, dict]:
    """The rows of an earlier ``index.json`` by run id (empty when there is none or it is broken)."""
    try:
        data = json.loads((out_dir / "index.json").read_text(encoding="utf-8"))
        return {r["run"]: r for r in data.get("runs", []) if isinstance(r, dict) and "run" in r}
    except (OSError, ValueError, AttributeError):
        return {}


def _finished(prev: dict | None, r: Run, out_dir: Path) -> bool:
    return bool(prev) and prev.get("status") == "done" and prev.get("config") == r.task["config"] \
        and bool(prev.get("output")) and (out_dir / prev["output"]).is_file() \
        and bool(prev.get("frame_file")) and (out_dir / prev["frame_file"]).is_file()


# -- contact sheet and tiled video --------------------------------------------------------------
def layout(sw: Sweep, n: int) -> tuple[int, int]:
    """(columns, rows) of the sheet: a column per seed when there are several seeds, else one
    per value of the last axis; a square-ish grid when that is 1 or too wide."""
    cols = len(sw.seeds) if len(sw.seeds) > 1 else (len(sw.axes[-1].values) if sw.axes else 1)
    if cols <= 1 or cols > 8:
        cols = max(1, math.ceil(math.sqrt(n)))
    cols = min(cols, max(1, n))
    return cols, math.ceil(n / cols)


def _label_lines(sw: Sweep, r: Run) -> list[str]:
    lines = [f"{k}={_fmt(v)}" for k, v in r.values.items()]
    if len(sw.seeds) > 1 or not lines:
        lines.append(f"seed={r.seed}")
    if r.row.get("status") != "done":
        lines.append(f"{r.row.get('status') or 'pending'}: {r.row.get('error', '')}"[:60])
    return lines


class _Tiles:
    """Tile size and label bands shared by the contact sheet and the tiled video."""

    PAD = 3

    def __init__(self, sw: Sweep, runs: list[Run], out_dir: Path):
        from PIL import ImageFont
        self.font = ImageFont.load_default()
        done = [r for r in runs if r.row.get("status") == "done" and r.row.get("width")]
        w0 = int(done[0].row["width"]) if done else 160
        h0 = int(done[0].row["height"]) if done else 120
        self.tw = min(w0, TILE_WIDTH)
        self.th = max(1, round(h0 * self.tw / w0))
        asc, desc = self.font.getmetrics()
        self.line_h = asc + desc + 1
        nlines = max(len(_label_lines(sw, r)) for r in runs)
        self.lh = nlines * self.line_h + 2 * self.PAD
        self.cols, self.rows = layout(sw, len(runs))
        self.sw = sw

    def band(self, r: Run):
        """The label under a tile, uint8 (lh, tw, 3)."""
        import numpy as np
        from PIL import Image, ImageDraw
        im = Image.new("RGB", (self.tw, self.lh), (24, 24, 28))
        d = ImageDraw.Draw(im)
        bad = r.row.get("status") != "done"
        for i, line in enumerate(_label_lines(self.sw, r)):
            color = (255, 120, 110) if bad and i == len(_label_lines(self.sw, r)) - 1 else (230, 230, 230)
            d.text((self.PAD, self.PAD + i * self.line_h), line, fill=color, font=self.font)
        return np.asarray(im)

    def fit(self, img):
        """An image resized to the tile size."""
        import numpy as np
        from PIL import Image
        if img.shape[1] == self.tw and img.shape[0] == self.th:
            return img
        return np.asarray(Image.fromarray(img).resize((self.tw, self.th), Image.BILINEAR))

    def blank(self):
        import numpy as np
        return np.full((self.th, self.tw, 3), 64, np.uint8)

    def canvas(self, even: bool = False):
        import numpy as np
        W, H = self.cols * self.tw, self.rows * (self.th + self.lh)
        if even:
            W, H = W + W % 2, H + H % 2
        return np.zeros((H, W, 3), np.uint8)

    def place(self, canvas, i: int, img, band=None) -> None:
        c, rr = i % self.cols, i // self.cols
        y, x = rr * (self.th + self.lh), c * self.tw
        canvas[y:y + self.th, x:x + self.tw] = img
        if band is not None:
            canvas[y + self.th:y + self.th + self.lh, x:x + self.tw] = band


def contact_sheet(out_dir: Path, sw: Sweep, runs: list[Run]) -> Path:
    """``contact_sheet.png``: each run's contact frame (grey where it failed), labelled below."""
    import imageio.v3 as iio
    t = _Tiles(sw, runs, out_dir)
    sheet = t.canvas()
    for i, r in enumerate(runs):
        img = t.blank()
        if r.row.get("status") == "done" and r.row.get("frame_file"):
            img = t.fit(iio.imread(out_dir / r.row["frame_file"])[..., :3])
        t.place(sheet, i, img, t.band(r))
    path = out_dir / "contact_sheet.png"
    _write_png(path, sheet)
    return path


def grid_video(out_dir: Path, sw: Sweep, runs: list[Run]) -> tuple[Path | None, int]:
    """``grid.mp4``: the first ``tile_limit`` runs tiled, each holding its last frame once it
    ends (grey where it failed). Returns (path, number of tiles)."""
    import imageio.v3 as iio

    from .render import VideoWriter
    shown = runs[:sw.tile_limit]
    done = [r for r in shown if r.row.get("status") == "done" and str(r.row.get("output", "")).endswith(".mp4")]
    if not done:
        return None, 0
    t = _Tiles(sw, shown, out_dir)
    base = t.canvas(even=True)
    for i, r in enumerate(shown):
        t.place(base, i, t.blank(), t.band(r))
    n = max(int(r.row.get("frames", 0)) for r in done)
    fps = int(done[0].row.get("fps", 30))
    readers = {r.index: iio.imiter(out_dir / r.row["output"]) for r in done}
    last: dict[int, Any] = {}
    writer = VideoWriter(out_dir / "grid.mp4", base.shape[1], base.shape[0], fps, crf=23, preset="veryfast")
    try:
        for _ in range(n):
            frame = base.copy()
            for i, r in enumerate(shown):
                if r.index in readers:
                    try:
                        last[r.index] = t.fit(next(readers[r.index])[..., :3])
                    except StopIteration:
                        del readers[r.index]
                if r.index in last:
                    t.place(frame, i, last[r.index])
            writer.write(frame)
        writer.close()
    except BaseException:
        writer.abort()
        raise
    finally:
        for it in readers.values():
            close = getattr(it, "close", None)
            if close:
                close()
    return out_dir / "grid.mp4", len(shown)


# -- the whole sweep ----------------------------------------------------------------------------
@dataclass
class SweepResult:
    out_dir: Path
    runs: list[Run]
    skipped: int = 0
    interrupted: bool = False
    contact_sheet: Path | None = None
    grid: Path | None = None

    @property
    def failed(self) -> list[Run]:
        return [r for r in self.runs if r.row.get("status") == "failed"]

    @property
    def done(self) -> list[Run]:
        return [r for r in self.runs if r.row.get("status") == "done"]


def default_output(sw: Sweep, file: str | None = None) -> Path:
    if file:
        return Path("renders") / Path(file).stem
    name = Path(sw.sketch).stem if sw.sketch else (Path(sw.preset).stem if sw.preset else "two_drops")
    return Path("renders") / f"{name}_sweep"


def run_sweep(sw: Sweep, executor=None, log: Callable[[str], None] | None = print) -> SweepResult:
    """Validate every combination, then render the runs not already done, keeping the index
    up to date after each; then the contact sheet and the tiled video."""
    from . import backend
    out_dir = Path(sw.output or default_output(sw))
    backend.init(sw.arch)
    runs = plan(sw)
    validate(sw, runs, log)
    executor = executor or LocalExecutor(sw.jobs, sw.arch)
    prev = read_previous(out_dir)
    skipped = 0
    for r in runs:
        p = prev.get(r.id)
        if _finished(p, r, out_dir):
            r.row = {k: p[k] for k in (*ROW_FIELDS, "frame_file", "fps", "width", "height", "note") if k in p}
            skipped += 1
    todo = [r for r in runs if r.row.get("status") != "done"]
    out_dir.mkdir(parents=True, exist_ok=True)
    write_index(out_dir, sw, runs)
    if log:
        msg = f"{len(runs)} runs"
        if skipped:
            msg += f", {skipped} already done (skipped)"
        if todo:
            msg += f"; rendering {len(todo)} with {executor.describe(len(todo))} into {out_dir}"
        log(msg)
    by_id = {r.id: r for r in runs}
    count = [0]

    def done(task: dict, row: dict) -> None:
        r = by_id[task["id"]]
        r.row = row
        count[0] += 1
        write_index(out_dir, sw, runs)
        if log:
            what = (f"{row['frames']} frame{'s' * (row['frames'] != 1)}, {row['wall_s']:.1f} s -> {row['output']}"
                    if row["status"] == "done" else row["error"])
            label = " ".join(f"{k}={_fmt(v)}" for k, v in r.values.items())
            log(f"[{count[0]}/{len(todo)}] {row['status']:6s} {label + ' ' if label else ''}seed={r.seed}: {what}")

    ok = executor.map([r.task for r in todo], out_dir, done) if todo else True
    res = SweepResult(out_dir, runs, skipped, interrupted=not ok)
    write_index(out_dir, sw, runs)
    if not ok:
        return res
    res.contact_sheet = contact_sheet(out_dir, sw, runs)
    if sw.still is None:
        res.grid, n = grid_video(out_dir, sw, runs)
        if log and n < len(runs) and res.grid is not None:
            log(f"note: grid.mp4 shows the first {n} of {len(runs)} runs (--tile-limit)")
    return res


# -- the command line ---------------------------------------------------------------------------
def add_parser(sub) -> None:
    """``isoflow sweep``: called by :func:`isoflow.cli.build_parser`."""
    from .cli import EPILOG, _size, _traceback_flag
    s = sub.add_parser("sweep", help="render a parameter grid x seeds (local processes or Ray)", epilog=EPILOG)
    s.add_argument("sketch", nargs="?", default=None,
                   help="a sketch (name or path) or a sweep file (.toml; see README 'Sweeps')")
    s.add_argument("--preset", "-p", help="preset name under presets/ or a path to a .toml file")
    s.add_argument("--grid", "-g", action="append", default=[], metavar="KEY=V1,V2,...",
                   help="a grid axis (repeatable): every combination of the axes is rendered; "
                        "KEY may also be 'preset'")
    s.add_argument("--seeds", help="seeds, e.g. 0..7 (inclusive) or 1,5,9 (default 0)")
    s.add_argument("--set", "-s", dest="sets", action="append", default=[], metavar="KEY=VALUE",
                   help="a value for every run (repeatable)")
    s.add_argument("-o", "--output", help="output folder (default renders/<sweep file> or renders/<sketch>_sweep)")
    s.add_argument("--still", type=int, metavar="FRAME",
                   help="render only frame FRAME of each run, as PNG (simulated up to it, whatever the length)")
    s.add_argument("--contact-frame", type=int, metavar="FRAME",
                   help="the frame of each video shown on the contact sheet (default the last)")
    s.add_argument("--tile-limit", type=int, metavar="N", help=f"at most N runs in grid.mp4 (default {TILE_LIMIT})")
    g = s.add_mutually_exclusive_group()
    g.add_argument("--frames", type=int, help="number of frames of each run")
    g.add_argument("--seconds", type=float, help="length in seconds of each run")
    s.add_argument("--fps", type=int, help="frames per second")
    s.add_argument("--size", type=_size, help="WIDTHxHEIGHT of each run, e.g. 320x180")
    s.add_argument("--backend", choices=("ggui", "raster", "ggui-scene"), help="render backend (see isoflow render)")
    s.add_argument("--arch", default=None, help="Taichi backend of every run: cpu (default), gpu, cuda, vulkan, ...")
    s.add_argument("--jobs", "-j", type=int, metavar="N", help="local processes (default: the number of cores)")
    s.add_argument("--ray", nargs="?", const="", default=None, metavar="ADDRESS",
                   help="run on Ray: ADDRESS of a cluster (ray://host:10001, auto), or a local Ray without one "
                        "(put it after the sketch)")
    s.add_argument("--shared-output", action="store_true",
                   help="with --ray: the workers write into the output folder themselves (they see it at the "
                        "same path); otherwise files come back as bytes")
    s.add_argument("--quiet", "-q", action="store_true", help="no line per run")
    _traceback_flag(s)


def from_args(args) -> Sweep:
    from .cli import _overrides
    ref = args.sketch
    file = ref if ref and ref.endswith(".toml") else None
    if file:
        if not Path(file).is_file():
            raise PresetError(f"{file}: no such sweep file")
        sw = load_sweep_file(file)
    else:
        sw = Sweep(sketch=ref)
    if args.preset:
        sw.preset = args.preset
    for item in args.grid:
        ax = parse_grid(item)
        sw.axes = [a for a in sw.axes if a.key != ax.key] + [ax]
    if args.seeds is not None:
        sw.seeds = parse_seeds(args.seeds)
    sw.sets = list(args.sets)
    from . import presets as pr
    pr.parse_sets(sw.sets)                     # malformed --set: say so before anything
    sw.overrides = _overrides(args)
    for name in ("still", "contact_frame", "tile_limit", "jobs"):
        v = getattr(args, name, None)
        if v is not None:
            if v < (1 if name in ("tile_limit", "jobs") else 0):
                raise PresetError(f"--{name.replace('_', '-')} {v}: must be at least "
                                  f"{1 if name in ('tile_limit', 'jobs') else 0}")
            setattr(sw, name, v)
    if sw.still is not None and sw.contact_frame is not None:
        raise PresetError("--contact-frame goes with videos; with --still the still is the contact frame")
    if args.arch:
        sw.arch = args.arch
    sw.output = Path(args.output) if args.output else (sw.output or default_output(sw, file))
    return sw


def main(args) -> int:
    sw = from_args(args)
    if args.ray is not None:
        executor = RayExecutor(args.ray or None, args.shared_output, jobs=args.jobs)
    else:
        if args.shared_output:
            raise PresetError("--shared-output goes with --ray (local processes always write into the folder)")
        executor = LocalExecutor(sw.jobs, sw.arch)
    log = (lambda m: None) if args.quiet else (lambda m: print(m, flush=True))
    res = run_sweep(sw, executor, log)
    if res.interrupted:
        print(f"isoflow: interrupted: {len(res.done)} of {len(res.runs)} runs done, kept in {res.out_dir} "
              f"(the same command resumes)", file=sys.stderr)
        return 130
    extra = f", {res.grid}" if res.grid else ""
    print(f"wrote {res.out_dir / 'index.csv'}, {res.contact_sheet}{extra} "
          f"({len(res.done)} of {len(res.runs)} runs done)")
    if res.failed:
        first = res.failed[0]
        raise IsoflowError(f"{len(res.failed)} of {len(res.runs)} runs failed (see {res.out_dir / 'index.csv'}); "
                           f"first: {first.id}: {first.row.get('error', '')}")
    return 0
