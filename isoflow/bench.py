"""``isoflow bench``: speed and memory figures, printed (never asserted in tests).

Parts (``--only``):

* ``sph``      dam break as SPlisHSPlasH's DamBreakModel scene (a 1 m^3 block in a
               4 x 3 x 1.5 m tank, particle radius 0.025 / 0.0125 m: 6,859 and
               59,319 agents, h = 4 radii, Tait stiffness 50,000, gamma 7) with
               wall weights; prints agents, neighbours per agent, ms per step,
               agent-steps per second, and with ``--reference`` the ratio to
               ``../shared/bench/splishsplash_dambreak.sh`` (WCSPH) run in the
               same session (``--repeat`` alternating rounds of each, medians);
* ``boundary`` cost of a step with each boundary method relative to no boundary (medians of
               ``--repeat`` rounds);
* ``scaling``  ms per step from 10k to 200k agents;
* ``render``   frames per second at 1280x720 for 10k and 100k particles;
* ``memory``   RSS growth of a long render of 10k particles;
* ``flock``    a 100k-agent flock, steps per second;
* ``tap``      a 50k-particle tap filling the jar, steps per second;
* ``startup``  from ``isoflow render`` to the first frame written, cold and warm cache.
"""
from __future__ import annotations

import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
REFERENCE = ROOT.parent / "shared" / "bench" / "splishsplash_dambreak.sh"
PARTS = ("sph", "boundary", "scaling", "render", "memory", "flock", "tap", "startup")


def _table(rows: list[dict], cols: list[str]) -> str:
    widths = {c: max(len(c), *(len(str(r.get(c, ""))) for r in rows)) for c in cols}
    out = ["  ".join(c.ljust(widths[c]) for c in cols), "  ".join("-" * widths[c] for c in cols)]
    for r in rows:
        out.append("  ".join(str(r.get(c, "")).ljust(widths[c]) for c in cols))
    return "\n".join(out)


def dam_break(radius: float, boundary: str = "wall_weights", stiffness: float = 50000.0):
    """SPlisHSPlasH's DamBreakModel in isoflow: a Stage ready to step, and its fluid swarm."""
    from . import Stage, behaviors as b
    from .behaviors.fluid import block_mass
    s = 2.0 * radius                 # particle spacing (diameter)
    h = 4.0 * radius                 # SPlisHSPlasH's support radius
    n_side = int(round(0.975 / s)) if radius < 0.02 else 19
    st = Stage()
    lo, hi = (-2.0, 0.0, -0.75), (2.0, 3.0, 0.75)
    st.space("space", bounds=(lo, hi))
    f = st.swarm("fluid", n_side ** 3 + 16)
    f.add_block(origin=(-1.95, 0.05, -0.5), size=n_side * s, spacing=s, mass=block_mass(1000.0, s, h))
    f.behave(b.Fluid(smoothing=h, stiffness=stiffness, viscosity=10.0), b.Gravity())
    if boundary != "none":
        from .behaviors.boundary import Box, MirrorParticles, VirtualParticles, WallWeights
        tank = Box(size=(4.0, 3.0, 1.5), center=(0.0, 1.5, 0.0))
        method = {"wall_weights": WallWeights, "virtual_particles": VirtualParticles,
                  "mirror_particles": MirrorParticles}[boundary]
        f.behave(method(tank))
    return st, f


def time_steps(st, steps: int, warmup: int = 5) -> float:
    """Seconds per substep, timed over ``steps`` after ``warmup`` (compilation)."""
    import taichi as ti
    for _ in range(warmup):
        st.substep(st.stable_dt() if not st._dirty else 1e-4)
    ti.sync()
    t = time.perf_counter()
    for _ in range(steps):
        st.substep(st.stable_dt())
    ti.sync()
    return (time.perf_counter() - t) / steps


def neighbours_per_agent(st, f) -> float:
    sp = f.space
    off, _ = sp.neighbor_lists(f, f.behaviors["fluid"].smoothing)
    return float(off[-1]) / max(1, f.n)


def reference(radius: float) -> dict | None:
    if not REFERENCE.exists():
        return None
    try:
        out = subprocess.run(["bash", str(REFERENCE), str(radius)], capture_output=True, text=True, timeout=1800)
    except (OSError, subprocess.TimeoutExpired) as e:
        print(f"  (reference failed: {e})")
        return None
    line = [ln for ln in out.stdout.splitlines() if ln.startswith("splishsplash")]
    if not line:
        print(f"  (reference printed no figures: {out.stderr.strip()[-300:]})")
        return None
    kv = dict(tok.split("=") for tok in line[-1].split()[1:])
    return {k: float(v) for k, v in kv.items()}


def part_sph(args) -> None:
    """Alternate ``--repeat`` rounds of isoflow (a fresh stage each round, the same steps) and of
    the reference, and print the median of each: this VM's speed drifts by +-25% within minutes,
    and both codes see the same drift."""
    radii = (0.025,) if args.quick else (0.025, 0.0125)
    repeat = 1 if args.quick else max(1, getattr(args, "repeat", 3) or 1)
    for radius in radii:
        secs, refs = [], []
        for _ in range(repeat):
            st, f = dam_break(radius)
            st.prime()
            steps = 30 if args.quick else (200 if radius > 0.02 else 40)
            secs.append(time_steps(st, steps))
            if args.reference:
                ref = reference(radius)
                if ref:
                    refs.append(ref["particle_steps_per_s"])
        sec = float(np.median(secs))
        row = {"scene": f"dam break r={radius}", "agents": f.n,
               "neighbours": f"{neighbours_per_agent(st, f):.1f}", "ms/step": f"{sec * 1e3:.2f}",
               "agent-steps/s": f"{f.n / sec:,.0f}"}
        if repeat > 1:
            row["rounds (ms/step)"] = " ".join(f"{x * 1e3:.1f}" for x in secs)
        if refs:
            ref = float(np.median(refs))
            row["SPlisHSPlasH WCSPH agent-steps/s"] = f"{ref:,.0f}"
            if len(refs) > 1:
                row["reference rounds (k/s)"] = " ".join(f"{x / 1e3:.0f}" for x in refs)
            row["ratio"] = f"{(f.n / sec) / ref:.2f}x"
        print(_table([row], list(row)), flush=True)
    print()


def part_boundary(args) -> None:
    """Each method in turn, ``--repeat`` rounds (medians): the same 100 steps of the dam break."""
    radius = 0.025
    methods = ("none", "wall_weights", "virtual_particles", "mirror_particles")
    repeat = 1 if args.quick else max(1, getattr(args, "repeat", 3) or 1)
    secs: dict = {m: [] for m in methods}
    n = 0
    for _ in range(repeat):
        for method in methods:
            st, f = dam_break(radius, boundary=method)
            st.prime()
            secs[method].append(time_steps(st, 20 if args.quick else 100))
            n = f.n
    base = float(np.median(secs["none"]))
    rows = []
    for method in methods:
        sec = float(np.median(secs[method]))
        rows.append({"boundary": method, "agents": n, "ms/step": f"{sec * 1e3:.2f}",
                     "relative": f"{sec / base:.2f}x"})
    print(_table(rows, list(rows[0])))
    print()


def part_scaling(args) -> None:
    rows = []
    sizes = (10_000, 50_000) if args.quick else (10_000, 25_000, 50_000, 100_000, 200_000)
    for n in sizes:
        from . import Stage, behaviors as b
        from .behaviors.fluid import block_mass
        s, h = 0.05, 0.1
        side = round(n ** (1 / 3))
        st = Stage()
        f = st.swarm("fluid", side ** 3)
        f.add_block(size=side * s, spacing=s, mass=block_mass(1000.0, s, h), jitter=0.05)
        f.behave(b.Fluid(smoothing=h), b.Gravity())
        st.prime()
        sec = time_steps(st, 10 if args.quick else 20)
        rows.append({"agents": f.n, "ms/step": f"{sec * 1e3:.2f}", "us/agent-step": f"{sec / f.n * 1e6:.3f}"})
    print(_table(rows, list(rows[0])))
    print()


def part_render(args) -> None:
    from .render import benchmark
    counts = (10_000,) if args.quick else (10_000, 100_000)
    rows = benchmark(width=1280, height=720, counts=counts, frames=10 if args.quick else 30, log=None)
    rows += benchmark(width=1280, height=720, counts=counts, frames=10 if args.quick else 30, log=None,
                      backends=("raster",), style="liquid")
    table = [{"backend": r["backend"], "style": r["style"], "particles": r["count"],
              "fps": f"{r['fps']:.1f}" if "fps" in r else r.get("error", "")[:60],
              "ms/frame": f"{r['ms']:.1f}" if "ms" in r else ""} for r in rows]
    print(_table(table, ["backend", "style", "particles", "fps", "ms/frame"]) if table else "  (no figures)")
    surf = _surface_times((7_000,) if args.quick else (7_000, 60_000))
    print(_table(surf, ["agents", "vertices", "triangles", "ms/mesh"]))
    print("  (memory over a long render: part 'memory')")
    print()


def _surface_times(counts) -> list[dict]:
    """pysplashsurf meshing time of a block of agents at rest spacing (style 'surface')."""
    import time
    from .render import RenderSettings
    from .render.surface import reconstruct
    from .stage import Stage
    out = []
    st = Stage()
    for c in counts:
        side = round(c ** (1.0 / 3.0))
        sp = 0.02
        s = st.swarm(f"surf{c}", side ** 3, space=None)
        s.add_block(origin=(0.0, 0.0, 0.0), size=side * sp, spacing=sp)
        settings = RenderSettings()
        reconstruct(s, settings)
        t0 = time.perf_counter()
        v, f, _ = reconstruct(s, settings)
        out.append({"agents": s.n, "vertices": len(v), "triangles": len(f),
                    "ms/mesh": f"{(time.perf_counter() - t0) * 1e3:.0f}"})
    return out


def part_memory(args) -> None:
    """RSS growth of a long off-screen render of 10k particles moved by a force field."""
    import tempfile

    from . import Stage, behaviors as b
    from .render import Camera, DrawList, RenderSettings, render_frames, rss_mb
    from .render.ggui import vulkan_problem
    frames = 300 if args.quick else 3000
    rows = []
    for backend in ("ggui", "raster"):
        if backend == "ggui" and vulkan_problem() is not None:
            rows.append({"backend": backend, "frames": 0, "note": "no Vulkan"})
            continue
        st = Stage(timestep="fixed", dt=1 / 30)
        s = st.swarm("p", 10_000, space=None, size=0.01)
        rng = np.random.default_rng(0)
        s.add_points(rng.uniform(-1, 1, (10_000, 3)), rng.normal(0, 0.2, (10_000, 3)))
        s.behave(b.Spring(stiffness=1.0))
        settings = RenderSettings(width=1280, height=720, fps=30, backend=backend, preset="veryfast")
        cam = Camera(position=(0.0, 0.5, 4.0), target=(0.0, 0.0, 0.0))
        dl = DrawList()

        def draw(i):
            if i:
                st.step(1 / 30)
            dl.clear()
            dl.particles(s, "velocity", {}, 1.0, None)
            return dl

        with tempfile.TemporaryDirectory() as tmp:
            draw(0)
            before = rss_mb()
            t = time.perf_counter()
            res = render_frames(Path(tmp) / "m.mp4", draw, cam, settings, frames=frames, progress=False)
            sec = time.perf_counter() - t
            rows.append({"backend": backend, "frames": res.frames, "fps": f"{res.frames / sec:.1f}",
                         "RSS growth MB": f"{rss_mb() - before:+.1f}"})
    print(_table(rows, ["backend", "frames", "fps", "RSS growth MB", "note"]))
    print()


def _steps_per_second(st, steps: int, dt=None) -> float:
    import taichi as ti
    ti.sync()
    t = time.perf_counter()
    for _ in range(steps):
        st.substep(dt if dt is not None else st.stable_dt())
    ti.sync()
    return steps / (time.perf_counter() - t)


def part_flock(args) -> None:
    from . import Stage
    from .behaviors.flock import Flock
    n, L = (20_000, 2.5) if args.quick else (100_000, 4.0)
    st = Stage(timestep="fixed", dt=1 / 60)
    s = st.swarm("birds", n)
    rng = np.random.default_rng(0)
    s.add_points(rng.uniform(0, L, (n, 3)), rng.normal(0, 0.5, (n, 3)))
    fl = Flock(world="wrap", bounds_lo=(0, 0, 0), bounds_hi=(L, L, L))
    s.behave(fl)
    st.prime()
    for _ in range(5):
        st.substep(1 / 60)
    sps = _steps_per_second(st, 10 if args.quick else 20, 1 / 60)
    off, _ = s.space.neighbor_lists(s, fl.cohesion_radius)
    print(_table([{"agents": n, "neighbours (cohesion radius)": f"{off[-1] / n:.1f}", "steps/s": f"{sps:.1f}",
                   "ms/step": f"{1e3 / sps:.1f}"}],
                 ["agents", "neighbours (cohesion radius)", "steps/s", "ms/step"]))
    print()


def part_tap(args) -> None:
    """A tap running into a jar holding ~45k agents (50k capacity: the oldest are recycled)."""
    from . import Stage, behaviors as b
    from .behaviors.boundary import Jar, WallWeights
    from .behaviors.fluid import block_mass
    s_, h = 0.025, 0.05
    cap = 12_000 if args.quick else 50_000
    st = Stage()
    jar = Jar(1.0, 1.0)
    st.space("space", bounds=((-0.1, -0.1, -0.1), (1.1, 1.8, 1.1)))
    w = st.swarm("water", cap)
    m = block_mass(1000.0, s_, h)
    layers = int(0.9 * cap / 1600)
    w.add_block(origin=(0.0, 0.0, 0.0), size=(1.0, layers * s_, 1.0), spacing=s_, mass=m)
    tap = b.Emitter.tap(position=(0.5, 1.5, 0.5), direction=(0, -1, 0), nozzle_radius=0.06, speed=1.5,
                        spacing=s_, mass=m)
    w.behave(tap, b.Fluid(smoothing=h), b.Gravity(), WallWeights(jar))
    st.prime()
    for _ in range(5):
        st.substep(st.stable_dt())
    sps = _steps_per_second(st, 10 if args.quick else 30)
    print(_table([{"agents": w.n, "capacity": cap, "steps/s": f"{sps:.1f}", "ms/step": f"{1e3 / sps:.1f}"}],
                 ["agents", "capacity", "steps/s", "ms/step"]))
    print()


def part_startup(args) -> None:
    """Seconds from `isoflow render` to its first frame written, cold and warm kernel cache."""
    import tempfile
    rows = []
    with tempfile.TemporaryDirectory() as cache, tempfile.TemporaryDirectory() as out:
        env = dict(os.environ, ISOFLOW_KERNEL_CACHE=cache)
        for label in ("cold cache", "warm cache"):
            cmd = [sys.executable, "-m", "isoflow", "render", "two_drops", "--frames", "1", "--size", "640x360",
                   "-q", "-o", str(Path(out) / "first.mp4")]
            t = time.perf_counter()
            r = subprocess.run(cmd, env=env, capture_output=True, text=True)
            sec = time.perf_counter() - t
            rows.append({"start-up": label, "seconds": f"{sec:.1f}" if r.returncode == 0 else
                         f"failed: {r.stderr.strip().splitlines()[-1] if r.stderr.strip() else r.returncode}"})
    print(_table(rows, ["start-up", "seconds"]))
    print()


def main(args) -> int:
    from . import backend
    backend.init(getattr(args, "arch", None))
    parts = [p.strip() for o in (args.only or []) for p in o.split(",") if p.strip()]   # --only a,b --only c
    parts = parts or ["sph", "boundary", "scaling", "render", "memory", "flock", "tap", "startup"]
    bad = [p for p in parts if p not in PARTS]
    if bad:
        from .errors import IsoflowError
        raise IsoflowError(f"bench --only {', '.join(bad)}: unknown; valid: {', '.join(PARTS)}")
    import platform
    print(f"isoflow bench on {platform.node()}: {os.cpu_count()} cpus, arch={backend.arch_name()}, "
          f"python {platform.python_version()}")
    print()
    for p in parts:
        fn = globals().get(f"part_{p}")
        if fn is None:
            print(f"[{p}] not available yet\n")
            continue
        print(f"[{p}]", flush=True)
        fn(args)
    return 0
