"""The isoflow command: render (MP4, PNG, PLY, interrupts), listings, --help, errors and exit codes."""
import os
import subprocess
import sys
from pathlib import Path

import imageio.v3 as iio
import numpy as np
import pytest

from isoflow.cli import build_parser, main
from isoflow.render import read_particles
from isoflow.runner import Runner

ENV = {**os.environ, "ISOFLOW_ARCH": "cpu"}


def isoflow(*args, cwd=None, timeout=300):
    """Run the real command in a fresh process; returns (exit code, stdout, stderr)."""
    r = subprocess.run([sys.executable, "-m", "isoflow", *args], capture_output=True, text=True,
                       cwd=cwd, env=ENV, timeout=timeout)
    return r.returncode, r.stdout, r.stderr


def last_line(text: str) -> str:
    lines = [ln for ln in text.strip().splitlines() if ln.strip()]
    return lines[-1] if lines else ""


def run_main(capsys, *args):
    rc = main(list(args))
    out, err = capsys.readouterr()
    return rc, out, err


def partials(folder: Path) -> list:
    return [p.name for p in Path(folder).rglob("*") if ".partial" in p.name or p.name.endswith(".tmp")]


# -- the default render, read back ------------------------------------------------------------------
def test_render_default_sketch_12_frames_320x240(tmp_path):
    out = tmp_path / "drops.mp4"
    rc, stdout, stderr = isoflow("render", "--frames", "12", "--size", "320x240", "-o", str(out),
                                 "--set", "render.style=spheres")    # the drops as spheres, not liquid
    assert rc == 0, stderr
    assert last_line(stdout).startswith(f"wrote {out} (12 frames")
    video = iio.imread(out, index=None)
    assert video.shape == (12, 240, 320, 3)
    assert video.std() > 5 and not (video[0] == video[0, 0, 0]).all()          # not blank
    assert partials(tmp_path) == []

    # particle-colored pixels where the particles are, background elsewhere (frame 0 = setup's state)
    sk = Runner(overrides={"render.width": 320, "render.height": 240, "render.style": "spheres"}).sketch
    pos = sk.stage["fluid"].positions
    xy, depth = sk.camera.project(pos, 320, 240)
    assert np.isfinite(xy).all()
    radius = sk.camera.pixels_per_unit(240) * 0.12 / depth
    bg = np.round(np.asarray(sk.render.background) * 255)
    img = video[0].astype(float)
    centres = np.floor(xy).astype(int)
    inside = (centres[:, 0] >= 0) & (centres[:, 0] < 320) & (centres[:, 1] >= 0) & (centres[:, 1] < 240)
    assert inside.mean() > 0.9
    at = img[centres[inside, 1], centres[inside, 0]]
    assert (np.abs(at - bg).max(axis=1) > 15).mean() > 0.97                    # particles drawn there
    m = int(np.ceil(radius.max())) + 4
    lo, hi = np.floor(xy.min(axis=0)).astype(int) - m, np.ceil(xy.max(axis=0)).astype(int) + m
    mask = np.ones((240, 320), bool)
    mask[max(lo[1], 0):hi[1], max(lo[0], 0):hi[0]] = False
    assert mask.sum() > 1000
    assert np.abs(img[mask] - bg).max() <= 8                                   # background elsewhere


# -- listings and help -------------------------------------------------------------------------
def test_listings(capsys):
    rc, out, _ = run_main(capsys, "sketches")
    assert rc == 0 and any(ln.startswith("two_drops ") and "Two cubic drops" in ln for ln in out.splitlines())
    rc, out, _ = run_main(capsys, "presets")
    assert rc == 0
    lines = {ln.split()[0]: ln for ln in out.splitlines() if ln.strip()}
    assert "[two_drops]" in lines["two_drops_splash"] and "splash" in lines["two_drops_splash"]
    assert "two_drops_stick" in lines
    rc, out2, _ = run_main(capsys, "presets", "two_drops")
    assert rc == 0 and out2.splitlines() == [ln for ln in out.splitlines() if "[two_drops]" in ln]
    rc, out, err = run_main(capsys, "presets", "two_drop")
    assert rc == 1 and last_line(err) == "isoflow: error: sketch 'two_drop' not found; did you mean 'two_drops'?"
    rc, out, _ = run_main(capsys, "shaders")
    assert rc == 0 and {"velocity", "constant", "density"} <= {ln.split()[0] for ln in out.splitlines()}
    rc, out, _ = run_main(capsys, "params", "--preset", "two_drops_stick")
    assert rc == 0
    rows = {ln.split()[0]: ln for ln in out.splitlines() if ln.strip()}
    assert rows["stiffness"].split()[2] == "0.002" and "pressure stiffness" in rows["stiffness"]
    assert {"fluid.fluid.viscosity", "render.fps", "camera.position", "sim.speed", "shader.max_speed"} <= set(rows)


VERBS = [["render"], ["run"], ["sketches"], ["presets"], ["preset"], ["preset", "save"], ["params"],
         ["shaders"], ["bench"], ["doctor"], []]


@pytest.mark.parametrize("verb", VERBS, ids=lambda v: " ".join(v) or "isoflow")
def test_help_of_every_verb(capsys, verb):
    rc, out, _ = run_main(capsys, *verb, "--help")
    assert rc == 0
    assert out.startswith("usage: isoflow" + "".join(" " + v for v in verb))


def test_every_verb_has_help_text():
    sub = next(a for a in build_parser()._actions if a.__class__.__name__ == "_SubParsersAction")
    assert {"render", "run", "sketches", "presets", "preset", "params", "shaders", "bench", "doctor"} <= \
        set(sub.choices)
    assert all(ch.help for ch in sub._choices_actions)


# -- errors: exit codes and the last line ----------------------------------------------------------
@pytest.mark.parametrize("args, rc, last", [
    (["render", "two_drop"], 1, "isoflow: error: sketch 'two_drop' not found; did you mean 'two_drops'?"),
    (["render", "--preset", "two_drops_stik"], 1,
     "isoflow: error: preset 'two_drops_stik' not found; did you mean 'two_drops_stick' or 'two_drops_wcsph' or "
     "'two_drops_dfsph'?"),
    (["render", "--size", "320by240"], 2,
     "isoflow render: error: argument --size: '320by240' is not WIDTHxHEIGHT (e.g. 1280x720)"),
    (["render", "--size", "8x8"], 1,
     "isoflow: error: command line: render.width = 8: is below the minimum; expected an integer in [16, 16384]"),
    (["render", "--frames", "0"], 1, "isoflow: error: --frames 0: give at least 1 frame"),
    (["render", "--fps", "0"], 1,
     "isoflow: error: command line: render.fps = 0: is below the minimum; expected an integer in [1, 240]"),
    (["render", "--frames", "2", "--seconds", "1"], 2,
     "isoflow render: error: argument --seconds: not allowed with argument --frames"),
    (["render", "--set", "render.fsp=3"], 1,
     "isoflow: error: --set: unknown key 'render.fsp'; did you mean 'render.fps' or 'render.crf' or "
     "'render.frames'?"),
    (["render", "--set", "stiffness=-1"], 1,
     "isoflow: error: --set: stiffness = -1: is below the minimum; expected a number in [1e-06, 1000]"),
    (["render", "--nope"], 2, "isoflow: error: unrecognized arguments: --nope"),
    ([], 2, "isoflow: error: no verb given (render, run, new, sweep, sketches, presets, preset, params, shaders, "
            "bench, doctor)"),
    (["preset"], 2, "isoflow: error: preset: give an action (save)"),
    (["bench", "--only", "sph,nosuch", "--only", "tapp"], 1,
     "isoflow: error: bench --only nosuch, tapp: unknown; valid: sph, simtime, boundary, scaling, render, memory, "
     "flock, tap, startup, sweep, osc"),
])
def test_errors_end_with_a_one_line_cause(capsys, tmp_path, args, rc, last):
    got, out, err = run_main(capsys, *args, *(["-o", str(tmp_path / "x.mp4")] if args[:1] == ["render"] else []))
    assert got == rc and last_line(err) == last, err
    assert not (tmp_path / "x.mp4").exists() and list(tmp_path.iterdir()) == []


def test_odd_size_for_video_names_keys(capsys, tmp_path):
    rc, _, err = run_main(capsys, "render", "--size", "321x240", "--frames", "1", "-o", str(tmp_path / "a.mp4"))
    assert rc == 1
    assert last_line(err).startswith("isoflow: error: render.width=321: MP4 and WebM video (yuv420p) need an even")
    assert list(tmp_path.iterdir()) == []


def test_exit_codes_in_a_real_process(tmp_path):
    rc, out, err = isoflow("render", "--preset", "nope", "-o", str(tmp_path / "a.mp4"))
    assert rc == 1 and last_line(err).startswith("isoflow: error: preset 'nope' not found")
    assert "Traceback" not in err
    rc, out, err = isoflow("render", "--size", "abc")
    assert rc == 2 and "--size" in last_line(err)
    rc, out, err = isoflow("sketches")
    assert rc == 0 and "two_drops" in out


def test_run_without_display_says_so(capsys, monkeypatch):
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    rc, _, err = run_main(capsys, "run")
    assert rc == 1
    assert last_line(err).startswith("isoflow: error: isoflow run needs a display, but neither DISPLAY nor "
                                     "WAYLAND_DISPLAY is set")


# -- outputs ------------------------------------------------------------------------------------
SMALL = ["--frames", "3", "--size", "64x48", "--backend", "raster", "-q"]


def test_png_sequence_and_pattern(capsys, tmp_path):
    rc, out, _ = run_main(capsys, "render", *SMALL, "-o", str(tmp_path / "frames") + "/")
    assert rc == 0 and last_line(out).startswith("wrote")
    files = sorted((tmp_path / "frames").iterdir())
    assert [f.name for f in files] == ["frame_00000.png", "frame_00001.png", "frame_00002.png"]
    assert iio.imread(files[0]).shape == (48, 64, 3)
    rc, _, _ = run_main(capsys, "render", *SMALL, "-o", str(tmp_path / "pat" / "f_%03d.png"))
    assert rc == 0 and sorted(f.name for f in (tmp_path / "pat").iterdir()) == \
        ["f_000.png", "f_001.png", "f_002.png"]
    rc, _, err = run_main(capsys, "render", *SMALL, "-o", str(tmp_path / "one.png"))
    assert rc == 1 and "for PNG frames give a folder" in last_line(err)


def test_export_particles(capsys, tmp_path):
    rc, _, _ = run_main(capsys, "render", *SMALL, "-o", str(tmp_path / "v.mp4"),
                        "--export-particles", str(tmp_path / "ply"))
    assert rc == 0
    assert iio.imread(tmp_path / "v.mp4", index=None).shape == (3, 48, 64, 3)
    plys = sorted((tmp_path / "ply").glob("*.ply"))
    assert len(plys) == 3
    first, last = read_particles(plys[0]), read_particles(plys[-1])
    assert first["pos"].shape == (432, 3)
    sk = Runner().sketch
    by_id = np.argsort(first["id"])            # frame 0's forces pass sorted the agents by cell
    assert np.allclose(first["pos"][by_id], sk.stage["fluid"].positions, atol=1e-6)   # frame 0: setup's state
    assert not np.allclose(last["pos"], first["pos"])


def test_default_output_name(capsys, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    rc, out, _ = run_main(capsys, "render", "--preset", "two_drops_stick", *SMALL)
    assert rc == 0
    assert (tmp_path / "renders" / "two_drops_two_drops_stick.mp4").is_file()
    assert last_line(out).startswith("wrote renders/two_drops_two_drops_stick.mp4 (3 frames")
    rc, _, _ = run_main(capsys, "render", *SMALL)
    assert rc == 0 and (tmp_path / "renders" / "two_drops.mp4").is_file()


# -- interrupts -------------------------------------------------------------------------------------
STOPPER = '''\
"""Stops itself at frame `stop` with a KeyboardInterrupt (as Ctrl-C would)."""
import os
import signal

from isoflow import Param, Sketch


class Stopper(Sketch):
    """Interrupts its own render."""

    stop = Param(3, min=0, max=100)
    real_signal = Param(False)
    defaults = {"render.width": 64, "render.height": 48, "render.backend": "raster", "render.frames": 8}

    def setup(self):
        self.dots = self.swarm("dots", 4, space=None)
        self.dots.add_points([(0.0, 0.0, 0.0), (0.3, 0.2, 0.0)], velocities=(0.5, 0.0, 0.0))

    def draw(self, frame):
        if frame == self.stop:
            if self.real_signal:
                os.kill(os.getpid(), signal.SIGINT)
            else:
                raise KeyboardInterrupt
        self.particles(self.dots)
'''


@pytest.fixture
def stopper(tmp_path):
    p = tmp_path / "stopper.py"
    p.write_text(STOPPER)
    return p


@pytest.mark.parametrize("k", [3, 1])
def test_interrupt_keeps_a_playable_shorter_video(capsys, tmp_path, stopper, k):
    out = tmp_path / "out" / "v.mp4"
    rc, stdout, err = run_main(capsys, "render", str(stopper), "--set", f"stop={k}", "-q", "-o", str(out))
    assert rc == 130
    assert last_line(err) == f"isoflow: interrupted: wrote {k} frames to {out} (a valid, shorter video)"
    assert "wrote" not in stdout
    assert iio.imread(out, index=None).shape == (k, 48, 64, 3)
    assert partials(tmp_path) == []


def test_interrupt_before_the_first_frame_leaves_nothing(capsys, tmp_path, stopper):
    out = tmp_path / "out" / "v.mp4"
    rc, _, err = run_main(capsys, "render", str(stopper), "--set", "stop=0", "-q", "-o", str(out))
    assert rc == 130 and last_line(err) == "isoflow: interrupted before the first frame was done; nothing written"
    assert not out.exists() and partials(tmp_path) == []


def test_real_sigint_in_a_process(tmp_path, stopper):
    out = tmp_path / "v.mp4"
    rc, _, err = isoflow("render", str(stopper), "--set", "stop=2", "--set", "real_signal=true", "-o", str(out))
    assert rc == 130, err
    assert last_line(err) == f"isoflow: interrupted: wrote 2 frames to {out} (a valid, shorter video)"
    assert iio.imread(out, index=None).shape == (2, 48, 64, 3)
    assert partials(tmp_path) == []


def test_a_failing_draw_leaves_no_file(capsys, tmp_path):
    p = tmp_path / "fails.py"
    p.write_text(STOPPER.replace("raise KeyboardInterrupt", "raise RuntimeError('boom')"))
    out = tmp_path / "v.mp4"
    rc, _, err = run_main(capsys, "render", str(p), "-q", "-o", str(out))
    assert rc == 1
    line = p.read_text().splitlines().index("                raise RuntimeError('boom')") + 1
    assert last_line(err) == f"isoflow: error: {p}: draw(3) failed: RuntimeError: boom (line {line})"
    assert list(tmp_path.iterdir()) == [p]
