"""The package's structure: no import cycle among isoflow's modules, and the state APIs that let
each object own its state (swarm, stage, parameters) instead of others writing its private attributes."""
import ast
import math
from pathlib import Path

import numpy as np
import pytest

import isoflow
from isoflow import Param, Sketch, Stage, behaviors as b
from isoflow.errors import IsoflowError, ParamError
from isoflow.params import Parametrized

PKG = Path(isoflow.__file__).parent
#: the simulation's core: not even a deferred (function-level) import may close a cycle through these
CORE = ("isoflow.swarm", "isoflow.space", "isoflow.stage", "isoflow.integrate", "isoflow.params",
        "isoflow.behaviors.base")


def _modules() -> dict[str, Path]:
    out = {}
    for p in PKG.rglob("*.py"):
        parts = list(p.relative_to(PKG.parent).with_suffix("").parts)
        if parts[-1] == "__init__":
            parts = parts[:-1]
        out[".".join(parts)] = p
    return out


def _imports(name: str, path: Path, mods: dict, deferred: bool) -> set[str]:
    """isoflow modules that ``name`` imports: at module level (``if TYPE_CHECKING:`` blocks
    included: a cycle of annotations is a cycle of the design), and with ``deferred`` also inside
    functions. Importing a package's submodule counts as importing the submodule only."""
    is_pkg = path.name == "__init__.py"
    found = set()

    def visit(node):
        for ch in ast.iter_child_nodes(node):
            if isinstance(ch, (ast.FunctionDef, ast.AsyncFunctionDef, ast.Lambda)) and not deferred:
                continue
            if isinstance(ch, ast.Import):
                found.update(a.name for a in ch.names)
            elif isinstance(ch, ast.ImportFrom):
                if ch.level:
                    base = name.split(".")[: None if is_pkg else -1]
                    base = base[: len(base) - (ch.level - 1)]
                    mod = ".".join(base + ([ch.module] if ch.module else []))
                else:
                    mod = ch.module or ""
                for a in ch.names:
                    sub = f"{mod}.{a.name}"
                    found.add(sub if sub in mods else mod)
            visit(ch)

    visit(ast.parse(path.read_text(encoding="utf-8")))
    out = set()
    for t in found:
        while t not in mods and "." in t:
            t = t.rsplit(".", 1)[0]
        if t in mods and t != name and t.startswith("isoflow"):
            out.add(t)
    return out


def _cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """Strongly connected components with more than one module (Tarjan)."""
    index, low, stack, on, out = {}, {}, [], set(), []

    def strong(v):
        index[v] = low[v] = len(index)
        stack.append(v)
        on.add(v)
        for w in sorted(graph[v]):
            if w not in index:
                strong(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                out.append(sorted(comp))

    for v in sorted(graph):
        if v not in index:
            strong(v)
    return out


def test_no_import_cycle_among_modules():
    mods = _modules()
    assert "isoflow.swarm" in mods and "isoflow.behaviors.base" in mods
    top = {n: _imports(n, p, mods, deferred=False) for n, p in mods.items()}
    assert _cycles(top) == []
    assert "isoflow.stage" not in top["isoflow.swarm"] and "isoflow.behaviors.base" not in top["isoflow.swarm"]
    every = {n: _imports(n, p, mods, deferred=True) for n, p in mods.items()}
    core = [c for c in _cycles(every) if set(c) & set(CORE)]
    assert core == []


def test_cycle_finder_sees_a_cycle():
    assert _cycles({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == [["a", "b", "c"]]


# -- Swarm ------------------------------------------------------------------------------------
def test_swarm_append_counts_written_agents_and_ids():
    st = Stage()
    s = st.swarm("s", 8, space=None)
    s.add_points(np.zeros((2, 3)))
    assert (s.n, s.next_id) == (2, 2)
    assert s.append(3) == slice(2, 5)
    assert (s.n, s.next_id) == (5, 5)
    s.append(1, ids=4)                     # an emitter that also re-used three old slots
    assert (s.n, s.next_id) == (6, 9)
    with pytest.raises(IsoflowError, match=r"swarm 's': adding 3 agents to 6 exceeds its capacity 8"):
        s.append(3)
    with pytest.raises(IsoflowError, match=r"append\(2, ids=1\)"):
        s.append(2, ids=1)
    assert s.n == 6


def test_swarm_row_defaults_follow_declared_params():
    s = Stage().swarm("s", 4, space=None)
    d3, d1, di = s.row_defaults()
    assert d3.shape == (4, 3) and d1.shape == (6,) and di.shape == (1,)
    assert not d3.any() and not d1.any() and not di.any()
    assert s.row_defaults()[0] is d3                      # the same arrays until a parameter is added
    s.add_param("hunger", 1, default=0.5)
    s.add_param("heading", 3, default=(1.0, 2.0, 3.0))
    s.add_param("kind", 2, default=7, dtype="int")
    d3, d1, di = s.row_defaults()
    assert d1[s.attrs["hunger"].row] == 0.5 and d1[:6].tolist() == [0.0] * 6
    assert d3[s.attrs["heading"].row].tolist() == [1.0, 2.0, 3.0]
    r = s.attrs["kind"].row
    assert di[r:r + 2].tolist() == [7, 7] and di[0] == 0
    with pytest.raises(ValueError):
        d1[0] = 1.0                                        # read-only: the swarm owns them
    # the emitter gives new agents exactly these defaults
    s.behave(b.Emitter(rate=30.0, speed=0.0, spread=0.0))
    st = s.stage
    st.step(1 / 30)
    assert s.n == 1
    assert s.get("hunger").tolist() == [0.5] and s.get("heading").tolist() == [[1.0, 2.0, 3.0]]
    assert s.get("kind").tolist() == [[7, 7]]


def test_swarm_resize_and_swap_buffers():
    s = Stage().swarm("s", 4, space=None)
    s.add_points([[1, 0, 0], [2, 0, 0], [3, 0, 0]])
    f3, f3b = s.f3, s.f3b
    s.swap_buffers()
    assert s.f3 is f3b and s.f3b is f3
    s.swap_buffers()
    s.resize(2)
    assert s.n == 2 and s.get("pos")[:, 0].tolist() == [1.0, 2.0]
    with pytest.raises(IsoflowError, match=r"5 agents do not fit its capacity 4"):
        s.resize(5)


def test_grown_swarm_is_binned_with_new_arrays():
    st = Stage()
    s = st.swarm("s", 8)
    s.add_block(size=0.2, spacing=0.1)
    s.behave(b.Fluid(smoothing=0.25))
    st.step(1 / 30)
    s.grow(64)
    s.add_block(origin=(1, 0, 0), size=0.2, spacing=0.1)
    st.step(1 / 30)
    assert s.n == 16 and s.space.bins["s"].capacity == 64


# -- Stage --------------------------------------------------------------------------------------
def test_stage_remove_swarm_takes_it_out_of_its_space():
    st = Stage()
    a = st.swarm("a", 4)
    st.swarm("b", 4)
    assert st.remove_swarm("a") is a
    assert list(st.swarms) == ["b"] and a.space is None
    assert [s.name for s in st.spaces["space"].swarms] == ["b"] and "a" not in st.spaces["space"].bins
    assert st.remove_swarm("a") is None
    st.swarm("a", 2)                       # the name is free again
    assert st["a"].capacity == 2


def test_stage_mark_dirty_and_swarm_touch():
    st = Stage()
    s = st.swarm("s", 4)
    s.add_points([[0, 0, 0]])
    st.step(1 / 30)
    assert not st.dirty
    s.touch()
    assert st.dirty
    st.step(1 / 30)
    st.mark_dirty()
    assert st.dirty


def test_boundaries_are_registered_on_the_stage():
    from isoflow.behaviors.boundary import Box, Sphere
    st = Stage()
    assert st.boundaries() is None
    box, ball = Box(1.0), Sphere(0.1)
    st.add_boundary("container", box)
    st.add_boundary("collider", ball)
    assert st.boundary_shapes() == [("container", box), ("collider", ball)]
    bd = st.boundaries()
    assert list(bd.containers) == [box] and list(bd.colliders) == [ball]
    with pytest.raises(ParamError, match=r"boundary kind 'wall': expected 'container' or 'collider'"):
        st.add_boundary("wall", box)

    class Boxed(Sketch):
        def setup(self):
            self.container(box)

    sk = Boxed()
    assert sk.boundaries().containers == () or len(sk.boundaries().containers) == 0
    sk.setup()
    assert sk.stage.boundary_shapes() == [("container", box)]
    assert list(sk.boundaries().containers) == [box]


# -- Parametrized.raw -----------------------------------------------------------------------------
def test_parametrized_raw_is_the_stored_value():
    class Thing(Parametrized):
        param_prefix = "thing"
        k = Param(2.0, min=0.0, doc="a number")

    t = Thing(k=3.0)
    assert t.raw("k") == 3.0 and type(t.raw("k")) is float
    with pytest.raises(ParamError, match=r"unknown parameter 'thing.kk' of Thing; did you mean 'k'\?"):
        t.raw("kk")

    class S(Sketch):
        stiffness = Param(2.0, min=0.0, doc="k")

    sk = S(stiffness=5.0)
    assert type(sk.stiffness) is not float and sk.stiffness == 5.0     # bound, for linking
    assert type(sk.raw("stiffness")) is float and sk.raw("stiffness") == 5.0
    assert math.isclose(sk.raw("stiffness"), sk.param_values()["stiffness"])
