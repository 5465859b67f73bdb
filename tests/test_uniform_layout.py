"""Uniform blocks laid out from the behaviors' Params (isoflow.uniforms.UniformLayout)."""
import math

import numpy as np
import pytest
import taichi as ti

from isoflow import Param, Stage, behaviors as b
from isoflow.behaviors import fluid, flock
from isoflow.behaviors.solvers import incompressible
from isoflow.kernels import coefficient_values
from isoflow.swarm import ACC, ND3
from isoflow.uniforms import Derived, UniformLayout, Uniforms


def entries(layout):
    return [(name, off, width) for name, off, width, _doc in layout.describe()]


def test_the_fluid_block_is_consecutive_from_its_params_and_fits_before_the_implicit_solvers():
    U = fluid.U
    rows = entries(U)
    assert rows[0] == ("kernel", 0, 6)
    for (_, off, width), (_, nxt, _) in zip(rows, rows[1:]):
        assert nxt == off + width                          # no gaps, no overlaps
    params = b.Fluid.params()
    for name in ("rest_density", "stiffness", "gamma", "eos", "clamp_pressure", "viscosity"):
        assert name in params and U.width(name) == 1
    assert U.end <= U.block_size == fluid.U_SIZE <= incompressible.U_XSPH   # the solvers' values come after
    # each boundary method's entries say who writes them
    docs = {name: doc for name, _o, _w, doc in U.describe()}
    assert docs["mirror_friction"].startswith("written by MirrorParticles")
    assert docs["stiffness"] == "Param: " + params["stiffness"].doc


def test_fluid_pack_writes_each_param_at_its_offset():
    f = b.Fluid(smoothing=0.25, rest_density=998.0, stiffness=3.0, gamma=5.0, eos="linear", viscosity=0.5,
                clamp_pressure=False, gradient_correction=False)
    f._write_uniforms()
    h = f.uniforms.host
    U = fluid.U
    assert h[U.kernel:U.kernel + 6].tolist() == np.float32(coefficient_values(0.25)).tolist()
    got = [h[U.rest_density], h[U.stiffness], h[U.gamma], h[U.eos], h[U.clamp_pressure], h[U.viscosity],
           h[U.gradient_factor]]
    assert got == [np.float32(998.0), 3.0, 5.0, 0.0, 0.0, 0.5, 1.0]    # eos "linear" is choice 0
    f.eos, f.clamp_pressure = "tait", True
    f._write_uniforms()
    assert (h[U.eos], h[U.clamp_pressure]) == (1.0, 1.0)


def test_flock_pack_vectors_choices_bools_and_derived_values():
    fl = b.Flock(seek_target=(1.0, 2.0, 3.0), seek=0.5, world="wrap", bounds_lo=(-2, -2, -2), bounds_hi=(2, 2, 2),
                 fov=180.0, hard_wall=False, color_by="heading", color_fast=(0.1, 0.2, 0.3))
    fl._write_uniforms()
    h, U = fl.uniforms.host, flock.U
    assert h[U.seek_target:U.seek_target + 3].tolist() == [1.0, 2.0, 3.0] and h[U.seek] == 0.5
    assert h[U.world] == 2.0 and h[U.color_by] == 2.0 and h[U.hard_wall] == 0.0 and h[U.has_sdf] == 0.0
    assert h[U.bounds_hi:U.bounds_hi + 3].tolist() == [2.0, 2.0, 2.0]
    assert h[U.color_fast:U.color_fast + 3].tolist() == np.float32([0.1, 0.2, 0.3]).tolist()
    assert h[U.cos_fov] == np.float32(math.cos(math.radians(90.0)))
    assert h[U.reach] == np.float32(0.15)                  # the largest weighted radius (cohesion)
    assert "seed" not in U.names() and "fov" not in U.names()
    assert U.end <= U.block_size


def test_layout_errors_name_the_owner_and_the_entry():
    class Thing(b.Behavior):
        speed = Param(1.0)
        where = Param((0.0, 0.0, 0.0))

    with pytest.raises(ValueError, match=r"uniform layout of Thing: 'sped' is neither one of its Params \(speed, where\)"):
        UniformLayout(Thing, ["sped"], size=4)
    with pytest.raises(ValueError, match=r"uniform layout of Thing: 5 floats from offset 0 do not fit its block of 4"):
        UniformLayout(Thing, ["speed", "where", Derived("twice")], size=4)
    with pytest.raises(ValueError, match=r"entry 'speed' is given twice"):
        UniformLayout(Thing, ["speed", Derived("speed")], size=4)
    U = UniformLayout(Thing, ["where", "speed", Derived("twice")], size=8)
    assert (U.where, U.speed, U.twice, U.end) == (0, 3, 4, 5)
    u = Uniforms(U)
    assert u.host.shape == (8,)
    with pytest.raises(KeyError, match=r"derived entry 'twice' not given to pack"):
        U.pack(u, Thing())
    with pytest.raises(KeyError, match=r"has no entry 'spede'; did you mean 'speed'"):
        U.put(u, spede=2.0)
    with pytest.raises(ValueError, match=r"uniform Thing.where: 2 values for 3 slots"):
        U.put(u, where=(1.0, 2.0))
    U.pack(u, Thing(speed=2.0, where=(1, 2, 3)), twice=4.0)
    assert u.host.tolist() == [1.0, 2.0, 3.0, 2.0, 4.0, 0.0, 0.0, 0.0]


@ti.kernel
def _push(f3: ND3, n: ti.i32, u: fluid.UNI):
    for i in range(n):
        f3[ACC, i] += ti.math.vec3(u[PUSH.direction], u[PUSH.direction + 1], u[PUSH.direction + 2]) * u[PUSH.scaled]


class Push(b.Behavior):
    """A behavior of this test with its own generated block, read by name in its kernel."""
    writes = ("acc",)
    direction = Param((1.0, 0.0, 0.0))
    strength = Param(2.0)

    def __init__(self, name=None, enabled=True, **params):
        super().__init__(name, enabled, **params)
        self.uniforms = Uniforms(PUSH)

    def apply(self, dt):
        PUSH.pack(self.uniforms, self, scaled=3.0 * self.strength)
        _push(self.swarm.f3, self.swarm.n, self.uniforms.sync())


PUSH = UniformLayout(Push, ["direction", "strength", Derived("scaled")], size=8)


def test_a_behavior_of_ones_own_reads_its_generated_block_in_a_kernel():
    st = Stage()
    s = st.swarm("dots", 4, space=None)
    s.add_points(np.zeros((4, 3)))
    s.behave(Push(direction=(0.0, 1.0, 0.0), strength=0.5))
    st.step(0.1)
    v = s.get("vel")
    assert np.allclose(v[:, 1], 0.15) and np.allclose(v[:, [0, 2]], 0.0)   # a = 1.5 along y for 0.1 s
