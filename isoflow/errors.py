"""Errors that isoflow shows to artists.

Every error a user can cause (a malformed preset, an unknown parameter, an
impossible value, a mesh that will not load, a simulation that blows up) is an
:class:`IsoflowError`. The command line prints its message as the last line and
exits non-zero; nothing else is printed unless ``--traceback`` is given.
"""
from __future__ import annotations


class IsoflowError(Exception):
    """Base class of every error caused by the user's input or set-up."""


class ParamError(IsoflowError, ValueError):
    """A parameter value is of the wrong type, out of range, or unknown."""


class PresetError(IsoflowError):
    """A preset file cannot be read, or names something that does not exist."""


class SketchError(IsoflowError):
    """A sketch file cannot be loaded, or its setup()/draw() failed."""


class GeometryError(IsoflowError):
    """A container or collider cannot be built (bad mesh, not watertight, ...)."""


class RenderError(IsoflowError):
    """Rendering or writing the output failed (no Vulkan, bad output path, ...)."""


class SimulationBlowUp(IsoflowError):
    """The simulation produced NaN/inf or velocities beyond any stable bound."""


class Interrupted(KeyboardInterrupt):
    """SIGTERM or SIGHUP during a render, handled like Ctrl-C (``signum`` says which);
    ``isoflow render`` installs the handlers that raise it (see :func:`raise_on_signals`)."""

    def __init__(self, signum: int):
        super().__init__(signum)
        self.signum = int(signum)


class UsageError(PresetError):
    """A malformed command line (``--set novalue``): exits 2 like argparse's usage errors."""


def raise_on_signals():
    """Make SIGTERM and SIGHUP raise :class:`Interrupted` in the main thread (where they
    exist); returns a function that restores the previous handlers."""
    import signal

    def handler(signum, frame):
        raise Interrupted(signum)

    old = {}
    for name in ("SIGTERM", "SIGHUP"):
        sig = getattr(signal, name, None)
        if sig is None:
            continue
        try:
            old[sig] = signal.signal(sig, handler)
        except (ValueError, OSError):   # not the main thread
            pass

    def restore():
        for sig, h in old.items():
            signal.signal(sig, h)
    return restore
