"""Behavior: one concept of the swarm's life, as kernel passes over the whole swarm.

ISO's behaviors act agent by agent; the ISO report (section 5.1) found SPH to be a
*global* behavior that must run data-parallel. Here every behavior is a few
Taichi kernel launches over all agents of its swarm. A behavior

* declares its :class:`~isoflow.params.Param` s once (defaults, ranges, docs);
  their current values are passed to its kernels as arguments each step;
* says which swarm parameters it ``reads`` and ``writes`` (documentation,
  and checked: a behavior that needs ``hunger`` fails clearly if the swarm has none);
* may ask its swarm's space for a neighbour radius (``neighbor_radius()``);
* takes part in the step through hooks, in stack order:

  ``before_step(dt)``   add or remove agents (emitters)
  ``apply(dt)``         accumulate accelerations into ``acc`` (forces)
  ``after_step(dt)``    correct positions/velocities after integration (constraints)

  and offers bounds for the adaptive time step (``dt_limit``, ``length_scale``)
  and, for forces that are the same for every agent (gravity), a
  ``uniform_acceleration()`` that the integrator folds into its kick.
"""
from __future__ import annotations

import math
import re
from typing import TYPE_CHECKING, Any

from ..errors import ParamError
from ..params import Parametrized, params_signature, with_params_doc

if TYPE_CHECKING:
    from ..stage import Stage
    from ..swarm import Swarm


def snake(name: str) -> str:
    return re.sub(r"(?<!^)(?=[A-Z])", "_", name).lower()


class Behavior(Parametrized):
    """Base class of every behavior. Subclasses declare Params as class attributes."""

    #: swarm parameters this behavior reads / writes (names of swarm attrs)
    reads: tuple[str, ...] = ()
    writes: tuple[str, ...] = ()
    #: parameters the behavior adds to its swarm when attached: name -> (dim, default)
    adds: dict[str, tuple[int, Any]] = {}
    #: default name in the stack (and in key paths swarm.<name>.param)
    default_name: str | None = None

    def __init_subclass__(cls, **kw: Any) -> None:
        """Give every behavior class, built in or written in a sketch, a signature and a
        docstring section made from its declared Params (``help(b.Flock)``,
        ``inspect.signature(b.Flock)``); the constructor still takes ``**params``."""
        super().__init_subclass__(**kw)
        params = cls.params()
        cls.__signature__ = params_signature(cls.__init__, params)
        own = cls.__dict__.get("__doc__")
        cls.__doc__ = with_params_doc(own, params)

    def __init__(self, name: str | None = None, enabled: bool = True, **params: Any):
        self.name = name or self.default_name or snake(type(self).__name__)
        if not self.name.isidentifier():
            raise ParamError(f"behavior name {self.name!r} must be a Python-style identifier")
        self.enabled = enabled
        self.swarm: "Swarm | None" = None
        super().__init__(**params)

    @property
    def param_prefix(self) -> str:  # type: ignore[override]
        return f"{self.swarm.name}.{self.name}" if self.swarm is not None else self.name

    @property
    def stage(self) -> "Stage | None":
        return self.swarm.stage if self.swarm is not None else None

    # -- life cycle ----------------------------------------------------------
    def attach(self, swarm: "Swarm") -> None:
        self.swarm = swarm
        for nm, (dim, default) in self.adds.items():
            swarm.add_param(nm, dim, default)
        missing = [r for r in self.reads + self.writes if r not in swarm.attrs]
        if missing:
            raise ParamError(f"behavior {self.param_prefix!r} needs swarm parameter(s) "
                             f"{', '.join(missing)} that swarm {swarm.name!r} does not have; "
                             f"add them with swarm.add_param(...)")
        self.on_attach()
        if swarm.stage is not None:
            swarm.stage.mark_dirty()

    def detach(self) -> None:
        if self.swarm is not None and self.swarm.space is not None:
            self.swarm.space.need(f"{self.swarm.name}.{self.name}", None)
        self.swarm = None

    def on_attach(self) -> None:
        """Allocate what the behavior needs once its swarm is known."""

    # -- step hooks ----------------------------------------------------------
    def neighbor_radius(self) -> float | None:
        """Neighbour search radius in the swarm's space, or None."""
        return None

    def length_scale(self) -> float | None:
        """A length no agent should cross in one step (CFL), or None."""
        return None

    def dt_limit(self, vmax: float, amax: float) -> float:
        """Largest stable time step given the swarm's max speed and acceleration."""
        return math.inf

    def dt_limit_name(self, vmax: float, amax: float) -> str:
        """What :meth:`dt_limit` bounds, for messages ("sound speed bound", "viscous bound")."""
        return "step bound"

    def uniform_acceleration(self):
        """An acceleration (3-tuple) applied to every agent, folded into the integrator."""
        return None

    def before_step(self, dt: float) -> None:
        pass

    def apply(self, dt: float) -> None:
        pass

    def after_step(self, dt: float) -> None:
        pass

    def __repr__(self) -> str:
        vals = ", ".join(f"{k}={v!r}" for k, v in self.param_values().items())
        return f"{type(self).__name__}({self.name!r}, {vals})"
