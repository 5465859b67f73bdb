"""Parameters: one declaration (default, range or choices, doc) used everywhere.

A :class:`Param` is declared once, as a class attribute of a behavior, a sketch,
or a settings group (render, camera, sim). The same declaration gives

* the default value and the valid range or choices,
* validation with messages that name the key, the value and what is valid,
* parsing of ``--set key=value`` text,
* the one-line documentation shown by ``isoflow params`` and in the README,
* the slider range in the live window.

Values reach Taichi kernels as kernel arguments, so changing one between frames
never recompiles a kernel.
"""
from __future__ import annotations

import difflib
import inspect
import math
import numbers
from typing import Any, Iterable, Literal

import numpy as np

from .errors import ParamError

_KINDS = ("bool", "int", "float", "str", "vec")


def close_names(name: str, valid: Iterable[str], n: int = 3) -> list[str]:
    """The valid names closest to a mistyped one (for error messages)."""
    valid = list(valid)
    got = difflib.get_close_matches(name, valid, n=n, cutoff=0.5)
    if not got:
        tail = name.rsplit(".", 1)[-1]
        got = [v for v in valid if v.rsplit(".", 1)[-1] == tail][:n]
    return got


def did_you_mean(name: str, valid: Iterable[str]) -> str:
    valid = sorted(valid)
    close = close_names(name, valid)
    if close:
        return "did you mean " + " or ".join(repr(c) for c in close) + "?"
    shown = ", ".join(valid[:12]) + (", ..." if len(valid) > 12 else "")
    return f"valid names: {shown}" if valid else "nothing is settable here"


_KIND_WORDS = {"str": "text", "bool": "a boolean", "int": "an integer", "float": "a number", "list": "a list",
               "tuple": "a list", "dict": "a table", "NoneType": "empty"}


def _kind_of(value) -> str:
    """What a value is, in words (``is an integer``, ``is text``) for error messages."""
    name = type(value).__name__
    if name in _KIND_WORDS:
        return _KIND_WORDS[name]
    if isinstance(value, np.ndarray):
        return f"an array of shape {value.shape}"
    return ("an " if name[:1].lower() in "aeiou" else "a ") + name


def _fmt(v: Any) -> str:
    if isinstance(v, float):
        return f"{v:g}"
    if isinstance(v, tuple):
        return "(" + ", ".join(_fmt(x) for x in v) + ")"
    return repr(v)


class Param:
    """A tunable value.

    Args:
        default: the default value; its type fixes the parameter's kind
            (bool, int, float, str, or a tuple of numbers for a vector).
        min, max: inclusive bounds (for vectors, per component).
        choices: the allowed values (for strings, and optionally numbers).
        doc: one line saying what it does, with the ISO report's equation if any.
        rebuild: changing it needs the sketch's setup() to run again
            (particle counts, which boundary method, ...).
        length: for vectors given as lists, the number of components.
    """

    def __init__(self, default: Any, *, min: float | None = None, max: float | None = None,
                 choices: Iterable[Any] | None = None, doc: str = "", rebuild: bool = False,
                 kind: str | None = None):
        if isinstance(default, list):
            default = tuple(default)
        self.kind = kind or self._infer_kind(default)
        if self.kind not in _KINDS:
            raise ParamError(f"unknown parameter kind {self.kind!r}; valid: {', '.join(_KINDS)}")
        self.min = min
        self.max = max
        self.choices = tuple(choices) if choices is not None else None
        self.doc = doc
        self.rebuild = rebuild
        self.length = len(default) if self.kind == "vec" else None
        self.name = ""  # set by __set_name__ or by the owner
        self.default = self.validate(default, "<default>")

    # -- kinds ---------------------------------------------------------------
    @staticmethod
    def _infer_kind(value: Any) -> str:
        if isinstance(value, bool):
            return "bool"
        if isinstance(value, int):
            return "int"
        if isinstance(value, float):
            return "float"
        if isinstance(value, str):
            return "str"
        if isinstance(value, tuple) and all(isinstance(v, (int, float)) and not isinstance(v, bool)
                                            for v in value):
            return "vec"
        raise ParamError(f"a Param's default must be a bool, int, float, str or tuple of numbers, "
                         f"not {type(value).__name__} ({value!r})")

    def describe(self) -> str:
        """What values are valid, in words (used in errors and docs)."""
        if self.choices is not None:
            return "one of " + ", ".join(_fmt(c) for c in self.choices)
        what = {"bool": "true or false", "int": "an integer", "float": "a number",
                "str": "a string", "vec": f"{self.length} numbers"}[self.kind]
        if self.min is not None and self.max is not None:
            what += f" in [{_fmt(self.min)}, {_fmt(self.max)}]"
        elif self.min is not None:
            what += f" >= {_fmt(self.min)}"
        elif self.max is not None:
            what += f" <= {_fmt(self.max)}"
        return what

    # -- validation ----------------------------------------------------------
    def validate(self, value: Any, key: str | None = None) -> Any:
        """Check and coerce ``value``; raise :class:`ParamError` naming ``key``."""
        key = key or self.name or "<param>"
        bad = lambda why: ParamError(f"{key} = {_fmt(value)}: {why}; expected {self.describe()}")
        k = self.kind
        if k == "bool":
            if isinstance(value, np.bool_):
                value = bool(value)
            if not isinstance(value, bool):
                raise bad(f"is {_kind_of(value)}")
            out: Any = value
        elif k == "int":
            if isinstance(value, np.integer):
                value = int(value)
            if isinstance(value, bool) or not isinstance(value, int):
                if isinstance(value, float) and value.is_integer():
                    raise bad("is not an integer (write it without a decimal point)")
                raise bad(f"is {_kind_of(value)}")
            out = int(value)
        elif k == "float":
            if isinstance(value, (bool, np.bool_)) or not isinstance(value, numbers.Real):
                raise bad(f"is {_kind_of(value)}")
            out = float(value)
            if not math.isfinite(out):
                raise bad("is not finite")
        elif k == "str":
            if not isinstance(value, str):
                raise bad(f"is {_kind_of(value)}")
            out = str(value)
        else:  # vec
            if hasattr(value, "tolist") and getattr(value, "ndim", 1) == 1:  # a numpy vector
                value = tuple(value.tolist())
            if isinstance(value, (list, tuple)):
                if len(value) != self.length:
                    raise bad(f"has {len(value)} components")
                if not all(isinstance(v, numbers.Real) and not isinstance(v, (bool, np.bool_)) for v in value):
                    raise bad("has a component that is not a number")
                out = tuple(float(v) for v in value)
                if not all(math.isfinite(v) for v in out):
                    raise bad("has a component that is not finite")
            else:
                raise bad(f"is {_kind_of(value)}")
        if self.choices is not None and out not in self.choices:
            close = close_names(str(out), [str(c) for c in self.choices]) if k == "str" else []
            hint = f" (did you mean {close[0]!r}?)" if close else ""
            raise ParamError(f"{key} = {_fmt(value)} is not valid{hint}; expected {self.describe()}")
        comps = out if k == "vec" else (out,) if k in ("int", "float") else ()
        for c in comps:
            if self.min is not None and c < self.min:
                raise bad("is below the minimum")
            if self.max is not None and c > self.max:
                raise bad("is above the maximum")
        return out

    def parse(self, text: str, key: str | None = None) -> Any:
        """Parse command-line text (``--set key=text``) and validate it."""
        key = key or self.name
        t = text.strip()
        k = self.kind
        try:
            if k == "bool":
                low = t.lower()
                if low in ("1", "true", "yes", "on"):
                    value: Any = True
                elif low in ("0", "false", "no", "off"):
                    value = False
                else:
                    raise ValueError
            elif k == "int":
                value = int(t)
            elif k == "float":
                value = float(t)
            elif k == "str":
                value = t[1:-1] if len(t) >= 2 and t[0] == t[-1] and t[0] in "'\"" else t
            else:
                inner = t.strip("[]() ")
                value = tuple(float(x) for x in inner.replace(",", " ").split())
        except ValueError:
            raise ParamError(f"{key} = {text!r}: cannot be read; expected {self.describe()}") from None
        return self.validate(value, key)

    # -- descriptor protocol -------------------------------------------------
    def __set_name__(self, owner: type, name: str) -> None:
        self.name = name

    def __get__(self, obj: Any, objtype: type | None = None) -> Any:
        if obj is None:
            return self
        return obj._get_param(self.name)

    def __set__(self, obj: Any, value: Any) -> None:
        obj.set_param(self.name, value)

    def __repr__(self) -> str:
        return f"Param({_fmt(self.default)}, {self.describe()}, doc={self.doc!r})"


def declared_params(cls: type) -> dict[str, Param]:
    """All Params declared on a class and its bases, in declaration order."""
    out: dict[str, Param] = {}
    for klass in reversed(cls.__mro__):
        for name, value in vars(klass).items():
            if isinstance(value, Param):
                out[name] = value
    return out


def _annotation(p: Param) -> Any:
    """The Python type a Param takes, for signatures (``Literal[...]`` for choices)."""
    if p.choices is not None:
        return Literal[p.choices]
    if p.kind == "vec":
        return tuple[(float,) * p.length]
    return {"bool": bool, "int": int, "float": float, "str": str}[p.kind]


def params_signature(func: Any, params: dict[str, Param]) -> inspect.Signature:
    """``func``'s signature (an ``__init__``, ``self`` dropped) with its ``**kwargs`` replaced by
    one keyword-only parameter per declared Param, with its default and type.

    What ``help()``, ``inspect.signature`` and editors that ask the running interpreter show;
    the call itself still goes through ``**kwargs`` and :meth:`Parametrized.set_param` (which
    names an unknown parameter and the closest valid ones)."""
    sig = inspect.signature(func)
    kept = [q for q in sig.parameters.values() if q.name != "self"]
    if not any(q.kind is inspect.Parameter.VAR_KEYWORD for q in kept):
        return sig.replace(parameters=kept)
    kept = [q for q in kept if q.kind is not inspect.Parameter.VAR_KEYWORD]
    taken = {q.name for q in kept}
    added = [inspect.Parameter(name, inspect.Parameter.KEYWORD_ONLY, default=p.default, annotation=_annotation(p))
             for name, p in params.items() if name not in taken]
    return sig.replace(parameters=kept + added)


def params_doc(params: dict[str, Param], indent: str = "    ") -> str:
    """A docstring section listing the declared Params: name, default, valid values, doc."""
    if not params:
        return ""
    lines = ["Parameters (keyword arguments; in presets ``<swarm>.<behavior>.<name>``):", ""]
    for name, p in params.items():
        lines.append(f"{indent}{name} = {_fmt(p.default)}  ({p.describe()})")
        if p.doc:
            lines.append(f"{indent}{indent}{p.doc}")
    return "\n".join(lines)


def with_params_doc(doc: str | None, params: dict[str, Param]) -> str:
    """``doc`` (a class docstring) followed by :func:`params_doc`, indented as ``doc`` is."""
    doc = inspect.cleandoc(doc or "")
    section = params_doc(params)
    return f"{doc}\n\n{section}" if doc and section else doc or section


class Bound:
    """Marks a value read from a sketch's Param so that behaviors can follow it.

    The one rule of linking: a sketch Param read as ``self.<name>`` inside the sketch and given
    *unchanged* to a behavior parameter, as a constructor keyword (``b.Fluid(stiffness=self.stiffness)``)
    or by assignment (``fluid.stiffness = self.stiffness``), links the two: when the sketch
    parameter changes (live window, preset, OSC), the behavior follows without a rebuild.
    Anything computed from it is a copy taken once: ``float(self.x)``, ``2 * self.x``,
    ``self.x + 1``. :func:`link` says "linked" in the code and refuses a value that cannot link;
    ``Sketch.linked(name)`` lists what follows a sketch parameter.
    """

    __slots__ = ()
    owner: Any
    param_name: str


def link(value: Any) -> Any:
    """``value``, which must be a sketch Param read as ``self.<name>``: the behavior parameter it is
    given to follows that sketch parameter (see :class:`Bound` for the rule). A plain value
    (a number, ``float(self.x)``, ``2 * self.x``) raises :class:`ParamError`: it would be a copy."""
    if not isinstance(value, Bound):
        raise ParamError(f"link({_fmt(value)}): only a sketch parameter read as self.<name> can be linked "
                         f"(this is {_kind_of(value)}, a copy); pass self.<name> itself")
    return value


def _bound_type(base: type) -> type:
    return type(f"Bound{base.__name__.title()}", (base, Bound),
                {"__reduce__": lambda self: (base, (base(self),))})


_BOUND_TYPES = {float: _bound_type(float), int: _bound_type(int), str: _bound_type(str),
                tuple: _bound_type(tuple)}


def bind_value(value: Any, owner: Any, name: str) -> Any:
    """Wrap ``value`` so that it remembers which parameter it came from."""
    t = _BOUND_TYPES.get(type(value))
    if t is None:
        return value
    out = t(value)
    out.owner = owner
    out.param_name = name
    return out


def plain(value: Any) -> Any:
    """Strip a :class:`Bound` wrapper."""
    if isinstance(value, Bound):
        for base in (float, int, str, tuple):
            if isinstance(value, base):
                return base(value)
    return value


class Parametrized:
    """A thing with declared Params (behaviors, sketches, settings groups).

    ``Thing(name=value, ...)`` overrides defaults; unknown names raise
    :class:`ParamError` with the closest valid names.
    """

    #: prefix used in error messages and key paths (e.g. ``fluid.sph``)
    param_prefix: str = ""

    def __init__(self, **values: Any):
        self._values: dict[str, Any] = {}
        self._listeners: list = []
        decl = self.params()
        for name, p in decl.items():
            self._values[name] = p.default
        for name, value in values.items():
            self.set_param(name, value)

    @classmethod
    def params(cls) -> dict[str, Param]:
        return declared_params(cls)

    def _key(self, name: str) -> str:
        return f"{self.param_prefix}.{name}" if self.param_prefix else name

    def _get_param(self, name: str) -> Any:
        return self._values[name]

    def raw(self, name: str) -> Any:
        """The stored value of parameter ``name``: validated, plain (never the linking wrapper
        that a sketch's attribute read gives), what presets save and sliders show."""
        try:
            return self._values[name]
        except KeyError:
            raise ParamError(f"unknown parameter {self._key(name)!r} of {type(self).__name__}; "
                             f"{did_you_mean(name, self.params())}") from None

    def set_param(self, name: str, value: Any) -> None:
        decl = self.params()
        if name not in decl:
            raise ParamError(f"unknown parameter {self._key(name)!r} of {type(self).__name__}; "
                             f"{did_you_mean(name, decl)}")
        if isinstance(value, Bound):
            src_owner, src_name = value.owner, value.param_name
            links = src_owner._links.setdefault(src_name, [])
            if not any(b is self and n == name for b, n in links):
                links.append((self, name))
        value = decl[name].validate(plain(value), self._key(name))
        old = self._values.get(name)
        self._values[name] = value
        if old != value:
            for fn in self._listeners:
                fn(name, value)

    def param_values(self) -> dict[str, Any]:
        return dict(self._values)
