"""The OSC and sound sketches: the singing flock sends its voices as OSC; the pool pulses with the bass."""
import numpy as np
import pytest

pytest.importorskip("pythonosc")

from isoflow import io  # noqa: E402
from isoflow.output import render_to_file  # noqa: E402
from isoflow.runner import ROOT, Runner  # noqa: E402

from io_helpers import Receiver, bundle  # noqa: E402


def test_singing_flock_preset_sends_figures_and_voices(tmp_path):
    rx = Receiver()
    try:
        run = Runner(preset="singing_flock", sets=["count=200"],
                     overrides={"render.width": 64, "render.height": 48, "render.backend": "raster"})
        with io.attach(run, osc_out=f"127.0.0.1:{rx.port}") as ad:
            render_to_file(run, tmp_path / "f.mp4", progress=False, frames=3, adapters=ad)
        got = rx.wait(3)
    finally:
        rx.close()
    assert len(got) == 3
    _, msgs = bundle(got[-1])
    addrs = [a for a, _ in msgs]
    assert addrs[:6] == ["/isoflow/frame", "/isoflow/flock/count", "/isoflow/flock/centroid",
                         "/isoflow/flock/spread", "/isoflow/flock/mean_speed", "/isoflow/flock/max_speed"]
    voices = [p for a, p in msgs if a == "/isoflow/flock/voice"]
    assert [v[0] for v in voices] == [0, 1, 2, 3]
    assert all(-1.0 <= v[1] <= 1.0 and v[2] > 0 for v in voices)
    want = run.sketch.voice_figures()
    assert np.allclose([v[1:] for v in voices], want, atol=1e-5)
    scd = (ROOT / "assets" / "supercollider" / "singing_flock.scd").read_text()
    for a in ("/isoflow/flock/voice", "/isoflow/flock/spread", "/isoflow/flock/mean_speed"):
        assert f"'{a}'" in scd


def test_bass_pulse_preset_drives_the_fountain_with_the_kicks():
    run = Runner(preset="bass_pulse", sets=["resolution=6"],
                 overrides={"render.width": 64, "render.height": 48, "render.backend": "raster"})
    with io.attach(run) as ad:
        assert run.sketch.render.frame_count() == 120            # 4 s at 30 fps: the track's length
        pulse = []
        for k in range(31):
            run.draw(k)
            pulse.append(run.sketch.fountain.strength)
    # kicks every half second (15 frames): the push peaks on them and falls between them
    assert max(pulse) > 100.0
    peaks = [k for k in range(1, 30) if pulse[k] >= max(pulse[k - 1], pulse[k + 1]) and pulse[k] > 50]
    assert peaks and all(k % 15 in (0, 1, 2) for k in peaks)
    assert min(pulse[8:14]) < 0.2 * max(pulse)
