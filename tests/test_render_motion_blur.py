"""Sub-frame motion blur (render.motion_blur): exact averages of sub-frame images, off = today's bytes."""
import os
import subprocess
import sys

import imageio.v3 as iio
import numpy as np
import pytest

from isoflow.errors import ParamError
from isoflow.output import render_to_file
from isoflow.render import FrameSource, RenderSettings, average_frames, render_frames
from isoflow.runner import Runner

MOVER = '''
from isoflow import Sketch


class Mover(Sketch):
    """One dot flying right."""

    defaults = {"render.width": 96, "render.height": 64, "render.backend": "raster", "render.frames": 3,
                "render.shader": "constant"}

    def setup(self):
        self.dot = self.swarm("dot", 1, space=None)
        self.dot.add_points([(-0.4, 0.0, 0.0)], velocities=(9.0, 0.0, 0.0), size=0.2)

    def draw(self, frame):
        self.particles(self.dot)
'''


@pytest.fixture
def mover(tmp_path):
    p = tmp_path / "mover.py"
    p.write_text(MOVER)
    return p


def frames(folder):
    return [iio.imread(f) for f in sorted(folder.iterdir())]


class Recorder:
    """A frame source keeping every image it returns (sub-frames and frames)."""

    def __init__(self, src):
        self.src, self.images = src, []
        self.width, self.height, self.note = src.width, src.height, ""

    def frame(self, dl, camera):
        img = self.src.frame(dl, camera)
        self.images.append(img.copy())
        return img

    def close(self):
        self.src.close()


def render(path, out, blur, record=False, **extra):
    """What `isoflow render` does (output.render_to_file), optionally recording each image."""
    run = Runner(str(path), overrides={"render.motion_blur": blur, **extra})
    if not record:
        render_to_file(run, out, progress=False)
        return run, None
    sk = run.sketch
    rec = Recorder(FrameSource(sk.render, sketch_dir=path.parent))

    def draw(i):
        if i:
            run.advance()
        return run.draw(i)

    try:
        render_frames(out, draw, sk.camera, sk.render, stage=sk.stage, progress=False, source=rec,
                      subframe=run.subframe)
    finally:
        rec.close()
    run.weights = rec.src.renderer.trail_weight()
    return run, rec.images


def test_a_frame_is_the_average_of_its_subframes(mover, tmp_path):
    n = 4
    run, images = render(mover, tmp_path / "blur", n, record=True)
    got = frames(tmp_path / "blur")
    assert len(got) == 3 and len(images) == 1 + 2 * n        # frame 0 drawn once, then n images a frame
    assert np.array_equal(got[0], images[0])
    for k in (1, 2):
        subs = images[1 + (k - 1) * n: 1 + k * n]
        assert np.array_equal(got[k], average_frames(subs))
        # the dot moves between sub-frames: its columns shift right by about the same step each time
        cols = [np.nonzero(s.max(axis=(0, 2)) > 40)[0].mean() for s in subs]
        steps = np.diff(cols)
        assert (steps > 0.5).all() and steps.max() - steps.min() < 1.5, cols
    # the smear covers more pixels than one dot, and the average rounds half up
    assert (got[2].max(axis=2) > 20).sum() > (images[-1].max(axis=2) > 20).sum()
    assert np.array_equal(average_frames([np.full((1, 1, 3), 1, np.uint8), np.full((1, 1, 3), 2, np.uint8)]),
                          np.full((1, 1, 3), 2, np.uint8))
    # the simulation ends where it does without motion blur; the stage counts video frames
    plain, _ = render(mover, tmp_path / "plain", 1)
    assert run.sketch.stage.frame == plain.sketch.stage.frame == 2
    np.testing.assert_allclose(run.sketch.dot.positions, plain.sketch.dot.positions, atol=1e-5)
    assert abs(run.sketch.stage.time - plain.sketch.stage.time) < 1e-6


def test_one_subframe_is_todays_render_byte_for_byte(mover, tmp_path):
    run = Runner(str(mover))
    sk = run.sketch

    def draw(i):
        if i:
            run.advance()
        return run.draw(i)

    render_frames(tmp_path / "before", draw, sk.camera, sk.render, stage=sk.stage, progress=False)  # no sub-frames
    render(mover, tmp_path / "one", 1)
    a, b = frames(tmp_path / "before"), frames(tmp_path / "one")
    assert len(a) == 3 and all(np.array_equal(x, y) for x, y in zip(a, b))
    assert RenderSettings().motion_blur == 1
    with pytest.raises(ParamError, match="render.motion_blur"):
        RenderSettings(motion_blur=0)


def test_isoflow_render_set_motion_blur(mover, tmp_path):
    """The command line reaches it: the same bytes as the recorded render."""
    _, images = render(mover, tmp_path / "rec", 3, record=True)
    r = subprocess.run([sys.executable, "-m", "isoflow", "render", str(mover), "--set", "render.motion_blur=3",
                        "-q", "-o", str(tmp_path / "cli") + "/"], capture_output=True, text=True,
                       env={**os.environ, "ISOFLOW_ARCH": "cpu"}, timeout=300)
    assert r.returncode == 0, r.stderr
    cli = frames(tmp_path / "cli")
    assert all(np.array_equal(x, y) for x, y in zip(cli, frames(tmp_path / "rec")))
    assert not np.array_equal(cli[1], images[3])       # blurred, not the sub-frame at the frame's time


def test_trails_fade_by_their_factor_per_frame_with_subframes(mover, tmp_path):
    """Trails fade by render.trails ** (1/n) a sub-frame: by render.trails a frame, as without blur."""
    run, images = render(mover, tmp_path / "t", 4, record=True, **{"render.trails": 0.5})
    drawn0 = images[0].max(axis=2) > 40           # the dot at frame 0 (trails show it later too)
    y, x = np.argwhere(drawn0)[0]
    later = [im[y, x].max() for im in images[1:]]
    assert min(later) < images[0][y, x].max()     # no longer drawn there: fading
    assert run.weights[y, x] == pytest.approx(0.25, abs=1e-5)      # two frames later: 0.5 ** 2
    assert run.sketch.render.trails == 0.5        # the setting is restored after the render


def test_isoflow_sweep_blurs_its_videos_contact_frames_and_stills_as_render_does(mover, tmp_path):
    """A sweep run with render.motion_blur: its video, its contact frame and a still of frame k are
    the frames `isoflow render` writes with the same settings (sub-frames and all)."""
    render(mover, tmp_path / "ref", 3)
    ref = frames(tmp_path / "ref")
    env = {**os.environ, "ISOFLOW_ARCH": "cpu"}
    for extra, name in (([], "video"), (["--still", "1"], "still")):
        out = tmp_path / name
        r = subprocess.run([sys.executable, "-m", "isoflow", "sweep", str(mover), "--set", "render.motion_blur=3",
                            "--jobs", "1", "-q", "-o", str(out), *extra], capture_output=True, text=True, env=env,
                           timeout=300)
        assert r.returncode == 0, r.stderr
        contact = [iio.imread(f) for f in sorted((out / "frames").glob("*.png"))]
        assert len(contact) == 1
        want = ref[1] if name == "still" else ref[-1]      # the still's frame; a video's last frame
        assert np.array_equal(contact[0], want)
        assert not np.array_equal(contact[0], frames(tmp_path / "ref")[0])
        if name == "video":
            video = list(iio.imiter(next((out / "runs").glob("*.mp4"))))
            assert len(video) == 3
