"""Outputs: GIF and WebM through imageio(-ffmpeg), the notebook helper, the summary line."""
import base64
import re

import imageio.v3 as iio
import numpy as np
import pytest

import isoflow.notebook as nb
from isoflow.cli import main
from isoflow.errors import RenderError
from isoflow.render import open_output, output_kind

SMALL = ["--frames", "4", "--size", "64x48", "-q", "--backend", "raster"]


def frames(n, w=64, h=48):
    out = []
    for i in range(n):
        a = np.zeros((h, w, 3), np.uint8)
        a[:, 6 * i: 6 * i + 6] = (255, 200, 40)
        out.append(a)
    return out


@pytest.mark.parametrize("ext", ["gif", "webm"])
def test_gif_and_webm_written_and_read_back(tmp_path, ext):
    w, h = (65, 47) if ext == "gif" else (64, 48)          # a GIF may have any size
    fs = frames(5, w, h)
    with open_output(tmp_path / f"v.{ext}", w, h, 10) as wr:
        for f in fs:
            wr.write(f)
    assert output_kind(tmp_path / f"v.{ext}") == "video"
    v = iio.imread(tmp_path / f"v.{ext}", index=None)
    assert v.shape[:3] == (5, h, w)
    bright = [int(np.argmax(fr[..., :3].astype(int).sum(axis=(0, 2)))) for fr in v]
    assert [b // 6 for b in bright] == [0, 1, 2, 3, 4]        # the bar moves as written
    assert sorted(p.name for p in tmp_path.iterdir()) == [f"v.{ext}"]


def test_webm_needs_an_even_size(tmp_path):
    with pytest.raises(RenderError, match="MP4 and WebM video .yuv420p. need an even width and height"):
        open_output(tmp_path / "v.webm", 65, 48)


def test_summary_line_says_the_video_length_and_the_wall_time(capsys, tmp_path):
    assert main(["render", *SMALL, "--fps", "20", "-o", str(tmp_path / "v.gif")]) == 0
    out = capsys.readouterr().out.strip().splitlines()[-1]
    assert re.fullmatch(rf"wrote {re.escape(str(tmp_path / 'v.gif'))} \(4 frames, 0\.2 s of video at 20 fps; "
                        r"rendered in \d+\.\d s\)", out), out
    assert main(["render", *SMALL, "-o", str(tmp_path / "pngs") + "/"]) == 0
    out = capsys.readouterr().out.strip().splitlines()[-1]
    assert re.fullmatch(r"wrote .*pngs \(4 frames, 0\.1 s at 30 fps; rendered in \d+\.\d s\)", out), out


@pytest.mark.parametrize("fmt, tag, mime", [("mp4", "<video", "video/mp4"), ("gif", "<img", "image/gif")])
def test_notebook_show_renders_and_embeds(tmp_path, monkeypatch, fmt, tag, mime):
    monkeypatch.chdir(tmp_path)
    shown = nb.show("two_drops", preset="two_drops_stick", frames=3, size=(64, 48), format=fmt)
    assert shown.frames == 3 and (shown.width, shown.height) == (64, 48) and shown.path is None
    html = shown._repr_html_()
    assert html.startswith(tag) and f"data:{mime};base64," in html
    b64 = re.search(r"base64,([A-Za-z0-9+/=]+)", html).group(1)
    (tmp_path / f"back.{fmt}").write_bytes(base64.b64decode(b64))
    assert iio.imread(tmp_path / f"back.{fmt}", index=None).shape[:3] == (3, 48, 64)
    assert sorted(p.name for p in tmp_path.iterdir()) == [f"back.{fmt}"]     # nothing else left behind
    kept = nb.show(frames=2, size=(64, 48), output=tmp_path / "keep.mp4")
    assert kept.path == tmp_path / "keep.mp4" and kept.path.read_bytes() == kept.data
    with pytest.raises(RenderError, match=r"format='avi'\): expected one of mp4, webm, gif"):
        nb.show(format="avi")
