"""Per-launch cost of an 8-argument kernel three ways, on Taichi's CPU backend.

    PYTHONPATH=$PWD python scripts/launch_overhead.py [--launches 500] [--repeats 15] [--json]

* ``taichi``: Taichi's own call, ``kernel(*args)``;
* ``cached``: isoflow's cached launch (:func:`isoflow.launch.cached`);
* ``graph``: Taichi's public ``ti.graph``: one dispatch compiled into a graph, ``graph.run(args)``;
* ``graph x4``: four dispatches of the kernel in one graph, per dispatch (what a whole fixed
  substep in one graph would pay per kernel).

The kernel (5 ndarrays, an i32 and two f32) does almost nothing on 8 elements, so the figures
are the Python and runtime cost of a launch. It has no ``ti.template()`` argument and no return
value, because ``ti.graph`` takes neither (checked at the end: the script says what
``GraphBuilder.dispatch`` does with each); most of isoflow's substep kernels have template
arguments, several return values (a graph runs them but hands no value back). Timings only: the
tests never assert them.
"""
import argparse
import json
import time

import numpy as np
import taichi as ti

import isoflow
from isoflow.launch import cached

ND1 = ti.types.ndarray(dtype=ti.f32, ndim=1)


@ti.kernel
def axpy8(x: ND1, y: ND1, z: ND1, w: ND1, out: ND1, n: ti.i32, a: ti.f32, b: ti.f32):
    for i in range(n):
        out[i] = a * x[i] + b * y[i] + z[i] * w[i]


@ti.kernel
def with_template(x: ND1, twice: ti.template()):
    for i in range(x.shape[0]):
        x[i] *= 2.0 if ti.static(twice) else 1.0


@ti.kernel
def with_return(x: ND1) -> ti.f32:
    s = 0.0
    for i in range(x.shape[0]):
        s += x[i]
    return s


def per_launch_us(paths: dict, launches: int, repeats: int) -> dict:
    """Microseconds per call of each path: the best of ``repeats`` batches of ``launches`` calls,
    the paths taking turns batch by batch (so a busy neighbour on a shared machine hits all alike)."""
    for fn in paths.values():
        fn()
        fn()
    ti.sync()
    best = {k: float("inf") for k in paths}
    for _ in range(repeats):
        for k, fn in paths.items():
            t0 = time.perf_counter()
            for _ in range(launches):
                fn()
            ti.sync()
            best[k] = min(best[k], (time.perf_counter() - t0) / launches * 1e6)
    return best


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--launches", type=int, default=500)
    ap.add_argument("--repeats", type=int, default=15)
    ap.add_argument("--json", action="store_true")
    a = ap.parse_args()
    isoflow.init("cpu")
    n = 8
    arrs = [ti.ndarray(ti.f32, n) for _ in range(5)]
    for k, v in enumerate(arrs):
        v.from_numpy(np.arange(n, dtype=np.float32) + k)
    args = (*arrs, n, 0.5, 2.0)
    fast = cached(axpy8)

    names = ["x", "y", "z", "w", "out"]
    sym = [ti.graph.Arg(ti.graph.ArgKind.NDARRAY, nm, ti.f32, ndim=1) for nm in names]
    sn = ti.graph.Arg(ti.graph.ArgKind.SCALAR, "n", ti.i32)
    sa = ti.graph.Arg(ti.graph.ArgKind.SCALAR, "a", ti.f32)
    sb = ti.graph.Arg(ti.graph.ArgKind.SCALAR, "b", ti.f32)
    g1 = ti.graph.GraphBuilder()
    g1.dispatch(axpy8, *sym, sn, sa, sb)
    g1 = g1.compile()
    g4 = ti.graph.GraphBuilder()
    for _ in range(4):
        g4.dispatch(axpy8, *sym, sn, sa, sb)
    g4 = g4.compile()
    gargs = dict(zip(names, arrs), n=n, a=0.5, b=2.0)

    # the three paths give the same numbers
    outs = []
    for run in (lambda: axpy8(*args), lambda: fast(*args), lambda: g1.run(gargs)):
        arrs[4].fill(0.0)
        run()
        ti.sync()
        outs.append(arrs[4].to_numpy())
    assert all(np.array_equal(outs[0], o) for o in outs[1:]), outs

    res = per_launch_us({"taichi": lambda: axpy8(*args), "cached": lambda: fast(*args),
                         "graph": lambda: g1.run(gargs), "graph x4": lambda: g4.run(gargs)}, a.launches, a.repeats)
    res["graph x4"] /= 4.0  # per dispatch
    limits = {}
    for name, kern, extra in (("template argument", with_template, [True]), ("return value", with_return, [])):
        b = ti.graph.GraphBuilder()
        try:
            b.dispatch(kern, ti.graph.Arg(ti.graph.ArgKind.NDARRAY, "x", ti.f32, ndim=1), *extra)
            got = b.compile().run({"x": arrs[0]})
            limits[name] = f"accepted, Graph.run returns {got!r}"
        except Exception as e:  # what Taichi says, reported as is
            limits[name] = f"refused: {type(e).__name__}: {str(e).splitlines()[0][:120] if str(e) else ''}"
    if a.json:
        print(json.dumps({"us_per_launch": res, "graph_limits": limits, "taichi": ".".join(map(str, ti.__version__)),
                          "launches": a.launches, "repeats": a.repeats}))
        return
    print(f"8-argument kernel, 8 elements, Taichi {'.'.join(map(str, ti.__version__))} CPU, "
          f"best of {a.repeats} x {a.launches} launches:")
    for k, v in res.items():
        print(f"  {k:9s} {v:7.1f} us per launch")
    for k, v in limits.items():
        print(f"  ti.graph with a {k}: {v}")


if __name__ == "__main__":
    main()
