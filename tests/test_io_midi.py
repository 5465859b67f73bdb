"""MIDI: [midi] mappings from mido messages to parameter values, figures out as CC."""
import pytest

mido = pytest.importorskip("mido")

from isoflow import io  # noqa: E402
from isoflow.errors import IsoflowError, PresetError  # noqa: E402
from isoflow.io.midi import MidiIn, MidiOut, parse_in, parse_out, configure  # noqa: E402
from isoflow.runner import Runner  # noqa: E402

from io_helpers import write_sketch  # noqa: E402

BOOL_SKETCH = '''
from isoflow import Param, Sketch, behaviors as b


class Pad(Sketch):
    """A switch and a drag."""
    on = Param(False, doc="a switch")
    drag = Param(0.5, min=0.0, max=10.0, doc="linear drag")

    def setup(self):
        s = self.swarm("birds", capacity=10, space=None)
        s.add_points([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0]], [[1.0, 0.0, 0.0], [3.0, 0.0, 0.0]])
        s.behave(b.Drag(linear=self.drag))
'''


class FakePort:
    def __init__(self):
        self.sent = []

    def send(self, msg):
        self.sent.append(msg)

    def close(self):
        pass


@pytest.fixture
def run(tmp_path):
    return Runner(str(write_sketch(tmp_path)))


def test_cc_and_notes_map_onto_ranges(run):
    cc = parse_in(run, {"1": {"key": "birds.drag.linear", "range": [1.0, 3.0]},
                        "7": {"key": "sim.speed", "range": [0.0, 2.0], "channel": 2}}, "p.toml", "cc")
    notes = parse_in(run, {"36": {"key": "drag", "range": [0.0, 10.0]}}, "p.toml", "note")
    mi = MidiIn(cc, notes)
    drag = run.sketch.stage["birds"].behaviors["drag"]
    for msg, want in [
        (mido.Message("control_change", control=1, value=0), ("birds.drag.linear", 1.0)),
        (mido.Message("control_change", control=1, value=127), ("birds.drag.linear", 3.0)),
        (mido.Message("control_change", control=1, value=127 // 2, channel=5), ("birds.drag.linear", 1.0 + 2 * 63 / 127)),
        (mido.Message("control_change", control=7, value=127, channel=2), ("sim.speed", 2.0)),
        (mido.Message("note_on", note=36, velocity=127), ("drag", 10.0)),
    ]:
        mi.feed(msg)
        mi.poll(run)
        key, v = want
        got = drag.linear if key == "birds.drag.linear" else run.sketch.stage.sim.speed if key == "sim.speed" \
            else run.sketch.drag
        assert got == pytest.approx(v)
    assert drag.linear == 10.0                                # drag is linked: the behavior followed
    mi.feed(mido.Message("control_change", control=7, value=0, channel=3))      # other channel: ignored
    mi.feed(mido.Message("control_change", control=9, value=0))                 # not mapped: ignored
    mi.feed(mido.Message("pitchwheel", pitch=100))
    mi.feed(mido.Message("note_off", note=36, velocity=40))                     # off: the range's low end
    mi.poll(run)
    assert run.sketch.stage.sim.speed == 2.0 and run.sketch.drag == 0.0
    assert mi.report.problems == []
    assert run.live == {"birds.drag.linear": pytest.approx(1.0 + 2 * 63 / 127), "sim.speed": 2.0, "drag": 0.0}


def test_a_note_holds_a_bool_and_bad_values_change_nothing(tmp_path):
    run = Runner(str(write_sketch(tmp_path, BOOL_SKETCH, "pad.py")))
    said = []
    mi = MidiIn({}, parse_in(run, {"60": "on"}, "p.toml", "note"), log=said.append)
    mi.feed(mido.Message("note_on", note=60, velocity=3))
    mi.poll(run)
    assert run.sketch.on is False               # `on` only setup() reads: not set outside the live window
    assert said == ["midi note 60 -> on: on is a sketch parameter that only setup() reads; set it with "
                    "--set or a preset (or from the live window) (ignored; said once)"]
    got = []
    mi.rebuild = lambda key, value: got.append((key, value)) or "rebuild"
    mi.feed(mido.Message("note_on", note=60, velocity=3))
    mi.feed(mido.Message("note_off", note=60))
    mi.poll(run)
    assert got == [("on", True), ("on", False)]


def test_learn_binds_the_next_cc(run):
    said = []
    mi = MidiIn(log=said.append)
    mi.learn("sim.speed")                         # sim.speed: 0 .. 1000, the slider 0 .. 4
    mi.feed(mido.Message("control_change", control=21, value=127, channel=1))
    mi.poll(run)
    assert said == ["midi learn: CC 21 (channel 1) -> sim.speed"]
    assert run.sketch.stage.sim.speed == 4.0
    mi.feed(mido.Message("control_change", control=21, value=0, channel=1))
    mi.poll(run)
    assert run.sketch.stage.sim.speed == 0.0


def test_figures_go_out_as_cc_when_they_change(tmp_path):
    run = Runner(str(write_sketch(tmp_path, BOOL_SKETCH, "pad.py")))
    ctl = parse_out(run, {"20": {"figure": "birds.mean_speed", "range": [0.0, 4.0]},
                          "21": {"figure": "birds.centroid.x", "range": [0.0, 1.0], "channel": 3}}, "p.toml")
    port = FakePort()
    mo = MidiOut(port, ctl)
    run.hooks.append(mo)
    run.draw(0)
    assert [(m.type, m.channel, m.control, m.value) for m in port.sent] == [
        ("control_change", 0, 20, 64), ("control_change", 3, 21, 64)]    # speeds 1 and 3: mean 2 of 4; x 0.5
    run.draw(0)
    assert len(port.sent) == 2                                             # unchanged: nothing sent


@pytest.mark.parametrize("table, msg", [
    ({"cc": {"1": {"key": "drag"}}}, "need input = \"port name\" (or virtual = true)"),
    ({"cc": {"200": {"key": "drag"}}}, "'200' is not a control number in 0..127"),
    ({"cc": {"1": {"key": "drag", "range": [0, 1], "channel": 16}}}, "channel = 16 must be an integer in 0..15"),
    ({"cc": {"1": {"key": "drg"}}}, "unknown key 'drg'; did you mean 'drag'"),
    ({"out": {"20": {"figure": "birds.centroid", "range": [0, 1]}}}, "centroid is a vector: add .x, .y or .z"),
    ({"out": {"20": {"figure": "bird.spread", "range": [0, 1]}}}, "no swarm 'bird'; did you mean 'birds'?"),
    ({"out": {"20": {"figure": "birds.spread", "range": [1, 1]}}}, "must be two different numbers"),
    ({"inputs": "x"}, "unknown key 'inputs'; did you mean 'input'"),
])
def test_bad_midi_tables(run, table, msg):
    with pytest.raises(PresetError) as e:
        configure(run, table, "p.toml")
    assert msg in str(e.value) and str(e.value).startswith("p.toml: [midi")


def test_ports_by_name_or_a_clear_error(run):
    try:
        names = mido.get_input_names()
    except Exception:
        names = None
    with pytest.raises(IsoflowError) as e:
        configure(run, {"input": "no such port 42", "cc": {"1": "drag"}}, "p.toml")
    if names is None:
        assert "MIDI is not available on this machine" in str(e.value)
    else:
        assert "no MIDI input port 'no such port 42'; available:" in str(e.value)


def test_virtual_ports_carry_messages_where_the_platform_has_them(run):
    try:
        out = mido.open_output("isoflow test feeder", virtual=True)
    except Exception as e:
        pytest.skip(f"no virtual MIDI ports here: {e}")
    import time
    try:
        ads = configure(run, {"input": "isoflow test feeder", "cc": {"1": {"key": "drag", "range": [0, 10]}}}, "p.toml")
        out.send(mido.Message("control_change", control=1, value=127))
        t = time.time()
        while run.sketch.drag != 10.0 and time.time() - t < 5:
            time.sleep(0.01)
            ads[0].poll(run)
        assert run.sketch.drag == 10.0
    finally:
        for a in locals().get("ads", []):
            a.close()
        out.close()


def test_live_window_learn_binds_the_next_cc_to_the_slider_moved_last(run):
    from isoflow.live import LiveSession
    from test_live import FakeWindow
    said = []
    mi = MidiIn(log=said.append)
    run.hooks.append(mi)
    ses = LiveSession(run, window_factory=FakeWindow, info=said.append)
    ses.tick()
    assert ses.learn() == "MIDI learn: move a slider first, then press m"
    ses.control("birds.drag.linear").set(1.0)                 # the artist touches the slider
    assert ses.window.on_learn() == "MIDI learn: move a control to bind it to birds.drag.linear"
    mi.feed(mido.Message("control_change", control=74, value=127))
    ses.tick()
    drag = run.sketch.stage["birds"].behaviors["drag"]
    assert drag.linear == 4.0                                  # the slider's range: 0 .. 4 x max(default, value)
    mi.feed(mido.Message("control_change", control=74, value=0))
    ses.tick()
    assert drag.linear == 0.0 and "midi learn: CC 74 (channel 0) -> birds.drag.linear" in said
    run.hooks.remove(mi)
    ses2 = LiveSession(run, window_factory=FakeWindow, info=said.append)
    assert ses2.learn().startswith("MIDI learn needs a MIDI input")
