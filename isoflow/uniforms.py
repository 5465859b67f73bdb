"""Uniform blocks: a behavior's parameter values as one small f32 array on the device.

Passing Taichi structs or vectors to a kernel costs tens of microseconds of
Python per launch (measured: a struct ~75 us, a vec3 ~30 us, a scalar ~2 us,
an ndarray ~7 us on this 2-core machine). A behavior therefore keeps its
values in one ndarray that is rewritten only when a value changed, and kernels
read ``u[OFFSET]``. Changing a parameter never recompiles anything.

The offsets are not numbered by hand: a :class:`UniformLayout` lists the Params a
behavior's kernels read (widths and encodings from each Param) and the values it
derives from them (:class:`Derived`), in one place after the behavior's class, and
kernels read ``u[U.name]`` (see ``U`` in :mod:`isoflow.behaviors.fluid` and
:mod:`isoflow.behaviors.flock`), as shaders' uniforms are laid out from their Params
(:class:`isoflow.render.shading.Shader`).
"""
import numpy as np
import taichi as ti


class Uniforms:
    """A fixed-size f32 array mirrored on the device, uploaded when it changes."""

    def __init__(self, size: "int | UniformLayout" = 64):
        if isinstance(size, UniformLayout):
            size = size.block_size
        self.host = np.zeros(size, np.float32)
        self.device = ti.ndarray(ti.f32, size)
        self._uploaded = None

    def set(self, offset: int, values) -> None:
        vals = np.atleast_1d(np.asarray(values, np.float32))
        self.host[offset:offset + len(vals)] = vals

    def sync(self):
        """Upload if changed; returns the device array for kernel arguments."""
        if self._uploaded is None or not np.array_equal(self._uploaded, self.host):
            self.device.from_numpy(self.host)
            self._uploaded = self.host.copy()
        return self.device


class Derived:
    """An entry of a :class:`UniformLayout` that is not one of the owner's Params: a value the
    behavior computes (``cos_fov`` from ``fov``), or one another behavior writes into the block
    (``writer``: the boundary methods' values in the fluid's block)."""

    __slots__ = ("name", "width", "doc", "writer")

    def __init__(self, name: str, width: int = 1, doc: str = "", writer: str = ""):
        self.name, self.width, self.doc, self.writer = name, int(width), doc, writer


class UniformLayout:
    """Where each value sits in a behavior's uniform block, generated in one place.

    ``entries`` lists, in order, names of the owner's Params (their width and encoding come
    from the Param: a vector one slot per component, a choice its index, a bool 0 or 1, a
    number itself) and :class:`Derived` entries. Each entry's offset is an attribute of the
    layout, read by kernels as ``u[U.rest_density]`` (a Python int at compile time: nothing
    is looked up per launch). :meth:`pack` writes the owner's Params and the derived values it
    is given; :meth:`put` writes entries by name. Offsets are assigned consecutively from
    ``start``; the block is ``size`` floats (checked).
    """

    def __init__(self, owner: type, entries, *, size: int, start: int = 0):
        from .params import declared_params
        params = declared_params(owner)
        self._owner = owner.__name__
        self._entries: dict[str, tuple[int, int, object]] = {}   # name -> (offset, width, Param or Derived)
        off = start
        for e in entries:
            if isinstance(e, Derived):
                name, width, what = e.name, e.width, e
            else:
                if e not in params:
                    raise ValueError(f"uniform layout of {self._owner}: {e!r} is neither one of its Params "
                                     f"({', '.join(params)}) nor a Derived entry")
                name, what = e, params[e]
                width = what.length if what.kind == "vec" else 1
            if name in self._entries or name.startswith("_") or hasattr(type(self), name):
                raise ValueError(f"uniform layout of {self._owner}: entry {name!r} is given twice, starts with _ or "
                                 f"hides a method of the layout")
            self._entries[name] = (off, width, what)
            setattr(self, name, off)
            off += width
        if off > size:
            raise ValueError(f"uniform layout of {self._owner}: {off - start} floats from offset {start} "
                             f"do not fit its block of {size}")
        self._size, self._end = size, off

    @property
    def block_size(self) -> int:
        """The block's length in floats (what :class:`Uniforms` allocates)."""
        return self._size

    @property
    def end(self) -> int:
        """The first offset after the last entry."""
        return self._end

    def names(self) -> list[str]:
        return list(self._entries)

    def width(self, name: str) -> int:
        return self._entries[name][1]

    def put(self, uniforms: Uniforms, **values) -> None:
        """Write entries by name: ``U.put(u, mirror_friction=2.0)`` (a choice as its index, a
        bool as 0 or 1, a vector's components in order)."""
        host = uniforms.host
        for name, v in values.items():
            entry = self._entries.get(name)
            if entry is None:
                from .params import did_you_mean
                raise KeyError(f"uniform layout of {self._owner} has no entry {name!r}; "
                               f"{did_you_mean(name, self._entries)}")
            off, width, what = entry
            if getattr(what, "kind", None) == "str":
                v = what.choices.index(v)
            if width == 1:
                host[off] = v
            else:
                vals = np.asarray(v, np.float64).ravel()
                if vals.size != width:
                    raise ValueError(f"uniform {self._owner}.{name}: {vals.size} values for {width} slots")
                host[off:off + width] = vals

    def pack(self, uniforms: Uniforms, owner, **derived) -> None:
        """Write every Param entry from ``owner``'s values and every Derived entry of the owner
        (those without a ``writer``) from ``derived``; an entry left out is an error.

        Runs every substep for the fluid: a plan made once, one store per entry (~2 us for
        the fluid's block, against ~10 us through :meth:`put`)."""
        plan = self.__dict__.get("_plan")
        if plan is None:
            plan = self._plan = self._make_plan()
        params, own = plan
        host = uniforms.host
        values = owner.param_values()
        for name, off, width, kind, choices in params:
            v = values[name]
            if kind == "str":
                host[off] = choices.index(v)
            elif kind == "bool":
                host[off] = 1.0 if v else 0.0
            elif width == 1:
                host[off] = v
            else:
                host[off:off + width] = v
        for name, off, width in own:
            if name not in derived:
                raise KeyError(f"uniform layout of {self._owner}: derived entry {name!r} not given to pack()")
            v = derived[name]
            if width == 1:
                host[off] = v
            elif len(v) != width:
                raise ValueError(f"uniform {self._owner}.{name}: {len(v)} values for {width} slots")
            else:
                host[off:off + width] = v
        if len(derived) != len(own):
            extra = sorted(set(derived) - {name for name, _o, _w in own})
            raise KeyError(f"uniform layout of {self._owner}: pack() given {', '.join(extra)}, which are not "
                           f"its own derived entries")

    def _make_plan(self):
        from .params import Param
        params, own = [], []
        for name, (off, width, what) in self._entries.items():
            if isinstance(what, Param):
                params.append((name, off, width, what.kind, what.choices))
            elif not what.writer:
                own.append((name, off, width))
        return tuple(params), tuple(own)

    def describe(self) -> list[tuple[str, int, int, str]]:
        """(name, offset, width, what) rows: the block's documentation."""
        from .params import Param
        out = []
        for name, (off, width, what) in self._entries.items():
            if isinstance(what, Param):
                doc = f"Param: {what.doc}"
            else:
                doc = (f"written by {what.writer}: " if what.writer else "derived: ") + what.doc
            out.append((name, off, width, doc))
        return out

    def __repr__(self) -> str:
        return f"UniformLayout({self._owner}: " + ", ".join(
            f"{n}@{o}" + (f"+{w}" if w > 1 else "") for n, (o, w, _) in self._entries.items()) + ")"
