"""Audio analysis of a synthesised track, [audio] mappings, and the track muxed into the MP4."""
import subprocess
import sys
import os
import wave

import imageio.v3 as iio
import numpy as np
import pytest

from isoflow import io
from isoflow.errors import IsoflowError, PresetError
from isoflow.io.audio import SR, Analysis, load_track
from isoflow.output import render_to_file
from isoflow.runner import Runner

from io_helpers import write_sketch

ENV = {**os.environ, "ISOFLOW_ARCH": "cpu"}


def sine_burst(path, seconds=2.0, t0=1.0, t1=1.4, freq=440.0, sr=SR):
    """A 16-bit mono WAV: silence with a sine burst from t0 to t1."""
    t = np.arange(int(seconds * sr)) / sr
    x = np.where((t >= t0) & (t < t1), 0.5 * np.sin(2 * np.pi * freq * t), 0.0)
    with wave.open(str(path), "wb") as w:
        w.setnchannels(1)
        w.setsampwidth(2)
        w.setframerate(sr)
        w.writeframes((x * 32767).astype("<i2").tobytes())
    return path


def test_a_sine_burst_lands_in_its_band_at_its_frames(tmp_path):
    x = load_track(sine_burst(tmp_path / "burst.wav"))
    assert len(x) == 2 * SR
    a = Analysis(x, SR, fps=25, bands=8)
    assert a.frames == 50
    edges = a.edges
    band = int(np.searchsorted(edges, 440.0)) - 1                 # 315..690 Hz: band3
    assert band == 3 and edges[3] < 440 < edges[4]
    f = a.features
    burst = range(26, 34)                                          # wholly inside 1.0 .. 1.4 s
    for k in burst:
        e = np.array([f[f"band{i}"][k] for i in range(8)])
        assert int(np.argmax(e)) == 3
        assert f["band3"][k] > 0.9 and f["rms"][k] > 0.9
        assert f["mid"][k] > 0.9 and f["bass"][k] < 0.05 and f["high"][k] < 0.05
    quiet = [k for k in range(50) if k < 25 or k > 35]
    assert max(f["band3"][k] for k in quiet) == 0.0 and max(f["rms"][k] for k in quiet) == 0.0
    assert int(np.argmax(f["onset"])) == 25                        # the burst starts in frame 25
    assert a.at(60) == {n: 0.0 for n in a.names}


def test_audio_table_drives_parameters_frame_by_frame(tmp_path):
    sk = write_sketch(tmp_path)
    sine_burst(tmp_path / "burst.wav")
    pre = tmp_path / "p.toml"
    pre.write_text(f'[audio]\nfile = "burst.wav"\n'
                   f'band3 = {{ key = "drag", range = [1.0, 9.0] }}\n'
                   f'rms = [{{ key = "sim.speed", range = [1.0, 2.0], smoothing = 0.5 }}]\n')
    run = Runner(str(sk), preset=str(pre))
    with io.attach(run) as ad:
        assert run.sketch.render.frame_count() == 50                 # the render lasts the track
        drag, speed = [], []
        for k in range(50):
            run.draw(k)
            drag.append(run.sketch.stage["birds"].behaviors["drag"].linear)
            speed.append(run.sketch.stage.sim.speed)
        feats = ad.items[0].analysis.features
    assert drag[:25] == [1.0] * 25 and drag[40:] == [1.0] * 10
    assert np.allclose(drag[26:34], 1.0 + 8.0 * feats["band3"][26:34])
    assert run.sketch.audio["rms"] == feats["rms"][49]
    y, want = 0.0, []
    for k in range(50):                                            # smoothing 0.5: y = (y + x) / 2
        y = feats["rms"][k] if k == 0 else 0.5 * y + 0.5 * feats["rms"][k]
        want.append(1.0 + y)
    assert np.allclose(speed, want)


@pytest.mark.parametrize("table, msg", [
    ('[audio]\nfile = "burst.wav"\nband9 = { key = "drag" }', "unknown key 'band9'"),
    ('[audio]\nfile = "burst.wav"\nbass = { key = "drag", range = [0, 11] }',
     "[audio] bass: drag = 11: is above the maximum; expected a number in [0, 10]"),
    ('[audio]\nfile = "burst.wav"\nbass = { key = "drag", smoothing = 1.0 }', "smoothing = 1.0 must be a number in [0, 1)"),
    ('[audio]\nfile = "missing.wav"', "missing.wav: no such audio file"),
    ('[audio]\nbass = { key = "drag", range = [0, 1] }', "[audio]: no track: give --audio TRACK"),
    ('[audio]\nfile = "p.toml"', "cannot be read as audio"),
])
def test_bad_audio_tables(tmp_path, table, msg):
    sk = write_sketch(tmp_path)
    sine_burst(tmp_path / "burst.wav")
    pre = tmp_path / "p.toml"
    pre.write_text(f'{table}\n')
    with pytest.raises(IsoflowError) as e:
        io.attach(Runner(str(sk), preset=str(pre)))
    assert msg in str(e.value)


def test_render_with_audio_muxes_the_track(tmp_path):
    sk = write_sketch(tmp_path)
    wav = sine_burst(tmp_path / "burst.wav", seconds=1.5, t0=0.5, t1=1.0)
    out = tmp_path / "with_sound.mp4"
    r = subprocess.run([sys.executable, "-m", "isoflow", "render", str(sk), "--audio", str(wav), "-q",
                        "-o", str(out)], capture_output=True, text=True, env=ENV, timeout=300)
    assert r.returncode == 0, r.stderr
    assert r.stdout.strip().splitlines()[-1].startswith(f"wrote {out} (38 frames")    # ceil(1.5 s * 25)
    assert iio.imread(out, index=None).shape[0] == 38
    sound = load_track(out)                                         # the muxed audio stream, decoded
    assert abs(len(sound) / SR - 1.5) < 0.03
    a, b = Analysis(sound, SR, 25), Analysis(load_track(wav), SR, 25)
    assert int(np.argmax(a.features["onset"])) == int(np.argmax(b.features["onset"])) == 12
    assert [p.name for p in tmp_path.iterdir() if ".partial" in p.name] == []


def test_audio_into_a_failing_mux_leaves_nothing(tmp_path, monkeypatch):
    from isoflow.io import audio
    sk = write_sketch(tmp_path)
    wav = sine_burst(tmp_path / "burst.wav", seconds=0.2, t0=0.0, t1=0.1)
    run = Runner(str(sk))
    with io.attach(run, audio=str(wav)) as ad:
        real = audio.mux
        monkeypatch.setattr(audio, "mux", lambda v, t, s: real(v, tmp_path / "gone.wav", s))
        with pytest.raises(IsoflowError, match="muxing the track .*gone.wav failed, video removed"):
            render_to_file(run, tmp_path / "v.mp4", progress=False, adapters=ad)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["birds.py", "burst.wav"]


def test_run_loops_the_track_frame_by_frame(tmp_path):
    sk = write_sketch(tmp_path)
    wav = sine_burst(tmp_path / "burst.wav", seconds=0.4, t0=0.0, t1=0.2)      # 10 frames at 25 fps
    pre = tmp_path / "p.toml"
    pre.write_text(f'[audio]\nfile = "burst.wav"\nrms = {{ key = "drag", range = [0.0, 10.0] }}\n')
    run = Runner(str(sk), preset=str(pre))
    with io.attach(run, realtime=True):
        assert run.sketch.render.frame_count() == 4                               # run: the length is left alone
        seen = []
        for k in range(25):
            run.draw(k)
            seen.append(run.sketch.drag)
    assert seen[:10] == seen[10:20] and seen[20:25] == seen[:5]
    assert seen[2] == 10.0 and seen[7] == 0.0


def test_live_input_through_sounddevice(tmp_path, monkeypatch):
    try:
        import sounddevice as sd
    except (ImportError, OSError) as e:        # OSError: no PortAudio library
        pytest.skip(f"sounddevice unavailable: {e}")
    streams = []

    class FakeStream:
        def __init__(self, device=None, channels=1, samplerate=SR, callback=None):
            self.device, self.callback, self.running = device, callback, False
            streams.append(self)

        def start(self):
            self.running = True

        def stop(self):
            self.running = False

        def close(self):
            pass

    monkeypatch.setattr(sd, "InputStream", FakeStream)
    sk = write_sketch(tmp_path)
    pre = tmp_path / "p.toml"
    pre.write_text(f'[audio]\ndevice = true\nmid = {{ key = "drag", range = [0.0, 10.0] }}\n')
    run = Runner(str(sk), preset=str(pre))
    with io.attach(run, realtime=True) as ad:
        (st,) = streams
        assert st.running and st.device is None
        t = np.arange(4096) / SR
        st.callback(np.sin(2 * np.pi * 440 * t)[:, None].astype(np.float32), 4096, None, None)   # 440 Hz: mid
        run.draw(0)
        assert run.sketch.drag == pytest.approx(10.0)        # the loudest so far: the top of the range
        st.callback(np.zeros((4096, 1), np.float32), 4096, None, None)
        run.draw(1)
        assert run.sketch.drag == 0.0
        assert set(run.sketch.audio) >= {"rms", "onset", "bass", "mid", "high", "band0"}
    assert not st.running
