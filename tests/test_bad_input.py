"""Bad input ends in one clear line and leaves nothing behind: interrupted and failed renders,
full disks, meshes that are not UTF-8, bad seeds and values, memory estimates, the blow-up advice.

(An empty swarm's export is in test_render_export.py, a preset naming a file in test_install.py.)
"""
import errno
import os
import re
import signal
import tomllib
from pathlib import Path

import imageio.v3 as iio
import numpy as np
import pytest

from isoflow import memory
from isoflow.cli import main
from isoflow.errors import ParamError, RenderError, SketchError
from isoflow.params import Param
from isoflow.render import open_output
from isoflow.runner import Runner

ROOT = Path(__file__).resolve().parents[1]

SKETCH = '''\
"""Dots; it misbehaves on request at frame `at`."""
import os
import signal
import sys

from isoflow import Param, Sketch


class Dots(Sketch):
    """Dots."""

    at = Param(-1, min=-1, max=100)
    sig = Param(0, min=0, max=64, doc="send this signal to itself at frame `at`")
    exit = Param(False, doc="sys.exit(0) at frame `at`")
    fail = Param(False, doc="raise at frame `at`")
    defaults = {"render.width": 64, "render.height": 48, "render.backend": "raster", "render.frames": 6}

    def setup(self):
        self.dots = self.swarm("dots", 8, space=None)
        self.dots.add_points([(0.0, 0.0, 0.0), (0.3, 0.2, 0.0)], velocities=(0.5, 0.0, 0.0))

    def draw(self, frame):
        if frame == self.at:
            if self.sig:
                os.kill(os.getpid(), int(self.sig))
            if self.exit:
                sys.exit(0)
            if self.fail:
                raise RuntimeError("boom")
        self.particles(self.dots)
'''


@pytest.fixture
def dots(tmp_path):
    p = tmp_path / "dots.py"
    p.write_text(SKETCH)
    return p


def run(capsys, *args):
    rc = main([str(a) for a in args])
    out, err = capsys.readouterr()
    lines = [ln for ln in err.strip().splitlines() if ln.strip()]
    return rc, out, lines[-1] if lines else ""


def hidden(folder: Path) -> list:
    return sorted(p.name for p in Path(folder).rglob("*") if p.name.startswith(".") or ".partial" in p.name)


# 1 -------------------------------------------------------------------------------------------------
def test_png_frames_replace_an_earlier_render_whole(capsys, tmp_path, dots):
    out = tmp_path / "frames"
    assert run(capsys, "render", dots, "-q", "-o", out)[0] == 0
    assert sorted(f.name for f in out.iterdir()) == [f"frame_{i:05d}.png" for i in range(6)]
    (out / "notes.txt").write_text("mine")
    before = {f.name: f.read_bytes() for f in out.iterdir()}
    # a failed render leaves the earlier frames exactly as they were
    rc, _, last = run(capsys, "render", dots, "--set", "at=3", "--set", "fail=true", "-q", "-o", out)
    assert rc == 1 and "draw(3) failed: RuntimeError: boom" in last
    assert {f.name: f.read_bytes() for f in out.iterdir()} == before and hidden(tmp_path) == []
    # a shorter render leaves exactly its own frames (and the user's other files)
    assert run(capsys, "render", dots, "--frames", "2", "-q", "-o", out)[0] == 0
    assert sorted(f.name for f in out.iterdir()) == ["frame_00000.png", "frame_00001.png", "notes.txt"]
    assert hidden(tmp_path) == []


# 4 -------------------------------------------------------------------------------------------------
@pytest.mark.parametrize("sig, code, name", [(signal.SIGTERM, 143, "SIGTERM"), (signal.SIGHUP, 129, "SIGHUP")])
def test_sigterm_and_sighup_finish_a_shorter_video(capsys, tmp_path, dots, sig, code, name):
    out = tmp_path / "v.mp4"
    before = signal.getsignal(sig)       # SIG_DFL, or what an earlier test's library left (ray.init sets SIGTERM's)
    rc, stdout, last = run(capsys, "render", dots, "--set", "at=2", "--set", f"sig={int(sig)}", "-q", "-o", out)
    assert rc == code
    assert last == f"isoflow: interrupted by {name}: wrote 2 frames to {out} (a valid, shorter video)"
    assert iio.imread(out, index=None).shape == (2, 48, 64, 3)
    assert hidden(tmp_path) == [] and "wrote" not in stdout
    assert signal.getsignal(sig) == before                  # the handler is put back


def test_sigterm_before_the_first_frame_leaves_nothing(capsys, tmp_path, dots):
    out = tmp_path / "v.mp4"
    rc, _, last = run(capsys, "render", dots, "--set", "at=0", "--set", f"sig={int(signal.SIGTERM)}", "-q",
                      "-o", out)
    assert rc == 143 and last == "isoflow: interrupted by SIGTERM before the first frame was done; nothing written"
    assert list(tmp_path.iterdir()) == [dots]


# 5 -------------------------------------------------------------------------------------------------
def test_meshes_that_are_not_utf8(tmp_path):
    from isoflow.errors import GeometryError
    from isoflow.geometry import Mesh
    latin = tmp_path / "latin.obj"
    latin.write_bytes(b"# caf\xe9 bowl\n" + (ROOT / "assets" / "bowl.obj").read_bytes())
    assert len(Mesh(latin).mesh.faces) > 1000
    garbage = tmp_path / "garbage.stl"
    garbage.write_bytes(bytes(range(256)) * 40)
    with pytest.raises(GeometryError, match="it holds no triangles"):
        Mesh(garbage)
    # trimesh decodes text files with charset-normalizer: a dependency of isoflow, not an accident
    deps = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["dependencies"]
    assert any(d.startswith("charset-normalizer") for d in deps)


# 6 -------------------------------------------------------------------------------------------------
def test_a_failed_render_leaves_no_ply_files(capsys, tmp_path, dots):
    ply = tmp_path / "ply"
    rc, _, last = run(capsys, "render", dots, "--set", "at=3", "--set", "fail=true", "-q", "-o",
                      tmp_path / "v.mp4", "--export-particles", ply)
    assert rc == 1 and "boom" in last
    assert list(tmp_path.iterdir()) == [dots]
    # a good export, then a failed one: the good one stays; a shorter one replaces it whole
    assert run(capsys, "render", dots, "-q", "-o", tmp_path / "v.mp4", "--export-particles", ply)[0] == 0
    assert sorted(f.name for f in ply.iterdir()) == [f"dots_{i:05d}.ply" for i in range(6)]
    run(capsys, "render", dots, "--set", "at=3", "--set", "fail=true", "-q", "-o", tmp_path / "w.mp4",
        "--export-particles", ply)
    assert sorted(f.name for f in ply.iterdir()) == [f"dots_{i:05d}.ply" for i in range(6)]
    assert run(capsys, "render", dots, "--frames", "2", "-q", "-o", tmp_path / "v.mp4", "--export-particles",
               ply)[0] == 0
    assert sorted(f.name for f in ply.iterdir()) == ["dots_00000.ply", "dots_00001.ply"]
    assert hidden(tmp_path) == []


# 7 -------------------------------------------------------------------------------------------------
@pytest.mark.parametrize("seed, why", [("-1", "-1 is outside [0, 2147483647]"),
                                       ("2147483648", "2147483648 is outside [0, 2147483647]"),
                                       ("x", "'x' is not a whole number")])
def test_bad_seeds_are_usage_errors(capsys, seed, why):
    rc, _, last = run(capsys, "render", "--seed", seed)
    assert rc == 2 and last == f"isoflow render: error: argument --seed: {why}"


# 8 -------------------------------------------------------------------------------------------------
def test_frame_0_shows_evaluated_density_and_the_fluids_rest_density():
    run_ = Runner("two_drops", overrides={"render.width": 32, "render.height": 24})
    fluid = run_.sketch.stage["fluid"]
    run_.draw(0)
    rho = fluid.get("density")
    assert not np.allclose(rho, 1000.0) and np.all(rho > 0)         # not the placeholder
    assert not np.allclose(fluid.get("pressure"), 0.0)
    rho0 = fluid.behaviors["fluid"].rest_density
    assert fluid.reference_density() == pytest.approx(rho0) and rho0 != fluid.rest_density
    # the simulation is the same as without the frame-0 evaluation
    other = Runner("two_drops", overrides={"render.width": 32, "render.height": 24})
    for r in (run_, other):
        r.advance()
    ids = [np.argsort(r.sketch.stage["fluid"].get("id")) for r in (run_, other)]
    assert np.array_equal(run_.sketch.stage["fluid"].positions[ids[0]], other.sketch.stage["fluid"].positions[ids[1]])


# 9 -------------------------------------------------------------------------------------------------
def test_a_fixed_dt_longer_than_a_frame_is_refused(dots):
    with pytest.raises(ParamError) as e:
        Runner(str(dots), sets=["sim.timestep=fixed", "sim.dt=0.1", "render.fps=20"])
    assert str(e.value) == ("sim.dt = 0.1 is longer than one frame of simulated time (sim.speed / render.fps = "
                            "1 / 20 = 0.05 s): frames without a step would freeze the video; give sim.dt <= 0.05, "
                            "or sim.timestep = 'adaptive'")
    Runner(str(dots), sets=["sim.timestep=fixed", "sim.dt=0.05", "render.fps=20"])     # one step a frame: fine
    Runner(str(dots), sets=["sim.timestep=adaptive", "sim.dt=0.1", "render.fps=20"])   # a bound, not a step


# 10 ------------------------------------------------------------------------------------------------
def test_memory_is_estimated_before_allocating(monkeypatch, capsys, tmp_path, dots):
    monkeypatch.setattr(memory, "available_bytes", lambda: 8 * 10 ** 9)
    rc, _, last = run(capsys, "render", dots, "--size", "16384x16384", "-o", tmp_path / "v.mp4")
    assert rc == 1 and last == (
        "isoflow: error: a 16384x16384 frame (render.width, render.height; backend raster) needs about 12.3 GB "
        "of memory, more than this machine can give (8.0 GB available); render smaller (e.g. --size 3840x2160) "
        "or with --backend raster")
    assert list(tmp_path.iterdir()) == [dots]
    from isoflow import Stage
    with pytest.raises(memory.OutOfMemory) as e:
        Stage().swarm("big", 100_000_000)
    assert str(e.value) == ("swarm 'big' with capacity = 100,000,000 needs about 16.0 GB of memory, more than this "
                            "machine can give (8.0 GB available); lower its capacity; at most about 40,000,000 "
                            "agents fit")
    with pytest.raises(memory.OutOfMemory) as e:
        Stage().swarm("huge", 10 ** 9)
    assert str(e.value).startswith("swarm 'huge': capacity = 1,000,000,000 is too large: its arrays would hold "
                                   "12,000,000,000 numbers, more than Taichi's limit 2,147,483,647")
    assert memory.fmt_bytes(10 ** 15 * 3) == "3.0 PB" and memory.fmt_bytes(999) == "999 B"


# 12 ------------------------------------------------------------------------------------------------
def test_a_full_disk_says_so(tmp_path, monkeypatch):
    import shutil
    w = open_output(tmp_path / "v.mp4", 64, 48, 10)
    w.write(np.zeros((48, 64, 3), np.uint8))

    class Gone:                  # ffmpeg died of the full disk: the next frame meets a broken pipe
        def send(self, frame):
            raise BrokenPipeError(errno.EPIPE, "Broken pipe; FFMPEG COMMAND: ffmpeg -y ...")

        def throw(self, *a):
            raise StopIteration

    w._gen = Gone()
    real = shutil.disk_usage
    monkeypatch.setattr(shutil, "disk_usage", lambda p: real(p)._replace(free=0))
    with pytest.raises(RenderError) as e:
        w.write(np.zeros((48, 64, 3), np.uint8))
    assert str(e.value) == f"ffmpeg stopped while writing {tmp_path / 'v.mp4'}: no space left on device"
    assert list(tmp_path.iterdir()) == []


# 13 ------------------------------------------------------------------------------------------------
def test_an_output_whose_parent_is_a_file(capsys, tmp_path, dots):
    (tmp_path / "afile").write_text("x")
    rc, _, last = run(capsys, "render", dots, "-q", "-o", tmp_path / "afile" / "v.mp4")
    assert rc == 1 and last == (f"isoflow: error: cannot write the video {tmp_path / 'afile' / 'v.mp4'}: "
                                f"{tmp_path / 'afile'} is a file, not a folder")
    rc, _, last = run(capsys, "render", dots, "-q", "-o", tmp_path / "afile" / "frames" / "")
    assert rc == 1 and last.endswith(f"{tmp_path / 'afile'} is a file, not a folder")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["afile", "dots.py"]


def test_type_errors_read_as_english():
    msgs = []
    for p, v in ((Param(1), "3"), (Param(1.0), "x"), (Param("a"), 3), (Param(True), 1), (Param(1), [1])):
        with pytest.raises(ParamError) as e:
            p.validate(v, "k")
        msgs.append(str(e.value).split(": ")[1].split(";")[0])
    assert msgs == ["is text", "is text", "is an integer", "is an integer", "is a list"]


def test_set_without_a_value_is_a_usage_error(capsys):
    rc, _, last = run(capsys, "render", "--set", "novalue")
    assert rc == 2 and last == "isoflow: error: --set 'novalue': expected key=value (e.g. --set render.shader=velocity)"


def test_sys_exit_in_draw_is_an_error_and_leaves_nothing(capsys, tmp_path, dots):
    rc, _, last = run(capsys, "render", dots, "--set", "at=2", "--set", "exit=true", "-q", "-o", tmp_path / "v.mp4")
    line = SKETCH.splitlines().index("                sys.exit(0)") + 1
    assert rc == 1 and last == (f"isoflow: error: {dots}: draw(2) called sys.exit(0) (line {line}); a sketch cannot "
                                f"end the program: set render.frames or render.seconds, or raise an error")
    assert list(tmp_path.iterdir()) == [dots]
    with pytest.raises(SketchError, match=r"setup\(\) called sys.exit\(3\)"):
        p = tmp_path / "exits.py"
        p.write_text(SKETCH.replace("        self.dots = self.swarm", "        sys.exit(3)\n        self.dots = self.swarm"))
        Runner(str(p))


@pytest.fixture
def small_disk(tmp_path):
    """A 40 kB tmpfs (root only; skipped where mounting is not allowed): less than the default render
    of 60 frames at 640x480 takes in any format (its MP4 is 97 kB)."""
    import subprocess
    d = tmp_path / "small"
    d.mkdir()
    r = subprocess.run(["mount", "-t", "tmpfs", "-o", "size=40k", "tmpfs", str(d)], capture_output=True)
    if r.returncode != 0:
        pytest.skip("cannot mount a small tmpfs here")
    try:
        yield d
    finally:
        subprocess.run(["umount", str(d)], capture_output=True)


@pytest.mark.parametrize("out, last", [
    ("v.mp4", "isoflow: error: ffmpeg failed to finish {d}/v.mp4: no space left on device"),
    ("v.gif", "isoflow: error: ffmpeg failed to finish {d}/v.gif: no space left on device"),
    ("fr/", "isoflow: error: cannot write {d}/fr/frame_0000N.png: No space left on device")])
def test_a_really_full_disk(capsys, small_disk, out, last):
    """A really full file system (ffmpeg may even exit 0 when it cannot finish the file)."""
    rc, _, line = run(capsys, "render", "--frames", "60", "--size", "640x480", "-q", "-o", f"{small_disk}/{out}")
    assert rc == 1 and re.sub(r"frame_0000\d", "frame_0000N", line) == last.format(d=small_disk)
    assert list(small_disk.iterdir()) == []                   # nothing half-written left


def test_density_shader_compares_with_the_fluids_rest_density():
    """The density shader's default reference is the fluid's rho0, not the swarm's 1000."""
    from isoflow import Stage, behaviors as b
    from isoflow.render import Camera, DrawList, RenderSettings, Renderer
    st = Stage()
    s = st.swarm("f", 20, space=None)
    s.add_points(np.random.default_rng(1).uniform(-0.5, 0.5, (20, 3)), size=0.15)
    s.behave(b.Fluid(smoothing=0.3, rest_density=2.7))
    s.set("density", np.full(20, 2.7 * 1.02))                     # 2% compressed
    assert s.rest_density == 1000.0 and s.reference_density() == pytest.approx(2.7)
    r = Renderer(64, 48)
    cam = Camera(position=(0.0, 0.0, 3.0), target=(0.0, 0.0, 0.0))
    images = []
    for ref in (0.0, 2.7, 1000.0):                                # 0 = the default: the swarm's reference
        dl = DrawList()
        dl.particles(s, "density", {"rest_density": ref})
        r.render(dl, cam, RenderSettings(width=64, height=48, shader="density"))
        images.append(r.to_numpy().copy())
    assert np.array_equal(images[0], images[1]) and not np.array_equal(images[0], images[2])


def test_blow_up_advice_fits_the_settings_and_a_viscous_step_limit_is_not_a_blow_up():
    from isoflow import SimulationBlowUp, Stage, behaviors as b
    from isoflow.behaviors.fluid import block_mass

    def stage(**sim):
        st = Stage(**sim)
        f = st.swarm("fluid", 100)
        s = 0.05
        f.add_block(origin=(0, 0, 0), size=4 * s, spacing=s, mass=block_mass(1000.0, s, 2 * s))
        return st, f

    st, f = stage(max_substeps=5)
    f.behave(b.Fluid(smoothing=0.1, viscosity=1e5, stiffness=1.0))     # nu = 100 m^2/s: 0.125 h^2 / nu = 12 us
    with pytest.raises(SimulationBlowUp) as e:
        st.step(1 / 30)
    msg = str(e.value)
    assert msg.startswith("too many substeps") and "viscous bound" in msg and "Lower the viscosity" in msg
    assert "raise viscosity" not in msg

    st, f = stage()                                    # adaptive already: no advice to switch to it
    f.behave(b.Fluid(smoothing=0.1))
    f.set("vel", np.full((f.n, 3), 1e6))
    with pytest.raises(SimulationBlowUp) as e:
        st.step(1 / 30)
    assert "sim.timestep='adaptive'" not in str(e.value) and "sim.cfl" in str(e.value)
