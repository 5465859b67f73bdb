"""Shared by the tests of isoflow.io: a tiny sketch and a UDP receiver on 127.0.0.1."""
import socket
import struct
import threading
import time
from pathlib import Path

SKETCH = '''
import numpy as np
from isoflow import Param, Sketch, behaviors as b


class Birds(Sketch):
    """A few agents falling through air (tests of isoflow.io)."""
    count = Param(40, min=1, max=1000, doc="agents (setup only)")
    drag = Param(0.5, min=0.0, max=10.0, doc="linear drag, linked to the behavior")
    defaults = {"render.width": 64, "render.height": 48, "render.backend": "raster", "render.frames": 4,
                "render.fps": 25}

    def setup(self):
        s = self.swarm("birds", capacity=200, space=None)
        rng = np.random.default_rng(1)
        s.add_points(rng.uniform(-1, 1, (self.count, 3)), rng.normal(0, 1, (self.count, 3)))
        s.behave(b.Gravity(), b.Drag(linear=self.drag))

    def draw(self, frame):
        self.osc.send("/sketch/hello", frame, "hi")
        self.particles(self.stage["birds"])
'''


def write_sketch(folder: Path, text: str = SKETCH, name: str = "birds.py") -> Path:
    p = Path(folder) / name
    p.write_text(text)
    return p


class Receiver:
    """Collects UDP datagrams on 127.0.0.1 in a thread."""

    def __init__(self):
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.settimeout(0.05)
        self.port = self.sock.getsockname()[1]
        self.data: list[bytes] = []
        self._stop = threading.Event()
        self._t = threading.Thread(target=self._run, daemon=True)
        self._t.start()

    def _run(self):
        while not self._stop.is_set():
            try:
                self.data.append(self.sock.recv(65536))
            except socket.timeout:
                pass

    def wait(self, n: int, timeout: float = 10.0) -> list[bytes]:
        t = time.time() + timeout
        while len(self.data) < n and time.time() < t:
            time.sleep(0.01)
        time.sleep(0.05)
        return list(self.data)

    def close(self):
        self._stop.set()
        self._t.join()
        self.sock.close()


def bundle(dgram: bytes):
    """(timetag as an int of NTP 32.32 fixed point, [(address, params)])."""
    from pythonosc.osc_bundle import OscBundle
    b = OscBundle(dgram)
    tag = struct.unpack(">Q", dgram[8:16])[0]
    return tag, [(m.address, list(m.params)) for m in b]


def wait_until(fn, timeout: float = 5.0) -> bool:
    t = time.time() + timeout
    while time.time() < t:
        if fn():
            return True
        time.sleep(0.01)
    return False
