"""Uniform blocks: a behavior's parameter values as one small f32 array on the device.

Passing Taichi structs or vectors to a kernel costs tens of microseconds of
Python per launch (measured: a struct ~75 us, a vec3 ~30 us, a scalar ~2 us,
an ndarray ~7 us on this 2-core machine). A behavior therefore keeps its
values in one ndarray that is rewritten only when a value changed, and kernels
read ``u[OFFSET]``. Changing a parameter never recompiles anything.
"""
import numpy as np
import taichi as ti


class Uniforms:
    """A fixed-size f32 array mirrored on the device, uploaded when it changes."""

    def __init__(self, size: int = 64):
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
