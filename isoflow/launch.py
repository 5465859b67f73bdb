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
"""
from __future__ import annotations

import functools
import os

import taichi as ti

_ENABLED = os.environ.get("ISOFLOW_CACHED_LAUNCH", "1") != "0" and tuple(ti.__version__[:2]) == (1, 7)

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
except ImportError:  # pragma: no cover - another Taichi: plain launches
    _ENABLED = False

_ND, _INT, _FLOAT = 0, 1, 2


class _Plan:
    """What one template key of one kernel needs: Taichi's kernel and a setter per argument."""

    __slots__ = ("prog", "t_kernel", "slots", "has_ret")

    def __init__(self, prog, t_kernel, slots, has_ret):
        self.prog = prog
        self.t_kernel = t_kernel
        self.slots = slots
        self.has_ret = has_ret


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
    prog = _impl.get_runtime().prog
    t_kernel = primal.compiled_kernels.get(key)
    if t_kernel is None or not all(hasattr(o, a) for o, a in ((t_kernel, "make_launch_context"),
                                                              (prog, "compile_kernel"), (prog, "launch_kernel"))):
        return False
    return _Plan(prog, t_kernel, tuple(slots), primal.return_type is not None)


def _is_signed(anno) -> bool:
    return bool(_signed(_cook_dtype(anno)))


def cached(kernel):
    """``kernel`` (a ``@ti.kernel``) with the cached launch described in the module docstring."""
    if not _ENABLED:
        return kernel
    primal = kernel._primal
    tpos = tuple(i for i, arg in enumerate(primal.arguments) if isinstance(arg.annotation, _template))
    nargs = len(primal.arguments)
    plans: dict = {}

    @functools.wraps(kernel)
    def launch(*args, **kwargs):
        if kwargs or len(args) != nargs:
            return kernel(*args, **kwargs)
        key = (tuple(args[i] for i in tpos),
               tuple((a.element_type, len(a.shape)) if isinstance(a, _Ndarray) else type(a) for a in args))
        try:
            plan = plans.get(key)
        except TypeError:                   # an unhashable template value: Taichi's path
            return kernel(*args)
        if plan is not None and plan is not False and plan.prog is not _impl.get_runtime().prog:
            plans.clear()                   # Taichi was started again: its kernels are gone
            plan = None
        if plan is None:
            out = kernel(*args)             # Taichi's path: compiles and checks every argument
            plans[key] = _plan_for(primal, args)
            return out
        if plan is False:
            return kernel(*args)
        ctx = plan.t_kernel.make_launch_context()
        for pos, slot, kind in plan.slots:
            v = args[pos]
            if kind == _ND:
                ctx.set_arg_ndarray((slot,), v.arr)
            elif kind == _INT:
                ctx.set_arg_int((slot,), int(v))
            else:
                ctx.set_arg_float((slot,), float(v))
        prog = plan.prog
        prog.launch_kernel(prog.compile_kernel(prog.config(), prog.get_device_caps(), plan.t_kernel), ctx)
        if plan.has_ret:
            _runtime_ops.sync()
            rets = [primal.construct_kernel_ret(ctx, t, (i,)) for i, t in enumerate(primal.return_type)]
            return rets[0] if len(rets) == 1 else rets   # a list, as Taichi returns it
        return None

    launch.taichi_kernel = kernel
    return launch
