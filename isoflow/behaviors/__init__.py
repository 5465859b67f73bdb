"""Behaviors: stack them on a swarm with ``swarm.behave(...)``."""
from .base import Behavior
from .fluid import Fluid
from .forces import Gravity, Spring

__all__ = ["Behavior", "Fluid", "Gravity", "Spring"]
