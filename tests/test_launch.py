"""The cached kernel launch (isoflow.launch): same results and errors as Taichi's own path."""
import os
import subprocess
import sys

import numpy as np
import pytest
import taichi as ti

import isoflow
from isoflow.launch import cached

isoflow.init("cpu")

ND1 = ti.types.ndarray(dtype=ti.f32, ndim=1)
ND3 = ti.types.ndarray(dtype=ti.math.vec3, ndim=1)


@ti.kernel
def _axpy(x: ND1, y: ND1, n: ti.i32, a: ti.f32, twice: ti.template()) -> (ti.f32, ti.i32):
    s = 0.0
    for i in range(n):
        v = a * x[i] + y[i]
        if ti.static(twice):
            v *= 2.0
        y[i] = v
        s += v
    return s, n


@ti.kernel
def _into_field(x: ND1, f: ti.template()):
    for i in range(x.shape[0]):
        f[i] = x[i]


def arrays(n=16):
    x = ti.ndarray(ti.f32, n)
    y = ti.ndarray(ti.f32, n)
    x.from_numpy(np.arange(n, dtype=np.float32))
    y.from_numpy(np.ones(n, np.float32))
    return x, y


def test_cached_launch_matches_taichi_for_every_template_value_and_return():
    fast = cached(_axpy)
    for twice in (False, True, False):
        for call in range(3):  # the first call of a key goes through Taichi, the later ones not
            xa, ya = arrays()
            xb, yb = arrays()
            ra = _axpy(xa, ya, 12, 0.5 + call, twice)
            rb = fast(xb, yb, 12, 0.5 + call, twice)
            assert ra == rb
            assert type(ra) is type(rb) and isinstance(rb[1], int)
            np.testing.assert_array_equal(ya.to_numpy(), yb.to_numpy())


def test_fields_numpy_arrays_and_keywords_take_taichi_path():
    fast = cached(_into_field)
    f = ti.field(ti.f32, 16)
    x, _ = arrays()
    for _ in range(2):
        fast(x, f)
    np.testing.assert_array_equal(f.to_numpy(), x.to_numpy())
    g = ti.field(ti.f32, 16)
    fast(np.full(16, 3.0, np.float32), g)        # an external array
    assert (g.to_numpy() == 3.0).all()
    fast(x=x, f=g)
    np.testing.assert_array_equal(g.to_numpy(), x.to_numpy())


def test_wrong_argument_after_caching_still_gets_taichis_error():
    fast = cached(_axpy)
    x, y = arrays()
    fast(x, y, 4, 1.0, False)
    fast(x, y, 4, 1.0, False)
    wrong = ti.ndarray(ti.i32, 16)
    with pytest.raises(Exception, match="(?i)dtype|type"):
        fast(wrong, y, 4, 1.0, False)
    with pytest.raises(Exception):
        fast(x, y, 4, 1.0)                      # a missing argument


STATE = """
import hashlib, numpy as np, isoflow
from isoflow import Stage, behaviors as b
from isoflow.behaviors.boundary import WallWeights
from isoflow.behaviors.fluid import block_mass
from isoflow.geometry import Box
isoflow.init("cpu")
st = Stage()
st.space("space", bounds=((0, 0, 0), (1, 1, 0.5)))
f = st.swarm("fluid", 1200)
f.add_block(origin=(0.05, 0.05, 0.05), size=(0.4, 0.5, 0.3), spacing=0.05, mass=block_mass(1000.0, 0.05, 0.1))
f.behave(b.Fluid(smoothing=0.1, viscosity=5.0), b.Gravity(), WallWeights(Box(size=(1, 1, 0.5), center=(0.5, 0.5, 0.25))))
for _ in range(3):
    st.step(1 / 60)
h = hashlib.sha1()
for k in ("pos", "vel", "density", "pressure", "acc"):
    h.update(np.ascontiguousarray(f.get(k)).tobytes())
print(h.hexdigest(), st.substeps)
"""


def test_a_simulation_is_bit_identical_with_the_cache_off():
    out = []
    for flag in ("1", "0"):
        env = dict(os.environ, ISOFLOW_CACHED_LAUNCH=flag)
        r = subprocess.run([sys.executable, "-c", STATE], env=env, capture_output=True, text=True, timeout=600)
        assert r.returncode == 0, r.stderr[-2000:]
        out.append(r.stdout.split()[-2:])
    assert out[0] == out[1]
