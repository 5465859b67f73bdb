"""A cached launch for the kernels of every substep.

Taichi's Python side prepares each launch from scratch: for every argument it
re-derives the template key (``extract_arg``) and walks a type ladder to set
it (``recursive_set_args``). Measured on the project's 2-core VM with Taichi
1.7.4, that is 5-6 us per argument: ~120 us to launch the fluid's density
pass (21 arguments) even for 8 agents, ~0.5 ms of Python per dam-break
substep in all, an eighth of the whole step at 7k agents.

:func:`cached` wraps a ``@ti.kernel`` whose arguments are Taichi ndarrays,
``ti.i32``/``ti.f32`` scalars and ``ti.template()`` values. The first call
for a template key goes through Taichi (compiling, checking every argument);
it records Taichi's compiled kernel and which setter each argument needs.
Later calls with the same template values and the same ndarray element types
and ranks set the arguments straight into a launch context and launch.
Anything else (a numpy array, a struct, another type, a Taichi without these
internals) takes Taichi's own path, so results are the same either way
(a test runs a fluid both ways: the same bits). The cache is on for the Taichi
these internals were read in (1.7); ``ISOFLOW_CACHED_LAUNCH=0`` turns it off.

With it, the dam break's fixed cost per substep (8 agents) fell from 0.55 ms
to 0.27 ms.

If a Taichi release changes these internals, speed degrades, never correctness:
a plan that cannot be built, or a launch that cannot be bound (a private name
missing or raising before anything ran), falls back to the plain
``kernel(*args)`` for that call and that key, with one ``RuntimeWarning`` per
process; so does every kernel where the internals cannot be imported or the
Taichi is not the 1.7 series. What runs after binding (the launch itself, the
return values) is the code Taichi's own path runs, called the same way.

Measured (``scripts/launch_overhead.py``: an 8-argument kernel on 8 elements,
CPU backend, Taichi 1.7.4, the 2-core VM; best of 15 batches of 500): Taichi's
own call 48-55 us per launch, this cache 19.4 us, ``ti.graph`` 14 us (11-15 us
per dispatch in a graph of four). ``ti.graph`` is public and 5 us faster, but
it takes no ``ti.template()`` argument (53 of the 78 cached kernels have one:
static switches, fields) and hands back no return value (14 return one, the
solvers' iteration errors among them), so moving the substep onto it means new
kernel signatures; the substep stays on this cache.
"""
from __future__ import annotations

import functools
import os
import warnings

import taichi as ti

#: the cache is asked for (``ISOFLOW_CACHED_LAUNCH=0``: off, silently)
_ENABLED = os.environ.get("ISOFLOW_CACHED_LAUNCH", "1") != "0"
#: why the cache cannot run in this Taichi at all (None: it can)
_UNAVAILABLE = None
if tuple(ti.__version__[:2]) != (1, 7):
    _UNAVAILABLE = f"Taichi {'.'.join(map(str, ti.__version__))} is not the 1.7 series the cache was written for"

try:  # the internals the cache relies on (Taichi 1.7)
    from taichi.lang import impl as _impl
    from taichi.lang import runtime_ops as _runtime_ops
    from taichi._lib import core as _ti_core
    from taichi.lang._ndarray import Ndarray as _Ndarray
    from taichi.lang.util import cook_dtype as _cook_dtype
    from taichi.types.utils import is_signed as _signed
    from taichi.types import ndarray_type as _ndarray_type
    from taichi.types import primitive_types as _prim
    from taichi.types.annotations import template as _template
except ImportError as e:  # another Taichi: plain launches
    _UNAVAILABLE = f"a Taichi internal it needs is missing: {e}"

_ND, _INT, _FLOAT = 0, 1, 2
_warned = False


def _fall_back(why: str) -> None:
    """Say once per process that launches take Taichi's own path, and why."""
    global _warned
    if _warned:
        return
    _warned = True
    warnings.warn(f"isoflow: the cached kernel launch is off ({why}); kernels run through Taichi's own call, "
                  f"with the same results, only slower. ISOFLOW_CACHED_LAUNCH=0 turns the cache off without this "
                  f"warning", RuntimeWarning, stacklevel=3)


class _Stale(Exception):
    """Taichi was started again since the plan was made: its kernels are gone."""


class _Plan:
    """What one template key of one kernel needs: Taichi's kernel and a setter per argument, with
    every internal the launch calls looked up when the plan is made."""

    __slots__ = ("prog", "t_kernel", "slots", "ret_types", "compile_kernel", "launch_kernel", "config", "caps",
                 "sync", "construct_ret")

    def __init__(self, primal, prog, t_kernel, slots):
        self.prog = prog
        self.t_kernel = t_kernel
        self.slots = slots
        self.ret_types = None if primal.return_type is None else tuple(primal.return_type)
        self.compile_kernel = prog.compile_kernel
        self.launch_kernel = prog.launch_kernel
        self.config = prog.config
        self.caps = prog.get_device_caps
        self.sync = _runtime_ops.sync
        self.construct_ret = primal.construct_kernel_ret
        t_kernel.make_launch_context  # noqa: B018 - looked up now, so a missing name fails here

    def bind(self, args):
        """A launch context with ``args`` set and the compiled kernel; nothing has run yet, so
        any error here may fall back to Taichi's path."""
        if self.prog is not _impl.get_runtime().prog:
            raise _Stale
        ctx = self.t_kernel.make_launch_context()
        for pos, slot, kind in self.slots:
            v = args[pos]
            if kind == _ND:
                ctx.set_arg_ndarray((slot,), v.arr)
            elif kind == _INT:
                ctx.set_arg_int((slot,), int(v))
            else:
                ctx.set_arg_float((slot,), float(v))
        return self.compile_kernel(self.config(), self.caps(), self.t_kernel), ctx

    def launch(self, compiled, ctx):
        """Run it and return what Taichi's own call returns (as Taichi's ``launch_kernel`` does)."""
        self.launch_kernel(compiled, ctx)
        if self.ret_types is None:
            return None
        self.sync()
        rets = [self.construct_ret(ctx, t, (i,)) for i, t in enumerate(self.ret_types)]
        return rets[0] if len(rets) == 1 else rets   # a list, as Taichi returns it


_PLAIN = (bool, int, float, str, type(None))


def _plan_for(primal, args):
    """The plan for ``args`` after Taichi compiled them, or False where the cache cannot help."""
    if primal.autodiff_mode != _ti_core.AutodiffMode.NONE or primal.has_print:
        return False
    slots = []
    k = 0
    for pos, (a, arg) in enumerate(zip(args, primal.arguments)):
        anno = arg.annotation
        if isinstance(anno, _template):
            if type(a) not in _PLAIN:   # fields, objects: Taichi keys them itself (weakly)
                return False
            continue
        if isinstance(anno, _ndarray_type.NdarrayType) and isinstance(a, _Ndarray) and a.grad is None:
            slots.append((pos, k, _ND))
        elif id(anno) in _prim.integer_type_ids and _is_signed(anno):
            slots.append((pos, k, _INT))
        elif id(anno) in _prim.real_type_ids:
            slots.append((pos, k, _FLOAT))
        else:
            return False
        k += 1
    key = primal.ensure_compiled(*args)
    t_kernel = primal.compiled_kernels.get(key)
    if t_kernel is None:
        return False
    return _Plan(primal, _impl.get_runtime().prog, t_kernel, tuple(slots))


def _is_signed(anno) -> bool:
    return bool(_signed(_cook_dtype(anno)))


def _describe(kernel, e: Exception) -> str:
    return f"{getattr(kernel, '__name__', kernel)!s}: {type(e).__name__}: {e}"


def cached(kernel):
    """``kernel`` (a ``@ti.kernel``) with the cached launch described in the module docstring."""
    if not _ENABLED:
        return kernel
    if _UNAVAILABLE is not None:
        _fall_back(_UNAVAILABLE)
        return kernel
    try:
        primal = kernel._primal
        tpos = tuple(i for i, arg in enumerate(primal.arguments) if isinstance(arg.annotation, _template))
        nargs = len(primal.arguments)
    except Exception as e:  # not the Kernel these internals were read in
        _fall_back(_describe(kernel, e))
        return kernel
    plans: dict = {}

    @functools.wraps(kernel)
    def launch(*args, **kwargs):
        if kwargs or len(args) != nargs:
            return kernel(*args, **kwargs)
        try:
            key = (tuple(args[i] for i in tpos),
                   tuple((a.element_type, len(a.shape)) if isinstance(a, _Ndarray) else type(a) for a in args))
            plan = plans.get(key)
        except TypeError:                   # an unhashable template value: Taichi's path
            return kernel(*args)
        except Exception as e:              # a changed internal (an ndarray without these attributes)
            _fall_back(_describe(kernel, e))
            return kernel(*args)
        if plan:
            try:
                compiled, ctx = plan.bind(args)
            except _Stale:
                plans.clear()
                plan = None
            except Exception as e:          # a changed internal: this key takes Taichi's path from now on
                plans[key] = False
                _fall_back(_describe(kernel, e))
                return kernel(*args)
            else:
                return plan.launch(compiled, ctx)
        if plan is None:
            out = kernel(*args)             # Taichi's path: compiles and checks every argument
            try:
                plans[key] = _plan_for(primal, args)
            except Exception as e:          # a changed internal
                plans[key] = False
                _fall_back(_describe(kernel, e))
            return out
        return kernel(*args)

    launch.taichi_kernel = kernel
    return launch
