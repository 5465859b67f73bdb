"""Behaviors: stack them on a swarm with ``swarm.behave(...)``."""
from .base import Behavior
from .fluid import Fluid
from .forces import Gravity, Spring

__all__ = ["Behavior", "Fluid", "Gravity", "Spring"]

# flocking, force fields, forces, emitters, interactions between swarms
from .forces import Attractor, Damping, Drag, Jitter, Repulsor, SpeedLimit
from .flock import DistanceGrid, Flock
from .field import ForceField, StirField, VectorGrid
from .emitter import Emitter, KillVolume
from .couple import AvoidSwarm, CarriedByFluid

__all__ += ["Attractor", "Damping", "Drag", "Jitter", "Repulsor", "SpeedLimit", "DistanceGrid", "Flock",
            "ForceField", "StirField", "VectorGrid", "Emitter", "KillVolume", "AvoidSwarm", "CarriedByFluid"]

# pressure solvers picked by name: b.solver("dfsph", smoothing=h, ...)
from .solvers import DFSPH, PBF, SOLVERS, solver

__all__ += ["DFSPH", "PBF", "SOLVERS", "solver"]
