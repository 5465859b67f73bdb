"""``isoflow bench``: speed and memory figures, printed (never asserted in tests).

Parts (``--only``):

* ``sph``      dam break as SPlisHSPlasH's DamBreakModel scene (a 1 m^3 block in a
               4 x 3 x 1.5 m tank, particle radius 0.025 / 0.0125 m: 6,859 and
               59,319 agents, h = 4 radii, Tait stiffness 50,000, gamma 7) with
               wall weights; prints agents, neighbours per agent, ms per step,
               agent-steps per second, and with ``--reference`` the ratio to
               ``../shared/bench/splishsplash_dambreak.sh`` (WCSPH) run in the
               same session;
* ``boundary`` cost of a step with each boundary method relative to no boundary;
* ``scaling``  ms per step from 10k to 200k agents;
* ``render``   frames per second at 1280x720 for 10k and 100k particles;
* ``memory``   RSS growth of a long render of 10k particles;
* ``flock``    a 100k-agent flock, steps per second;
* ``tap``      a 50k-particle tap filling the jar, steps per second;
* ``startup``  from ``isoflow render`` to the first frame written, cold and warm cache.
"""
from __future__ import annotations

import math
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
    rows = []
    radii = (0.025,) if args.quick else (0.025, 0.0125)
    for radius in radii:
        st, f = dam_break(radius)
        st.prime()
        steps = 30 if args.quick else (200 if radius > 0.02 else 40)
        sec = time_steps(st, steps)
        row = {"scene": f"dam break r={radius}", "agents": f.n,
               "neighbours": f"{neighbours_per_agent(st, f):.1f}", "ms/step": f"{sec * 1e3:.2f}",
               "agent-steps/s": f"{f.n / sec:,.0f}"}
        if args.reference:
            ref = reference(radius)
            if ref:
                row["SPlisHSPlasH WCSPH agent-steps/s"] = f"{ref['particle_steps_per_s']:,.0f}"
                row["ratio"] = f"{(f.n / sec) / ref['particle_steps_per_s']:.2f}x"
        rows.append(row)
        print(_table([row], list(row)), flush=True)
    print()


def part_boundary(args) -> None:
    rows = []
    radius = 0.025
    base = None
    for method in ("none", "wall_weights", "virtual_particles", "mirror_particles"):
        st, f = dam_break(radius, boundary=method)
        st.prime()
        sec = time_steps(st, 20 if args.quick else 100)
        base = base or sec
        rows.append({"boundary": method, "agents": f.n, "ms/step": f"{sec * 1e3:.2f}",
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


def _optional(name: str):
    try:
        return __import__(f"isoflow.{name}", fromlist=["*"])
    except ImportError:
        return None


def main(args) -> int:
    from . import backend
    backend.init(getattr(args, "arch", None))
    parts = args.only or ["sph", "boundary", "scaling", "render", "memory", "flock", "tap", "startup"]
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
