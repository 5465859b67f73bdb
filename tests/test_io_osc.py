"""OSC out (one bundle per frame, figures, timetags) and OSC in (parameters), on real sockets."""
import os
import socket
import subprocess
import sys
import time

import numpy as np
import pytest

pytest.importorskip("pythonosc")
from pythonosc.udp_client import SimpleUDPClient  # noqa: E402

from isoflow import io
from isoflow.errors import IsoflowError, PresetError
from isoflow.io.osc import OscIn, OscOut
from isoflow.output import render_to_file
from isoflow.runner import Runner

from io_helpers import Receiver, bundle, wait_until, write_sketch

ENV = {**os.environ, "ISOFLOW_ARCH": "cpu"}


@pytest.fixture
def rx():
    r = Receiver()
    yield r
    r.close()


def test_render_sends_one_bundle_per_frame_with_figures_and_video_time(tmp_path, rx):
    sk = write_sketch(tmp_path)
    run = Runner(str(sk))
    with io.attach(run, osc_out=f"127.0.0.1:{rx.port}") as ad:
        res = render_to_file(run, tmp_path / "b.mp4", progress=False, adapters=ad)
    assert res.frames == 4
    got = rx.wait(4)
    assert len(got) == 4
    fps = 25
    for k, d in enumerate(got):
        tag, msgs = bundle(d)
        assert tag == round(k / fps * 2 ** 32)          # the video time, exactly, in NTP 32.32
        addrs = [a for a, _ in msgs]
        assert addrs == ["/isoflow/frame", "/isoflow/birds/count", "/isoflow/birds/centroid",
                         "/isoflow/birds/spread", "/isoflow/birds/mean_speed", "/isoflow/birds/max_speed",
                         "/isoflow/birds/kinetic_energy", "/isoflow/birds/births", "/sketch/hello"]
        m = dict(msgs)
        assert m["/isoflow/frame"][0] == k
        assert m["/isoflow/frame"][1] == pytest.approx(k / fps)
        assert m["/isoflow/birds/count"] == [40]
        assert m["/sketch/hello"] == [k, "hi"]
    # the figures are those of the agents (frame 0: what setup() made)
    _, msgs = bundle(got[0])
    m = dict(msgs)
    run0 = Runner(str(sk))
    s = run0.sketch.stage["birds"]
    p, v = s.positions.astype(np.float64), s.velocities.astype(np.float64)
    assert m["/isoflow/birds/centroid"] == pytest.approx(p.mean(0), abs=1e-5)
    assert m["/isoflow/birds/spread"][0] == pytest.approx(np.sqrt(((p - p.mean(0)) ** 2).sum(1).mean()), rel=1e-4)
    sp = np.linalg.norm(v, axis=1)
    assert m["/isoflow/birds/mean_speed"][0] == pytest.approx(sp.mean(), rel=1e-5)
    assert m["/isoflow/birds/max_speed"][0] == pytest.approx(sp.max(), rel=1e-5)
    assert m["/isoflow/birds/kinetic_energy"][0] == pytest.approx(0.5 * (s.get("mass") * sp ** 2).sum(), rel=1e-4)


def test_preset_osc_out_table_selects_figures_and_sample(tmp_path, rx):
    sk = write_sketch(tmp_path)
    pre = tmp_path / "p.toml"
    pre.write_text(f'[osc.out]\ntarget = "127.0.0.1:{rx.port}"\nswarms = ["birds"]\n'
                   f'figures = ["count", "positions"]\nsample = 3\n')
    run = Runner(str(sk), preset=str(pre))
    with io.attach(run) as ad:
        render_to_file(run, tmp_path / "b.mp4", progress=False, frames=1, adapters=ad)
    tag, msgs = bundle(rx.wait(1)[0])
    assert tag == 0
    m = dict(msgs)
    assert list(m) == ["/isoflow/frame", "/isoflow/birds/count", "/isoflow/birds/positions", "/sketch/hello"]
    s = Runner(str(sk)).sketch.stage["birds"]
    ids = s.get("id")
    order = np.argsort(ids)[:3]
    assert np.allclose(np.array(m["/isoflow/birds/positions"]).reshape(3, 3), s.positions[order], atol=1e-6)


@pytest.mark.parametrize("table, msg", [
    ('[osc.out]\nswarms = ["birds"]', "[osc.out]: needs target"),
    ('[osc.out]\ntarget = "127.0.0.1:9"\nswarms = ["bird"]', "no swarm 'bird'; did you mean 'birds'?"),
    ('[osc.out]\ntarget = "127.0.0.1:9"\nfigures = ["spred"]', "unknown figure 'spred'; did you mean 'spread'"),
    ('[osc.out]\ntarget = "127.0.0.1:9"\ntargets = 3', "unknown key 'targets'; did you mean 'target'?"),
    ('[osc.out]\ntarget = "localhost:99999"', "port 99999 is not in 1..65535"),
    ('[osc]\nouts = 1', "[osc]: unknown key 'outs'; did you mean 'out'?"),
    ('[osc.in]\nport = 9000\n"/fader" = { key = "birds.drag.linaer" }', "unknown key 'birds.drag.linaer'"),
    ('[osc.in]\nport = 9000\n"/fader" = { key = "drag", range = [0, 20.0] }',
     "[osc.in] '/fader': drag = 20: is above the maximum; expected a number in [0, 10]"),
    ('[osc.in]\nport = 9000\n"/fader" = { key = "drag", rang = [0, 1] }', "unknown entry 'rang'"),
    ('[osc.in]\nprt = 9000', "unknown key 'prt'; expected port, host or an OSC address"),
])
def test_bad_osc_tables_name_the_file_and_key(tmp_path, table, msg):
    sk = write_sketch(tmp_path)
    pre = tmp_path / "p.toml"
    pre.write_text(f'{table}\n')
    run = Runner(str(sk), preset=str(pre))
    with pytest.raises(IsoflowError) as e:
        io.attach(run)
    assert msg in str(e.value)
    if "[osc" in table.splitlines()[0] and "localhost" not in table:
        assert str(pre) in str(e.value)


def test_osc_in_sets_a_parameter_between_frames_as_set_would(tmp_path):
    sk = write_sketch(tmp_path)
    run = Runner(str(sk))
    ref = Runner(str(sk), sets=["birds.drag.linear=2.5", "sim.speed=0.5", "birds.gravity.g=0,-1,0"])
    inp = OscIn(0, "127.0.0.1")
    try:
        c = SimpleUDPClient("127.0.0.1", inp.port)
        c.send_message("/isoflow/param/birds.drag.linear", 2.5)
        c.send_message("/isoflow/param/sim/speed", "0.5")             # text, parsed as --set text
        c.send_message("/isoflow/param/birds.gravity.g", [0.0, -1.0, 0.0])
        run.hooks.append(inp)
        assert wait_until(lambda: inp._q.qsize() >= 3)
        before = run.sketch.stage["birds"].behaviors["drag"].linear
        assert before == 0.5
        run.draw(0)                                                   # applied before the frame
        for r in (run, ref):
            assert r.sketch.stage["birds"].behaviors["drag"].linear == 2.5
            assert r.sketch.stage.sim.speed == 0.5
            assert r.sketch.stage["birds"].behaviors["gravity"].g == (0.0, -1.0, 0.0)
        for _ in range(3):
            run.advance()
            ref.advance()
        assert np.array_equal(run.sketch.stage["birds"].positions, ref.sketch.stage["birds"].positions)
        assert inp.report.problems == []
        assert run.live["birds.drag.linear"] == 2.5
    finally:
        inp.close()


def test_osc_in_bad_messages_change_nothing_and_are_reported_once(tmp_path):
    sk = write_sketch(tmp_path)
    run = Runner(str(sk))
    said = []
    inp = OscIn(0, "127.0.0.1", log=said.append)
    run.hooks.append(inp)
    try:
        before = dict(run.sketch.stage["birds"].behaviors["drag"]._values), run.sketch.stage.sim.speed
        c = SimpleUDPClient("127.0.0.1", inp.port)
        for v in (1e9, 2e9, 1e9):
            c.send_message("/isoflow/param/birds.drag.linear", v)              # out of range
        c.send_message("/isoflow/param/birds.drag.linaer", 1.0)                # unknown key
        c.send_message("/isoflow/param/sim.speed", True)                       # wrong type
        c.send_message("/isoflow/param/birds.gravity.g", [1.0, 2.0])           # wrong length
        c.send_message("/isoflow/param/count", 10)                             # needs setup()
        c.send_message("/isoflow/param/render.width", 10)                      # fixed while running
        c.send_message("/nowhere", 1.0)                                        # unknown address
        c.send_message("/isoflow/param/sim.speed", [])                         # no value
        c._sock.sendto(b"not osc at all", ("127.0.0.1", inp.port))             # malformed packet
        assert wait_until(lambda: inp._q.qsize() >= 11)
        assert run.poll_inputs() is False
        after = dict(run.sketch.stage["birds"].behaviors["drag"]._values), run.sketch.stage.sim.speed
        assert after == before and run.live == {}
        assert len(inp.report.problems) == 11
        assert len(said) == 9                                  # the three out-of-range ones said once
        text = "\n".join(said)
        assert "birds.drag.linear = 1e+09: is above the maximum; expected a number in [0, 1e+06]" in text
        assert "unknown key 'birds.drag.linaer'; did you mean 'birds.drag.linear'" in text
        assert "sim.speed = True: is a bool" in text
        assert "birds.gravity.g = (1, 2): has 2 components" in text
        assert "count is a sketch parameter that only setup() reads" in text
        assert "render.width is fixed once the render or window has started" in text
        assert "osc in /nowhere: unknown address; expected /isoflow/param/<key path>" in text
        assert "osc in /isoflow/param/sim.speed: no value" in text
        assert "is not OSC (14 bytes)" in text
        assert all(line.endswith("(ignored; said once)") for line in said)
    finally:
        inp.close()


def test_osc_in_mapping_table_maps_ranges(tmp_path):
    sk = write_sketch(tmp_path)
    pre = tmp_path / "p.toml"
    pre.write_text(f'[osc.in]\nport = 1\n'
                   f'"/1/fader1" = {{ key = "birds.drag.linear", range = [1.0, 3.0] }}\n'
                   f'"/1/rotary" = {{ key = "drag", range = [0.0, 10.0], from = [0, 127] }}\n'
                   f'"/1/shader" = {{ key = "render.shader" }}\n')
    run = Runner(str(sk), preset=str(pre))
    with io.attach(run, osc_in="127.0.0.1:0") as ad:
        inp = ad.items[0]
        c = SimpleUDPClient("127.0.0.1", inp.port)
        c.send_message("/1/fader1", 0.25)
        assert wait_until(lambda: inp._q.qsize() >= 1)
        assert run.poll_inputs() is True
        assert run.sketch.stage["birds"].behaviors["drag"].linear == pytest.approx(1.5)
        c.send_message("/1/rotary", 127)            # the sketch's linked drag param: the behavior follows
        c.send_message("/1/fader1", 7.0)            # clipped to the input range's top
        assert wait_until(lambda: inp._q.qsize() >= 2)
        run.poll_inputs()
        assert run.sketch.drag == 10.0
        assert run.sketch.stage["birds"].behaviors["drag"].linear == 3.0
        c.send_message("/1/shader", "x")            # not a number: reported, nothing changes
        assert wait_until(lambda: inp._q.qsize() >= 1)
        assert run.poll_inputs() is False
        assert "expected a number as the first argument" in inp.report.problems[-1]


def test_osc_in_port_in_use_is_a_clear_error(tmp_path):
    busy = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    busy.bind(("127.0.0.1", 0))
    port = busy.getsockname()[1]
    try:
        with pytest.raises(IsoflowError, match=f"--osc-in 127.0.0.1:{port}: UDP port {port} is already in use"):
            OscIn(port, "127.0.0.1")
        sk = write_sketch(tmp_path)
        r = subprocess.run([sys.executable, "-m", "isoflow", "render", str(sk), "--osc-in", f"127.0.0.1:{port}",
                            "-o", str(tmp_path / "x.mp4")], capture_output=True, text=True, env=ENV, timeout=300)
        assert r.returncode == 1
        assert r.stderr.strip().splitlines()[-1] == (
            f"isoflow: error: --osc-in 127.0.0.1:{port}: UDP port {port} is already in use (another program, "
            f"or another isoflow, listens there); pick another port")
        assert not (tmp_path / "x.mp4").exists()
    finally:
        busy.close()


def test_cli_render_osc_out(tmp_path, rx):
    sk = write_sketch(tmp_path)
    r = subprocess.run([sys.executable, "-m", "isoflow", "render", str(sk), "--osc-out", f"127.0.0.1:{rx.port}",
                        "--frames", "3", "-q", "-o", str(tmp_path / "x.mp4")], capture_output=True, text=True,
                       env=ENV, timeout=300)
    assert r.returncode == 0, r.stderr
    got = rx.wait(3)
    assert [bundle(d)[1][0] for d in got] == [("/isoflow/frame", [k, pytest.approx(k / 25)]) for k in range(3)]
    r = subprocess.run([sys.executable, "-m", "isoflow", "render", str(sk), "--osc-out", "nohost.invalid:x"],
                       capture_output=True, text=True, env=ENV, timeout=300)
    assert r.returncode == 1
    assert r.stderr.strip().splitlines()[-1] == ("isoflow: error: --osc-out 'nohost.invalid:x': expected "
                                                 "HOST:PORT or PORT (e.g. 127.0.0.1:57120)")


def test_sketch_osc_send_checks_its_values():
    from isoflow.errors import ParamError
    o = io.SketchOsc()
    o.send("/a", 1, 2.0, "s", np.float32(1.5))          # dropped: no target
    assert o.pending == []
    o.enabled = True
    o.send("/a", 1, np.float32(1.5))
    assert o.drain() == [("/a", (1, 1.5))]
    with pytest.raises(ParamError, match="an OSC address is a string starting with '/'"):
        o.send("a", 1)
    with pytest.raises(ParamError, match=r"\[1, 2\] is a list"):
        o.send("/a", [1, 2])


def test_live_window_applies_osc_in_even_when_paused_and_rebuilds_for_setup_params(tmp_path):
    from isoflow.live import LiveSession
    from test_live import FakeWindow
    sk = write_sketch(tmp_path)
    run = Runner(str(sk))
    inp = OscIn(0, "127.0.0.1")
    run.hooks.append(inp)
    try:
        ses = LiveSession(run, window_factory=FakeWindow)
        ses.window.keys.append(" ")            # pause
        ses.tick()
        ses.tick()
        frame = ses.frame
        c = SimpleUDPClient("127.0.0.1", inp.port)
        c.send_message("/isoflow/param/birds.drag.linear", 4.0)
        assert wait_until(lambda: inp._q.qsize() >= 1)
        shown = len(ses.window.shown)
        ses.tick()
        assert run.sketch.stage["birds"].behaviors["drag"].linear == 4.0 and ses.frame == frame
        assert len(ses.window.shown) == shown + 1 and not ses.dirty
        c.send_message("/isoflow/param/count", "12")           # a setup()-only param: the sketch is rebuilt
        assert wait_until(lambda: inp._q.qsize() >= 1)
        ses.tick()
        ses.tick()
        assert run.sketch.stage["birds"].n == 12 and ses.rebuilds == 1
        assert run.sketch.stage["birds"].behaviors["drag"].linear == 4.0     # kept across the rebuild
        c.send_message("/isoflow/param/render.shader", "density")     # the panel then shows its uniforms
        assert wait_until(lambda: inp._q.qsize() >= 1)
        ses.tick()
        ses.tick()
        assert any(ctl.key.startswith("shader.") for ctl in ses.window.controls)
        assert {ctl.key for ctl in ses.window.controls if ctl.key.startswith("shader.")} == \
            {f"shader.{k}" for k in run.sketch.shader_values("density").params()}
        assert inp.report.problems == []
    finally:
        inp.close()


def test_a_saved_preset_keeps_the_io_tables(tmp_path):
    from isoflow import presets as pr
    sk = write_sketch(tmp_path)
    pre = tmp_path / "p.toml"
    pre.write_text(f'drag = 2.0\n[osc.out]\ntarget = "127.0.0.1:57120"\n'
                   f'[osc.in]\nport = 9000\n"/f" = {{ key = "drag", range = [0.0, 4.0] }}\n')
    loaded = pr.load(pre)
    assert loaded.values == {"drag": 2.0}
    assert loaded.io == {"osc": {"out": {"target": "127.0.0.1:57120"},
                                 "in": {"port": 9000, "/f": {"key": "drag", "range": [0.0, 4.0]}}}}
    out = pr.save(Runner(str(sk), preset=str(pre)).snapshot(), tmp_path / "saved.toml")
    assert pr.load(out).io == loaded.io and pr.load(out).values["drag"] == 2.0


WALL_SKETCH = '''
from isoflow import Sketch
from isoflow.geometry import Box


class Walls(Sketch):
    """Three agents in a box (new wall contacts)."""

    def setup(self):
        self.container(Box(size=(2.0, 2.0, 2.0), center=(0.0, 0.0, 0.0)))
        s = self.swarm("dots", capacity=3, space=None)
        s.add_points([[0.995, 0.0, 0.0], [0.0, 0.0, 0.0], [0.0, 0.5, 0.0]])
'''


def test_new_wall_contacts(tmp_path):
    from isoflow.io.figures import SwarmFigures
    run = Runner(str(write_sketch(tmp_path, WALL_SKETCH, "walls.py")))
    sk = run.sketch
    s = sk.stage["dots"]
    f = SwarmFigures(s, sk.boundaries(), contact=0.02)
    assert f.compute(["contacts", "count"]) == {"contacts": (1,), "count": (3,)}
    s.set("pos", [[0.995, 0.0, 0.0], [0.0, -0.99, 0.0], [0.0, 0.5, 0.0]])
    assert f.compute(["contacts"]) == {"contacts": (1,)}       # the second one came to the floor
    assert f.compute(["contacts"]) == {"contacts": (0,)}       # nobody new
    s.set("pos", [[0.5, 0.0, 0.0], [0.0, -0.99, 0.0], [0.0, 0.5, 0.0]])
    f.compute(["contacts"])
    s.set("pos", [[0.995, 0.0, 0.0], [0.0, -0.99, 0.0], [0.0, 0.5, 0.0]])
    assert f.compute(["contacts"]) == {"contacts": (1,)}       # left and came back: new again
    assert SwarmFigures(s).compute(["contacts"]) == {"contacts": (0,)}   # no walls: none


def test_a_large_sample_is_split_into_bundles_with_one_timetag(rx):
    from isoflow.io.bench import _runner
    run = _runner(3000)
    out = OscOut("127.0.0.1", rx.port, figures=["count", "positions", "velocities"], sample=3000)
    try:
        out.poll(run)
        out.frame(run, 7)
    finally:
        out.close()
    got = rx.wait(2)
    assert len(got) == 2 and all(len(d) <= 60_000 for d in got)
    tags = {bundle(d)[0] for d in got}
    assert tags == {round(7 / 30 * 2 ** 32)}
    msgs = dict(m for d in got for m in bundle(d)[1])
    s = run.sketch.stage["agents"]
    assert msgs["/isoflow/agents/count"] == [3000]
    assert np.allclose(np.array(msgs["/isoflow/agents/positions"]).reshape(-1, 3), s.positions)   # ids 0.. in order
    assert np.allclose(np.array(msgs["/isoflow/agents/velocities"]).reshape(-1, 3), s.velocities)


def test_bench_osc_part_reports_its_figures_as_json():
    import json
    r = subprocess.run([sys.executable, "-m", "isoflow", "bench", "--only", "osc", "--quick", "--json"],
                       capture_output=True, text=True, env=ENV, timeout=300)
    assert r.returncode == 0, r.stderr
    got = json.loads(r.stdout)          # one JSON object per part and line
    assert got["part"] == "osc" and got["rows"]
    assert got["agents"] == 20000 and got["frames"] == 50 and got["in_frames"] >= 1
    assert got["figures"] == ["count", "centroid", "spread", "mean_speed", "max_speed", "kinetic_energy", "births"]
    assert got["bundles_received"] == 55 and got["bundle_bytes"] > 0
    assert "[osc]" in r.stderr and "ms/frame (median)" in r.stderr
