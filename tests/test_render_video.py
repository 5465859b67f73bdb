"""MP4 and PNG output: sizes, frame counts, temp files, interrupts, errors."""
import os
import signal
import subprocess
import sys
import textwrap

import imageio.v3 as iio
import imageio_ffmpeg
import numpy as np
import pytest

from isoflow import Stage
from isoflow.errors import RenderError
from isoflow.render import (Camera, DrawList, RenderSettings, VideoWriter, open_output, output_kind,
                            render_frames)

W, H = 64, 48


def frames(n):
    rng = np.random.default_rng(0)
    base = rng.integers(0, 255, (H, W, 3), dtype=np.uint8)
    return [np.roll(base, 3 * i, axis=1) for i in range(n)]


def read_meta(path):
    gen = imageio_ffmpeg.read_frames(str(path))
    meta = next(gen)
    count = sum(1 for _ in gen)
    return meta, count


def test_mp4_written_and_read_back(tmp_path):
    out = tmp_path / "sub" / "clip.mp4"
    with open_output(out, W, H, fps=24, crf=20) as w:
        assert isinstance(w, VideoWriter)
        for f in frames(10):
            w.write(f)
        assert not out.exists()                      # only the temporary file so far
    assert out.exists()
    assert os.listdir(out.parent) == ["clip.mp4"]  # no temporary left
    um = os.umask(0)
    os.umask(um)
    assert (out.stat().st_mode & 0o777) == (0o666 & ~um)   # not the temp file's private 0600
    meta, count = read_meta(out)
    assert count == 10 and meta["size"] == (W, H) and meta["codec"] == "h264"
    assert meta["pix_fmt"].startswith("yuv420p") and meta["fps"] == pytest.approx(24)
    video = iio.imread(out, index=None)
    assert video.shape == (10, H, W, 3)


def test_abort_leaves_nothing(tmp_path):
    out = tmp_path / "clip.mp4"
    out.write_bytes(b"old")                         # an older file is never clobbered by a failure
    w = VideoWriter(out, W, H, 30)
    for f in frames(3):
        w.write(f)
    w.abort()
    assert sorted(os.listdir(tmp_path)) == ["clip.mp4"] and out.read_bytes() == b"old"
    with pytest.raises(RuntimeError):
        with open_output(tmp_path / "b.mp4", W, H) as w:
            w.write(frames(1)[0])
            raise RuntimeError("sketch crashed")
    assert sorted(os.listdir(tmp_path)) == ["clip.mp4"]
    w = VideoWriter(tmp_path / "empty.mp4", W, H)
    with pytest.raises(RenderError, match="no frames"):
        w.close()
    assert sorted(os.listdir(tmp_path)) == ["clip.mp4"]


def test_simulated_interrupt_keeps_a_shorter_playable_video(tmp_path):
    st = Stage()
    s = st.swarm("p", 10, space=None)
    s.add_points(np.zeros((1, 3)), color=(1, 0, 0), size=0.3)
    settings = RenderSettings(width=W, height=H, backend="raster", frames=20, shader="constant")

    def draw(i):
        if i == 6:
            raise KeyboardInterrupt
        dl = DrawList()
        dl.particles(s)
        return dl

    res = render_frames(tmp_path / "run.mp4", draw, Camera(), settings, progress=False)
    assert res.interrupted and res.frames == 6 and res.path == tmp_path / "run.mp4"
    assert os.listdir(tmp_path) == ["run.mp4"]
    meta, count = read_meta(res.path)
    assert count == 6 and meta["size"] == (W, H)


def next_line(p):
    while True:
        line = p.stdout.readline()
        if not line or not line.startswith("[Taichi]"):
            return line.strip()


def test_ctrl_c_to_process_group_keeps_a_playable_video(tmp_path):
    out = tmp_path / "live.mp4"
    script = textwrap.dedent(f"""
        import numpy as np
        from isoflow.render.video import VideoWriter
        w = VideoWriter({str(out)!r}, {W}, {H}, 30, preset="ultrafast")
        i = 0
        try:
            while True:
                w.write(np.full(({H}, {W}, 3), i % 250, np.uint8))
                i += 1
                if i == 5:
                    print("ready", flush=True)
        except KeyboardInterrupt:
            w.close()
            print("frames", w.frames, flush=True)
    """)
    p = subprocess.Popen([sys.executable, "-c", script], stdout=subprocess.PIPE, text=True,
                         start_new_session=True)
    try:
        assert next_line(p) == "ready"
        os.killpg(p.pid, signal.SIGINT)                   # what Ctrl-C in a terminal does
        out_line = next_line(p).split()
        p.wait(timeout=60)
    finally:
        if p.poll() is None:
            p.kill()
    assert out_line[0] == "frames" and int(out_line[1]) >= 5
    meta, count = read_meta(out)
    assert count == int(out_line[1])
    assert os.listdir(tmp_path) == ["live.mp4"]


def test_png_sequence_folder_and_pattern(tmp_path):
    fs = frames(4)
    with open_output(tmp_path / "pngs", W, H) as w:
        for f in fs:
            w.write(f)
    names = sorted(os.listdir(tmp_path / "pngs"))
    assert names == [f"frame_{i:05d}.png" for i in range(4)]
    assert np.array_equal(iio.imread(tmp_path / "pngs" / "frame_00002.png"), fs[2])
    with open_output(str(tmp_path / "pat" / "shot_%03d.png"), W + 1, H) as w:   # odd sizes fine for PNG
        w.write(np.zeros((H, W + 1, 3), np.uint8))
    assert os.listdir(tmp_path / "pat") == ["shot_000.png"]
    assert output_kind(str(tmp_path / "new_folder") + "/") == "png"


def test_output_errors(tmp_path):
    with pytest.raises(RenderError, match=r"\.avi.*\.mp4"):
        open_output(tmp_path / "x.avi", W, H)
    with pytest.raises(RenderError, match="even"):
        open_output(tmp_path / "x.mp4", 65, 48)
    with pytest.raises(RenderError, match="pattern"):
        open_output(tmp_path / "one.png", W, H)
    with open_output(tmp_path / "ok.mp4", W, H) as w:
        with pytest.raises(RenderError, match="shape"):
            w.write(np.zeros((H, W), np.uint8))
        w.write(frames(1)[0])
    assert os.listdir(tmp_path) == ["ok.mp4"]
